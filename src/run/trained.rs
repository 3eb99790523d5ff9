//! A trained agent picked for evaluation or rendering: a checkpoint file, or
//! a run directory's newest checkpoint (a population's agent K), with the
//! config to evaluate it under and the maps it trained on.

use super::summary::{Generalization, MapResult};
use crate::bail;
use crate::config::{value_name, Checked, Config, MapKind};
use crate::engine::recording::Engine;
use crate::env::evaluate::{run_episodes, summarise, Episode, EvalOptions, Trace};
use crate::error::{Classify, Result};
use crate::learn::checkpoint::Checkpoint;
use crate::run::dir::RunDir;
use std::path::{Path, PathBuf};

/// Default evaluation seed offset from the training seed: the training envs
/// used seed s, so s + this draws maps and targets the agent never saw.
pub const EVAL_SEED_OFFSET: u32 = 1_000_003;

/// Episodes one evaluation may run at most.
const MAX_EPISODES: u32 = 1_000_000;

/// A checkpoint's agent and the config it is evaluated under.
pub struct Trained {
    pub checkpoint: Checkpoint,
    /// The checkpoint file.
    pub path: PathBuf,
    /// The checkpoint's config with the caller's env changes.
    pub cfg: Checked,
}

impl Trained {
    /// The agent in `from`: a checkpoint file, or a run directory's newest
    /// checkpoint (a population's directory needs `agent`). `sets` change the
    /// env for evaluation; the network must stay the one trained.
    pub fn load(from: &Path, agent: Option<u32>, sets: &[String]) -> Result<Trained> {
        let path = if from.is_dir() {
            let dir = agent_dir(from, agent)?;
            dir.latest_checkpoint()
                .or_checkpoint_with(|| format!("{} has no checkpoints", dir.path.display()))?
        } else {
            if let Some(k) = agent {
                bail!(
                    Input,
                    "--agent {k} picks an agent of a population's run directory, not of the checkpoint file {}",
                    from.display()
                );
            }
            from.to_path_buf()
        };
        if let Some(set) = sets
            .iter()
            .find(|s| s.trim_start().starts_with("population."))
        {
            bail!(
                Input,
                "--set {set}: evaluation runs one agent (pick a population's with --agent K)"
            );
        }
        let checkpoint = Checkpoint::load(&path)?;
        let cfg = checkpoint.config.with_overrides(sets).or_input("--set")?;
        checkpoint
            .check_network(&cfg)
            .or_checkpoint_with(|| format!("checkpoint {}", path.display()))?;
        Ok(Trained {
            checkpoint,
            path,
            cfg,
        })
    }

    /// The map file's maps for evaluating under `cfg`: the maps the
    /// checkpoint carries when `cfg` keeps its map file and size (the file
    /// may have moved or changed since), else `cfg`'s file read now (empty
    /// for other generators).
    pub fn map_bank(&self, cfg: &Config) -> Result<Vec<u32>> {
        let (a, b) = (&self.checkpoint.config.env, &cfg.env);
        let own = b.map == MapKind::File
            && a.map == MapKind::File
            && b.map_file == a.map_file
            && (b.width, b.height) == (a.width, a.height);
        if own {
            Ok(self.checkpoint.bank.clone())
        } else {
            crate::env::map_file::load(cfg)
        }
    }

    /// Options for `episodes` episodes under `cfg` (the seed defaults to one
    /// the run did not train on), the first `traced` of them traced.
    pub fn options(
        &self,
        cfg: &Checked,
        episodes: u32,
        greedy: bool,
        seed: Option<u32>,
        traced: u32,
    ) -> Result<EvalOptions> {
        if !(1..=MAX_EPISODES).contains(&episodes) {
            bail!(Input, "--episodes {episodes}: use 1..={MAX_EPISODES}");
        }
        Ok(EvalOptions {
            bank: Some(self.map_bank(cfg)?),
            episodes,
            greedy,
            seed: seed.unwrap_or(cfg.train.seed.wrapping_add(EVAL_SEED_OFFSET)),
            traced,
        })
    }

