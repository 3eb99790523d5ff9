//! What a population's run writes beside its own files: one single-agent
//! run directory per agent (`agents/agent-NNNN`: its config, metrics, event files,
//! summary and checkpoints), the ranked agents table, the population curve,
//! and the agents' checkpoints a resume reads back.

use super::curve::{curve_points, curve_title};
use super::summary::{AgentRow, PopulationInfo, Status};
use super::Header;
use crate::bail;
use crate::config::{Checked, Config};
use crate::error::{Classify, Result};
use crate::learn::checkpoint::Checkpoint;
use crate::learn::trainer::Trainer;
use crate::out::metrics::Metrics;
use crate::out::plot::{population_curve_png, AgentCurve};
use crate::out::tensorboard::TensorBoardLog;
use crate::run::dir::{MetricsLog, RunDir};
use serde_json::{Map, Value};
use std::path::PathBuf;

/// A population's config and its agents' newest checkpoints of one update.
pub fn checkpoints(dir: &RunDir) -> Result<(Checked, Vec<(Checkpoint, PathBuf)>)> {
    let path = dir.path.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .or_checkpoint_with(|| format!("cannot read {}", path.display()))?;
    let cfg =
        Config::from_saved_toml(&text).or_checkpoint_with(|| format!("{}", path.display()))?;
    let agent_dirs: Vec<RunDir> = (0..cfg.population.agents as usize)
        .map(|k| RunDir {
            path: dir.agent_path(k),
        })
        .collect();
    // Every agent is checkpointed at the same updates; take the newest they all have.
    let update = agent_dirs
        .iter()
        .map(|d| d.checkpoints().last().map_or(0, |c| c.0))
        .min()
        .unwrap_or(0);
    if update == 0 {
        bail!(
            Input,
            "{} has no checkpoints to resume from",
            dir.path.display()
        );
    }
    let cks = agent_dirs
        .iter()
        .map(|d| {
            let p = d.checkpoint_path(update);
            Ok((Checkpoint::load(&p)?, p))
        })
        .collect::<Result<Vec<_>>>()?;
    Ok((cfg, cks))
}

/// The swept values of an agent, e.g. `{"train.lr": 0.001}`.
pub fn sweep_values(cfg: &Config, agent: &Config) -> Map<String, Value> {
    let mut values = Map::new();
    let Ok(table) = toml::Table::try_from(agent) else {
        return values;
    };
    for s in cfg.sweeps().unwrap_or_default() {
        if let Some(v) = s
            .key
            .split_once('.')
            .and_then(|(sec, key)| table.get(sec)?.get(key))
        {
            values.insert(s.key.clone(), serde_json::to_value(v).unwrap_or_default());
        }
    }
    values
}

/// The agents' directories, metrics files and last metrics during a run.
pub(super) struct Population {
    cfg: Checked,
    root: PathBuf,
    dirs: Vec<RunDir>,
    logs: Vec<MetricsLog>,
    /// Each agent's event files (none when `run.tensorboard` is off).
    tb: Vec<TensorBoardLog>,
    last: Vec<Option<Metrics>>,
    reported: Vec<bool>,
}

impl Population {
    /// Opens (or makes) every agent's directory under `dir` and its metrics
    /// files from `start_update` on, and writes each agent's own config.
    pub fn open(dir: &RunDir, trainer: &Trainer, start_update: u32) -> Result<Self> {
        // Checkpoints live in the agents' directories.
        let _ = std::fs::remove_dir(dir.path.join("checkpoints"));
        let (mut dirs, mut logs, mut tb) = (Vec::new(), Vec::new(), Vec::new());
        for k in 0..trainer.agent_count() {
            let path = dir.agent_path(k);
            let d = if path.join("config.toml").exists() {
                RunDir::open(&path)?
            } else {
                RunDir::create(&path)?
            };
            d.write_config(trainer.agent_config(k)?)?;
            logs.push(d.metrics_log(start_update)?);
            if trainer.config().run.tensorboard {
                tb.push(TensorBoardLog::open(&path, start_update)?);
            }
            dirs.push(d);
        }
        Ok(Population {
            cfg: trainer.config().clone(),
            root: dir.path.clone(),
            last: vec![None; dirs.len()],
            // Agents that stopped before a resume were reported then.
            reported: (0..dirs.len())
                .map(|k| stopped_why(trainer, k).is_some())
                .collect(),
            dirs,
            logs,
            tb,
        })
    }

    /// Agent `k`'s run directory.
    pub fn dir(&self, k: usize) -> &RunDir {
        &self.dirs[k]
    }

