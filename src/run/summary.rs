//! `summary.json`: one typed schema for a run, a population and each of its
//! agents, with a version so readers can tell what they hold.
//!
//! Schema version 1. Every run directory has one; fields that do not apply
//! to it are absent (never `null` placeholders), except `final` and
//! `checkpoint`, which are `null` until the first update and checkpoint.
//!
//! | field | in | meaning |
//! | --- | --- | --- |
//! | `schema_version` | all | this schema's version, [`SCHEMA_VERSION`] |
//! | `gridnav_version` | all | the crate version that wrote it |
//! | `status` | all | `completed`, `interrupted`, `failed` (the run) or `stopped` (an agent that stopped learning) |
//! | `preset` | all | the run's name: preset, config file stem, or `resumed` |
//! | `adapter`, `backend`, `engine` | all | where it ran ([`crate::engine::recording::Engine::describe`]) |
//! | `seed` | all | `train.seed` (an agent's own seed in its directory) |
//! | `updates` | all | updates done |
//! | `env_steps`, `episodes` | runs | counters over all envs |
//! | `resumed_from_update` | runs | the checkpoint's update when this session resumed one |
//! | `wall_time_s`, `sps` | runs | this session's wall time and env steps per second |
//! | `final` | all | the last update's metrics |
//! | `checkpoint` | all | the newest checkpoint (a population: a glob over its agents) |
//! | `population` | populations | agents, envs per agent, sweep, agents stopped |
//! | `agents` | populations | every agent ranked by final return ([`AgentRow`]) |
//! | `population_dir`, `agent`, `values`, `stopped` | an agent's | its population, index, swept values, why it stopped |
//! | `generalization` | after `eval --generalization` | the held-out map table ([`Generalization`]) |

use crate::bail;
use crate::env::evaluate::Summary as EvalSummary;
use crate::error::{Classify, Error, Result};
use crate::out::metrics::Metrics;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The version of the schema [`RunSummary`] writes.
pub const SCHEMA_VERSION: u32 = 1;

/// How a run, or an agent of a population, ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Every update ran.
    Completed,
    /// Stopped early (Ctrl-C, or the caller finished it) after a checkpoint.
    Interrupted,
    /// An update failed; the last checkpoint is the last good state.
    Failed,
    /// An agent whose gradient or parameters turned non-finite; the others went on.
    Stopped,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Completed => "completed",
            Status::Interrupted => "interrupted",
            Status::Failed => "failed",
            Status::Stopped => "stopped",
        }
    }
}

/// A population's shape in its summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PopulationInfo {
    /// Agents trained side by side.
    pub agents: u32,
    /// Envs each agent steps.
    pub envs_per_agent: u32,
    /// The sweeps, as given (`KEY=V1,V2,...`).
    pub sweep: Vec<String>,
    /// Agents that stopped learning.
    pub stopped: u32,
}

/// One agent in a population's ranked table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AgentRow {
    /// 1 for the best final return; stopped agents and agents with no return last.
    pub rank: u32,
    pub agent: u32,
    pub seed: u32,
    /// The agent's swept values, e.g. `{"train.lr": 0.001}`.
    pub values: serde_json::Map<String, serde_json::Value>,
    /// `learning` or `stopped`.
    pub status: String,
    /// Why it stopped, when it did.
    pub stopped: Option<String>,
    pub final_return: Option<f64>,
    #[serde(rename = "final")]
    pub final_metrics: Option<Metrics>,
    pub checkpoint: Option<String>,
}

/// `eval --generalization`'s table, kept in the run's summary.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Generalization {
    pub checkpoint: String,
    pub update: u32,
    pub episodes: u32,
    pub greedy: bool,
    pub maps: Vec<MapResult>,
}

/// One held-out map's evaluation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapResult {
    pub map: String,
    pub summary: EvalSummary,
}

/// `summary.json` of a run, a population or one agent (see the module docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub schema_version: u32,
    pub gridnav_version: String,
    pub status: Status,
    pub preset: String,
    pub adapter: String,
    pub backend: String,
    pub engine: String,
    pub seed: u32,
    pub updates: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub env_steps: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episodes: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub resumed_from_update: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wall_time_s: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sps: Option<f64>,
    #[serde(rename = "final")]
    pub final_metrics: Option<Metrics>,
    pub checkpoint: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub population: Option<PopulationInfo>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agents: Option<Vec<AgentRow>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub population_dir: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub values: Option<serde_json::Map<String, serde_json::Value>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stopped: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generalization: Option<Generalization>,
}

impl RunSummary {
    /// Reads `path`; a summary of another schema version is refused.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .or_checkpoint_with(|| format!("cannot read {}", path.display()))?;
        let raw: serde_json::Value = serde_json::from_str(&text)
            .or_checkpoint_with(|| format!("{} is not JSON", path.display()))?;
        match raw["schema_version"].as_u64() {
            Some(v) if v == SCHEMA_VERSION as u64 => {}
            Some(v) => bail!(
                Input,
                "{} has summary schema {v}; this gridnav reads schema {SCHEMA_VERSION}",
                path.display()
            ),
            None => bail!(
                Input,
                "{} has no schema_version: it was written by gridnav before 0.2",
                path.display()
            ),
        }
        serde_json::from_value(raw).or_checkpoint_with(|| format!("{}", path.display()))
    }

    /// Writes `path` atomically (a crash leaves the old summary or the new one).
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(Error::failed)? + "\n";
        crate::out::atomic::write_bytes(path, text.as_bytes())
    }

    /// The best agent of a population's summary: `"best agent: k (values), seed s, return r; ..."`.
    pub fn best_line(&self) -> Option<String> {
        let agents = self.agents.as_ref()?;
        let best = agents.first()?;
        let values: Vec<String> = best
            .values
            .iter()
            .map(|(k, v)| format!("{k}={v}"))
            .collect();
        let values = match values.is_empty() {
            true => String::new(),
            false => format!(" ({})", values.join(", ")),
        };
        Some(format!(
            "best agent: {}{values}, seed {}, return {}; summary.json ranks all {}",
            best.agent,
            best.seed,
            best.final_return.map_or("-".into(), |r| format!("{r:.2}")),
            agents.len()
        ))
    }
}