    /// Runs the episodes `opts` asks for under `cfg` on `engine`.
    pub fn run_episodes(
        &self,
        cfg: &Checked,
        engine: &mut dyn Engine,
        opts: &EvalOptions,
        progress: impl FnMut(u32, u32),
    ) -> Result<(Vec<Episode>, Vec<Trace>)> {
        run_episodes(cfg, &self.checkpoint.params, engine, opts, progress)
    }

    /// Evaluates on every held-out map ([`held_out_maps`]) on `engine`,
    /// which serves every map's sizes; `progress` is told after each map.
    pub fn generalization(
        &self,
        episodes: u32,
        greedy: bool,
        seed: Option<u32>,
        engine: &mut dyn Engine,
        mut progress: impl FnMut(usize),
    ) -> Result<Generalization> {
        let mut maps = Vec::new();
        for (i, (name, sets)) in held_out_maps(&self.cfg).into_iter().enumerate() {
            let cfg = self.cfg.with_overrides(&sets)?;
            let opts = self.options(&cfg, episodes, greedy, seed, 0)?;
            let (eps, _) = self.run_episodes(&cfg, engine, &opts, |_, _| {})?;
            maps.push(MapResult {
                map: name,
                summary: summarise(&eps),
            });
            progress(i + 1);
        }
        Ok(Generalization {
            checkpoint: self.path.display().to_string(),
            update: self.checkpoint.update,
            episodes,
            greedy,
            maps,
        })
    }

    /// Puts the table into the summary of the run directory the checkpoint
    /// sits in, when it sits in one that has a summary.
    pub fn record_generalization(&self, table: &Generalization) -> Result<()> {
        let Some(dir) = RunDir::of_checkpoint(&self.path) else {
            return Ok(());
        };
        let dir = RunDir::open(&dir)?;
        if let Some(mut summary) = dir.read_summary() {
            summary.generalization = Some(table.clone());
            dir.write_summary(&summary)?;
        }
        Ok(())
    }
}

/// The run directory `dir` with `agent` names: agent K's own directory in a
/// population, else `dir` itself.
fn agent_dir(dir: &Path, agent: Option<u32>) -> Result<RunDir> {
    let run = RunDir::open(dir)?;
    if !run.is_population() {
        if let Some(k) = agent {
            bail!(
                Input,
                "--agent {k}: {} is not a population's run directory",
                dir.display()
            );
        }
        return Ok(run);
    }
    let config = run.path.join("config.toml");
    let agents = std::fs::read_to_string(&config)
        .ok()
        .and_then(|t| Config::from_toml(&t).ok())
        .map(|c| c.population.agents as usize)
        .or_checkpoint_with(|| format!("cannot read the population's {}", config.display()))?;
    let best = run
        .read_summary()
        .and_then(|s| Some(s.agents?.first()?.agent))
        .map_or(String::new(), |b| {
            format!("; summary.json ranks agent {b} first")
        });
    let last = agents.saturating_sub(1);
    match agent {
        None => bail!(
            Input,
            "{} holds a population of {agents} agents: pick one with --agent K (0..={last}){best}",
            dir.display()
        ),
        Some(k) if k as usize >= agents => bail!(
            Input,
            "--agent {k} is out of range: the population in {} has {agents} agents (0..={last})",
            dir.display()
        ),
        Some(k) => RunDir::open(&run.agent_path(k as usize)),
    }
}

/// The held-out maps of `eval --generalization`, as (name, `--set`s): the
/// training map first, then random obstacles at other densities, rooms and a maze.
pub fn held_out_maps(cfg: &Config) -> Vec<(String, Vec<String>)> {
    let trained = format!(
        "{} (trained){}",
        value_name(&cfg.env.map),
        if cfg.env.map == MapKind::Random {
            format!(", density {}", cfg.env.density)
        } else {
            String::new()
        }
    );
    let mut out = vec![(trained, Vec::new())];
    for d in [0.0f32, 0.05, 0.1, 0.2, 0.3] {
        if !(cfg.env.map == MapKind::Random && cfg.env.density == d) {
            out.push((
                format!("random, density {d}"),
                vec!["env.map=\"random\"".into(), format!("env.density={d}")],
            ));
        }
    }
    for m in ["rooms", "maze"] {
        if value_name(&cfg.env.map) != m {
            out.push((m.to_string(), vec![format!("env.map=\"{m}\"")]));
        }
    }
    out
}
