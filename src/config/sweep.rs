//! Populations (many agents in one run): the `[population]` config
//! section, `--sweep` parsing, and the config of each agent, which is the
//! single-agent run that agent reproduces bit for bit.

use crate::config::{check_key, known_keys, Checked, Config};
use crate::error::{Classify, Context};
use crate::{bail, Result};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PopulationConfig {
    /// Agents trained side by side (1..=1024), each on train.num_envs / agents envs with its own networks, Adam state, seed and metrics; 1 with a sweep means one per combination.
    pub agents: u32,
    /// Per-agent values, each "key=v1,v2,..." (a key of SWEEPABLE); agent k takes combination k mod the cross product's size.
    pub sweep: Vec<String>,
}

impl Default for PopulationConfig {
    fn default() -> Self {
        PopulationConfig {
            agents: 1,
            sweep: Vec::new(),
        }
    }
}

/// The settings a sweep may give each agent its own value of: the rest are
/// shared, since one set of kernels and buffers serves every agent.
pub const SWEEPABLE: [&str; 16] = [
    "train.lr",
    "train.ent_coef",
    "train.clip_coef",
    "train.vf_coef",
    "train.gamma",
    "train.gae_lambda",
    "train.max_grad_norm",
    "train.seed",
    "train.anneal_lr",
    "train.adam_beta1",
    "train.adam_beta2",
    "train.adam_eps",
    "env.progress",
    "env.step_cost",
    "env.collision",
    "env.goal",
];

/// Settings that fix buffer or kernel shapes (named apart in the sweep error).
const SHAPE_KEYS: [&str; 12] = [
    "agent.hidden",
    "env.width",
    "env.height",
    "env.rays",
    "env.target_shown",
    "env.dynamics",
    "env.map",
    "train.num_envs",
    "train.rollout_len",
    "train.minibatches",
    "train.minibatch_size",
    "train.algo",
];

/// One `--sweep` entry: the full key and its values as TOML text.
#[derive(Clone, Debug, PartialEq)]
pub struct Sweep {
    pub key: String,
    pub values: Vec<String>,
}

impl Sweep {
    /// Reads "key=v1,v2,..."; `key` may leave out its section when that is unambiguous.
    pub fn parse(text: &str) -> Result<Sweep> {
        let (key, values) = text.split_once('=').or_input(format_args!(
            "sweep '{text}': expected key=v1,v2,..., e.g. train.lr=3e-4,1e-3"
        ))?;
        let key = key.trim();
        let full = if key.contains('.') {
            key.to_string()
        } else {
            let found: Vec<String> = known_keys()
                .into_iter()
                .filter(|(_, k)| k == key)
                .map(|(s, k)| format!("{s}.{k}"))
                .collect();
            match found.as_slice() {
                [one] => one.clone(),
                [] => bail!(Input, "sweep '{text}': no config key is called '{key}'"),
                many => bail!(
                    Input,
                    "sweep '{text}': '{key}' is ambiguous: use one of {}",
                    many.join(", ")
                ),
            }
        };
        if !SWEEPABLE.contains(&full.as_str()) {
            if let Some((s, k)) = full.split_once('.') {
                check_key(s, k).with_context(|| format!("sweep '{text}'"))?;
            }
            let why = if SHAPE_KEYS.contains(&full.as_str()) {
                "it changes buffer shapes, which every agent of a population shares"
            } else {
                "every agent of a population shares it"
            };
            bail!(
                Input,
                "cannot sweep '{full}': {why}; sweepable keys: {}",
                SWEEPABLE.join(", ")
            );
        }
        let values: Vec<String> = values
            .split(',')
            .map(|v| v.trim().to_string())
            .filter(|v| !v.is_empty())
            .collect();
        if values.is_empty() {
            bail!(Input, "sweep '{text}': give at least one value after '='");
        }
        Ok(Sweep { key: full, values })
    }
}

impl Config {
    /// The number of value combinations of the sweeps (1 without any).
    pub fn combinations(&self) -> Result<usize> {
        Ok(self.sweeps()?.iter().map(|s| s.values.len()).product())
    }

    /// The sweeps of `population.sweep`, parsed.
    pub fn sweeps(&self) -> Result<Vec<Sweep>> {
        let sweeps: Vec<Sweep> = self
            .population
            .sweep
            .iter()
            .map(|s| Sweep::parse(s))
            .collect::<Result<_>>()?;
        for (i, s) in sweeps.iter().enumerate() {
            if sweeps[..i].iter().any(|o| o.key == s.key) {
                bail!(
                    Input,
                    "'{}' is swept twice: give all its values in one sweep, {}=V1,V2,...",
                    s.key,
                    s.key
                );
            }
        }
        Ok(sweeps)
    }
}

impl Checked {
    /// This config with `sweeps` (each `KEY=V1,V2,...`) appended to
    /// `population.sweep`. Unless `agents_given` (the caller fixed
    /// `population.agents`), a population sized to the old sweep gets one
    /// agent per combination of the new one.
    pub fn with_sweeps(&self, sweeps: &[String], agents_given: bool) -> Result<Checked> {
        if sweeps.is_empty() {
            return Ok(self.clone());
        }
        let mut cfg = self.config().clone();
        let combos_before = cfg.combinations().unwrap_or(1);
        cfg.population.sweep.extend(sweeps.iter().cloned());
        if !agents_given && cfg.population.agents as usize == combos_before {
            // population.agents = 1 resolves to the combinations.
            cfg.population.agents = 1;
        }
        cfg.with_overrides(&[]).context("--sweep")
    }
}
