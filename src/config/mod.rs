//! The one config struct (TOML, `deny_unknown_fields`), its embedded default
//! (`configs/default.toml`), `--set section.key=value` overrides and validation.

mod checked;
pub mod sweep;
mod validate;

use crate::error::{Classify, Context};
use crate::{bail, Error, Result};
use serde::{Deserialize, Serialize};

pub use crate::config::checked::{BufferSizes, Checked, Sizes};
pub use crate::config::sweep::{PopulationConfig, Sweep, SWEEPABLE};

/// The embedded default config, as shipped in `configs/default.toml`.
pub const DEFAULT_TOML: &str = include_str!("../../configs/default.toml");

/// The presets built into the binary (`--preset NAME`), each a partial TOML
/// over the default: name, file text, one-line description.
pub const PRESETS: [(&str, &str, &str); 3] = [
    (
        "default",
        DEFAULT_TOML,
        "16x16 random map, 8 rays, 4096 envs x 128 steps, ppo, 50 updates",
    ),
    (
        "paper",
        include_str!("../../configs/paper.toml"),
        "the paper's setup: one env, a2c, 8-8 nets, minibatch 256, 1000 episodes of 1000 steps",
    ),
    (
        "smoke",
        include_str!("../../configs/smoke.toml"),
        "seconds on any backend: 8x8 map, 64 envs x 32 steps, 6 updates",
    ),
];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The grid world and its reward.
    pub env: EnvConfig,
    /// The actor and critic networks.
    pub agent: AgentConfig,
    /// Rollout, advantage and learning settings.
    pub train: TrainConfig,
    /// Checkpointing and logging of a run.
    pub run: RunConfig,
    /// Several agents trained side by side, and per-agent values (sweeps).
    #[serde(default)]
    pub population: PopulationConfig,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    /// Write a checkpoint every this many updates (0: only at the end); one is always written at the end.
    pub checkpoint_every: u32,
    /// Checkpoints kept in the run directory, the newest ones (1..=1000).
    pub keep_checkpoints: u32,
    /// Write TensorBoard event files in the run directory, one scalar per metric per update.
    pub tensorboard: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MapKind {
    /// No obstacles.
    Open,
    /// Each cell blocked with probability `density`.
    Random,
    /// Four rooms: walls along the middle column and row, a doorway at a random spot in each wall.
    Rooms,
    /// A random depth-first maze on the cells of even coordinates.
    Maze,
    /// ASCII maps from `map_file`, one drawn per episode.
    File,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dynamics {
    /// Four actions (up, down, left, right), one cell per step (the paper's conclusion).
    Grid,
    /// Two actions (turn left, turn right, then move `speed` forward), continuous position and heading (the paper's robot).
    Turtlebot,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvConfig {
    /// Robot dynamics: "grid" or "turtlebot".
    pub dynamics: Dynamics,
    /// Grid width in cells (4..=64).
    pub width: u32,
    /// Grid height in cells (4..=64).
    pub height: u32,
    /// Obstacle generator run at every episode start: "open", "random", "rooms", "maze" or "file".
    pub map: MapKind,
    /// map = "file": ASCII maps ('#' blocked, '.' free, top row first, maps separated by blank lines), each width x height.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub map_file: String,
    /// Probability that a cell is blocked under `map = "random"` (0..=0.9).
    pub density: f32,
    /// Smallest region reachable from the start, as a fraction of the map's free cells (0..=1): a map with less is redrawn (8 times at most, then the open map); a map file's maps must have it.
    pub min_reachable: f32,
    /// Range sensors spread evenly around the robot (0..=16); obs_dim = 4 + rays, one more with a target_shown of k steps.
    pub rays: u32,
    /// How far a ray reaches, in cells (1..=64).
    pub ray_range: u32,
    /// When the target's position is observed: "always", or k (1..=max_steps) for only the first k observations after each target is drawn (the reset's or the reaching step's observation is the first); the observation then ends with a feature that is 1 while the target is shown and 0 after, and a hidden target's two coordinates read -1.
    #[serde(default)]
    pub target_shown: TargetShown,
    /// Steps per episode; the last one is a truncation (the paper: 1000).
    pub max_steps: u32,
    /// turtlebot: turn per action in radians (0.01..=pi; kept to 1/3600 of a turn).
    pub turn: f32,
    /// turtlebot: distance moved per step in cells (0.01..=1).
    pub speed: f32,
    /// turtlebot: a target within this many cells is reached (0.1..=2).
    pub goal_radius: f32,
    /// Reward per cell of progress towards the target.
    pub progress: f32,
    /// Cost paid every step.
    pub step_cost: f32,
    /// Penalty for bumping into an obstacle or the border.
    pub collision: f32,
    /// Reward for reaching the target (a new one is drawn, the episode goes on).
    pub goal: f32,
    /// Bootstrap GAE through truncations from the final observation's value.
    pub bootstrap_truncation: bool,
}

/// `env.target_shown`: "always" in TOML, or a number of steps k.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TargetShown {
    /// Every observation shows the target.
    #[default]
    Always,
    /// The first k observations after each target is drawn show it.
    Steps(u32),
}

impl TargetShown {
    /// The kernels' encoding ([`crate::engine::shaders::ShaderDims::target_shown`]):
    /// 0 for always, else k.
    pub fn steps(self) -> u32 {
        match self {
            TargetShown::Always => 0,
            TargetShown::Steps(k) => k,
        }
    }
}

impl Serialize for TargetShown {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            TargetShown::Always => s.serialize_str("always"),
            TargetShown::Steps(k) => s.serialize_u32(*k),
        }
    }
}