    /// Appends each learning agent's metrics of the update just run; returns
    /// a warning line for each agent that stopped in it.
    pub fn record(&mut self, trainer: &Trainer) -> Result<Vec<String>> {
        let mut warnings = Vec::new();
        for k in 0..self.dirs.len() {
            if let Some(m) = &trainer.agent_metrics()[k] {
                self.logs[k].append(m)?;
                if let Some(tb) = self.tb.get_mut(k) {
                    tb.append(m)?;
                }
                self.last[k] = Some(m.clone());
            }
            if let (Some(why), false) = (stopped_why(trainer, k), self.reported[k]) {
                self.reported[k] = true;
                warnings.push(format!(
                    "warning: agent {k} stopped learning at {why}; the other agents go on"
                ));
            }
        }
        Ok(warnings)
    }

    /// The population's shape and its agents ranked by final return (best first).
    pub fn table(
        &self,
        trainer: &Trainer,
        ck_update: Option<u32>,
    ) -> (PopulationInfo, Vec<AgentRow>) {
        let k_agents = self.dirs.len();
        let stopped = (0..k_agents)
            .filter(|&k| stopped_why(trainer, k).is_some())
            .count();
        let info = PopulationInfo {
            agents: k_agents as u32,
            envs_per_agent: self.cfg.train.num_envs / self.cfg.population.agents,
            sweep: self.cfg.population.sweep.clone(),
            stopped: stopped as u32,
        };
        let mut rows: Vec<AgentRow> = (trainer.agent_configs().enumerate())
            .map(|(k, ac)| {
                let m = &self.last[k];
                let why = stopped_why(trainer, k);
                AgentRow {
                    rank: 0,
                    agent: k as u32,
                    seed: ac.train.seed,
                    values: sweep_values(&self.cfg, ac),
                    status: if why.is_some() { "stopped" } else { "learning" }.into(),
                    stopped: why.map(String::from),
                    final_return: m.as_ref().and_then(|m| m.mean_return),
                    final_metrics: m.clone(),
                    checkpoint: ck_update
                        .map(|u| self.dirs[k].checkpoint_path(u).display().to_string()),
                }
            })
            .collect();
        // Best final return first; agents with none, or stopped, last.
        let rank_key = |r: &AgentRow| r.stopped.is_none().then_some(r.final_return).flatten();
        rows.sort_by(|x, y| {
            rank_key(y)
                .partial_cmp(&rank_key(x))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        for (i, row) in rows.iter_mut().enumerate() {
            row.rank = i as u32 + 1;
        }
        (info, rows)
    }

    /// Each agent's own `summary.json`, so its directory reads as a run of its own.
    pub fn write_summaries(
        &self,
        trainer: &Trainer,
        header: &Header,
        status: Status,
        ck_update: Option<u32>,
    ) -> Result<()> {
        for (k, d) in self.dirs.iter().enumerate() {
            let ac = trainer.agent_config(k)?;
            let why = trainer.agent_stopped(k)?;
            let mut s = header.summary(
                if why.is_some() {
                    Status::Stopped
                } else {
                    status
                },
                ac.train.seed,
                trainer.updates_done(),
            );
            s.final_metrics = self.last[k].clone();
            s.checkpoint = ck_update.map(|u| d.checkpoint_path(u).display().to_string());
            s.population_dir = Some(self.root.display().to_string());
            s.agent = Some(k as u32);
            s.values = Some(sweep_values(&self.cfg, ac));
            s.stopped = why.map(String::from);
            d.write_summary(&s)?;
        }
        Ok(())
    }

    /// `curve.png`: each agent's curve from its own `metrics.jsonl`,
    /// coloured by sweep combination, under the mean and a band.
    pub fn write_curve(&self, trainer: &Trainer) -> Result<()> {
        let combos = self.cfg.combinations()?;
        let groups: Vec<String> = (trainer.agent_configs().take(combos))
            .map(|ac| {
                let v = sweep_values(&self.cfg, ac);
                v.iter()
                    .map(|(k, v)| format!("{k}={v}"))
                    .collect::<Vec<_>>()
                    .join(", ")
            })
            .filter(|s| !s.is_empty())
            .collect();
        let mut agents = Vec::new();
        for (k, d) in self.dirs.iter().enumerate() {
            agents.push(AgentCurve {
                group: k % combos,
                points: curve_points(d)?,
            });
        }
        let title = format!(
            "{} agents x {}",
            self.dirs.len(),
            curve_title(trainer.agent_config(0)?)
        );
        population_curve_png(&self.root.join("curve.png"), &title, &agents, &groups)
    }
}

/// Why agent `k` of `trainer` stopped, if it did (`k` is one of its agents).
fn stopped_why(trainer: &Trainer, k: usize) -> Option<&str> {
    trainer.agent_stopped(k).ok().flatten()
}