impl<'de> Deserialize<'de> for TargetShown {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = TargetShown;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("\"always\" or a number of steps (1..=env.max_steps)")
            }
            fn visit_str<E: serde::de::Error>(
                self,
                v: &str,
            ) -> std::result::Result<Self::Value, E> {
                match v {
                    "always" => Ok(TargetShown::Always),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<Self::Value, E> {
                // 0 and values past max_steps parse, for validation to name the range.
                u32::try_from(v)
                    .map(TargetShown::Steps)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(v), &self))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<Self::Value, E> {
                u32::try_from(v)
                    .map(TargetShown::Steps)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(v), &self))
            }
        }
        d.deserialize_any(Visitor)
    }
}

impl EnvConfig {
    /// `min_reachable` as the kernels compare it ([`min_reach_units`]).
    pub fn min_reach_units(&self) -> u32 {
        min_reach_units(self.min_reachable)
    }
}

/// A fraction of the free cells in 1/65536: a map is kept when
/// `reachable * 65536 >= min_reach_units * free`, exact integer arithmetic on
/// every backend.
pub fn min_reach_units(min_reachable: f32) -> u32 {
    (min_reachable.clamp(0.0, 1.0) as f64 * 65536.0).round() as u32
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Init {
    /// PyTorch's nn.Linear rule: weights and biases uniform in +-1/sqrt(fan_in) (the paper's).
    Pytorch,
    /// Orthogonal weights (gain sqrt 2, 0.01 for the policy head, 1 for the value head), zero biases.
    Orthogonal,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Units of the two hidden ReLU layers of both actor and critic (each 1..=64; the paper: [8, 8]).
    pub hidden: Vec<u32>,
    /// Parameter initialisation: "pytorch" or "orthogonal".
    pub init: Init,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// The paper's loss: -mean(logp A) + mean((R - V)^2), minus ent_coef * mean(entropy) (the paper preset sets ent_coef = 0).
    A2c,
    /// Clipped surrogate, value loss, entropy bonus.
    Ppo,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GaeKernel {
    /// The scan for few envs with long rollouts, the loop otherwise.
    Auto,
    /// Per-env reverse loop.
    Loop,
    /// Time-parallel reverse scan.
    Scan,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Loss: "a2c" (the paper's) or "ppo".
    pub algo: Algo,
    /// Parallel environments N.
    pub num_envs: u32,
    /// Steps per env per update T.
    pub rollout_len: u32,
    /// Updates to run.
    pub updates: u32,
    /// Seed of everything random: maps, targets, actions, initial parameters, minibatches.
    pub seed: u32,
    /// Adam learning rate (the paper: 1e-3).
    pub lr: f64,
    /// Anneal the learning rate linearly: update u of U uses lr * (1 - (u - 1) / U).
    pub anneal_lr: bool,
    /// Discount gamma.
    pub gamma: f32,
    /// GAE lambda.
    pub gae_lambda: f32,
    /// GAE kernel: "auto", "loop" or "scan".
    pub gae: GaeKernel,
    /// Passes over each batch.
    pub epochs: u32,
    /// Minibatches per epoch (ignored when `minibatch_size` is set).
    pub minibatches: u32,
    /// Samples per minibatch; when set it fixes the minibatch count (the paper: 256).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub minibatch_size: Option<u32>,
    /// PPO surrogate clip range (also the value clip range).
    pub clip_coef: f32,
    /// Clip the value loss as PPO implementations do.
    pub clip_vloss: bool,
    /// Value loss coefficient (PPO).
    pub vf_coef: f32,
    /// Entropy bonus coefficient.
    pub ent_coef: f32,
    /// Normalise advantages per minibatch (PPO).
    pub norm_adv: bool,
    /// Global gradient-norm clip; 0 turns clipping off.
    pub max_grad_norm: f32,
    /// Adam beta1.
    pub adam_beta1: f64,
    /// Adam beta2.
    pub adam_beta2: f64,
    /// Adam epsilon.
    pub adam_eps: f64,
    /// Fixed shards the envs split into (one agent, data-parallel): each
    /// computes its own gradient partials, summed in shard order; `mpirun -n R`
    /// with R dividing it gives the bits of one process. 1: no sharding.
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub shards: u32,
}

fn one() -> u32 {
    1
}

fn is_one(v: &u32) -> bool {
    *v == 1
}

impl Default for Config {
    fn default() -> Self {
        toml::from_str(DEFAULT_TOML).expect("configs/default.toml is valid")
    }
}

impl Config {
    /// Parses TOML over the default: keys not given keep their default value.
    pub fn from_toml(text: &str) -> Result<Checked> {
        Self::resolve(None, Some(text), &[])
    }

    /// A config a run saved (in a checkpoint or a run directory's
    /// `config.toml`): [`Config::from_toml`], except that one saved before
    /// `env.min_reachable` existed keeps drawing the maps it was trained on
    /// (`min_reachable = 0`), so its resume continues the run bit for bit.
    pub fn from_saved_toml(text: &str) -> Result<Checked> {
        let saved = parse_table(text)?;
        let has_key = saved
            .get("env")
            .and_then(|e| e.as_table())
            .is_some_and(|e| e.contains_key("min_reachable"));
        let sets = if has_key {
            Vec::new()
        } else {
            vec!["env.min_reachable=0".to_string()]
        };
        Self::resolve(None, Some(text), &sets)
    }

    /// The preset `name` (see [`PRESETS`]).
    pub fn preset(name: &str) -> Result<Checked> {
        Self::resolve(Some(name), None, &[])
    }

    /// The embedded default, then the preset, then the TOML file's text, then
    /// each `section.key=value`, each layer replacing the keys it names.
    pub fn resolve(preset: Option<&str>, file: Option<&str>, sets: &[String]) -> Result<Checked> {
        let mut table = parse_table(DEFAULT_TOML).expect("configs/default.toml is valid");
        if let Some(name) = preset {
            let text = PRESETS
                .iter()
                .find(|p| p.0 == name)
                .map(|p| p.1)
                .or_input(format_args!(
                    "unknown preset '{name}': use one of {}",
                    PRESETS.map(|p| p.0).join(", ")
                ))?;
            merge(
                &mut table,
                parse_table(text).expect("embedded presets are valid"),
            );
        }
        if let Some(text) = file {
            let user = parse_table(text)?;
            check_keys(&user)?;
            merge(&mut table, user);
        }
        apply_sets(&mut table, sets)?;
        Self::from_table(table)
    }

    /// Applies `section.key=value` overrides; the value is read as TOML, or as a string if that fails.
    pub fn with_overrides(&self, sets: &[String]) -> Result<Checked> {
        let mut table = toml::Table::try_from(self).or_failed("serialising the config")?;
        apply_sets(&mut table, sets)?;
        Self::from_table(table)
    }

    fn from_table(table: toml::Table) -> Result<Checked> {
        let mut cfg: Config = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| Error::input(one_line(&e.to_string())))?;
        // A sweep with population.agents = 1: one agent per combination.
        if cfg.population.agents == 1 {
            if let Ok(c) = cfg.combinations() {
                cfg.population.agents = c.min(u32::MAX as usize) as u32;
            }
        }
        cfg.check()
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a config always serialises")
    }
}

fn parse_table(text: &str) -> Result<toml::Table> {
    text.parse()
        .map_err(|e: toml::de::Error| Error::input(one_line(&e.to_string())))
}

fn apply_sets(table: &mut toml::Table, sets: &[String]) -> Result<()> {
    for set in sets {
        let (key, value) = set.split_once('=').or_input(format_args!(
            "--set {set}: expected section.key=value, e.g. train.lr=3e-4"
        ))?;
        let (section, field) = key.trim().split_once('.').or_input(format_args!(
            "--set {set}: the key must be section.key, e.g. train.lr"
        ))?;
        let (section, field) = (section.trim(), field.trim());
        check_key(section, field).with_context(|| format!("--set {set}"))?;
        let value = value.trim();
        let parsed: toml::Value = match format!("v = {value}").parse::<toml::Table>() {
            Ok(mut t) => t.remove("v").expect("parsed key"),
            Err(_) => toml::Value::String(value.to_string()),
        };
        let sec = table
            .entry(section)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        if let Some(sec) = sec.as_table_mut() {
            sec.insert(field.to_string(), parsed);
        }
    }
    Ok(())
}

/// Every `section.key` the schema knows, optional keys included.
pub(crate) fn known_keys() -> Vec<(String, String)> {
    let mut cfg = Config::default();
    cfg.train.minibatch_size = Some(1);
    cfg.train.shards = 2;
    cfg.env.map_file = "maps.txt".into();
    let table = toml::Table::try_from(&cfg).expect("a config always serialises");
    let mut keys = Vec::new();
    for (section, v) in table {
        for key in v.as_table().expect("sections are tables").keys() {
            keys.push((section.clone(), key.clone()));
        }
    }
    keys
}

/// Rejects a key the schema does not have, naming the closest one it does.
pub(crate) fn check_key(section: &str, key: &str) -> Result<()> {
    let known = known_keys();
    if known.iter().any(|(s, k)| s == section && k == key) {
        return Ok(());
    }
    let wanted = format!("{section}.{key}");
    let nearest = known
        .iter()
        .map(|(s, k)| {
            let name = format!("{s}.{k}");
            // A key in the wrong section is the likeliest mistake, then a typo.
            let d = if k == key {
                0
            } else {
                strsim::levenshtein(&wanted, &name)
            };
            (d, name)
        })
        .min()
        .expect("the schema has keys");
    let sections = ["env", "agent", "train", "run", "population"];
    if !sections.contains(&section) && nearest.0 > 0 {
        bail!(
            Input,
            "unknown section '{section}': the sections are {}",
            sections.join(", ")
        );
    }
    if nearest.0 <= 4 {
        bail!(
            Input,
            "unknown config key '{wanted}': did you mean '{}'?",
            nearest.1
        );
    }
    bail!(
        Input,
        "unknown config key '{wanted}' (`gridnav config` lists every key)"
    );
}

fn check_keys(user: &toml::Table) -> Result<()> {
    for (section, v) in user {
        match v.as_table() {
            Some(t) => {
                for key in t.keys() {
                    check_key(section, key)?;
                }
            }
            None => {
                bail!(
                    Input,
                    "'{section}' must be a [section] table (env, agent, train, run, population)"
                )
            }
        }
    }
    Ok(())
}

/// Recursive merge: tables merge key by key, anything else replaces.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

pub(crate) fn range(name: &str, v: u32, lo: u32, hi: u32) -> Result<()> {
    if v < lo || v > hi {
        bail!(Input, "{name} = {v} is out of range: use {lo}..={hi}");
    }
    Ok(())
}

pub(crate) fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The name a setting's value has in the TOML ("ppo", "random", ...).
pub fn value_name<T: Serialize>(v: &T) -> String {
    match toml::Value::try_from(v) {
        Ok(toml::Value::String(s)) => s,
        Ok(other) => other.to_string(),
        Err(_) => String::new(),
    }
}
