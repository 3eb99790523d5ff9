//! What `gridnav train` writes for a population (`--agents K`): one
//! single-agent run directory per agent (`agents/agent-NNNN`, its config,
//! metrics, summary and checkpoints), the agents' table in the population's
//! summary, the population curve, and the checkpoints a resume reads back.

use super::train::{curve_points, curve_title};
use anyhow::Context;
use gridnav::checkpoint::Checkpoint;
use gridnav::config::Config;
use gridnav::metrics::Metrics;
use gridnav::plot::{population_curve_png, AgentCurve};
use gridnav::run_dir::{MetricsLog, RunDir};
use gridnav::trainer::Trainer;
use serde_json::{json, Map, Value};
use std::path::PathBuf;

/// A population's config and its agents' newest checkpoints of one update.
pub fn checkpoints(dir: &RunDir) -> anyhow::Result<(Config, Vec<(Checkpoint, PathBuf)>)> {
    let path = dir.path.join("config.toml");
    let text = std::fs::read_to_string(&path)
        .with_context(|| format!("cannot read {}", path.display()))?;
    let cfg = Config::from_toml(&text).with_context(|| format!("{}", path.display()))?;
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
        anyhow::bail!("{} has no checkpoints to resume from", dir.path.display());
    }
    let cks = agent_dirs
        .iter()
        .map(|d| {
            let p = d.checkpoint_path(update);
            Ok((Checkpoint::load(&p)?, p))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok((cfg, cks))
}

/// The swept values of an agent, e.g. {"train.lr": 0.001}.
pub fn sweep_values(cfg: &Config, agent: &Config) -> Map<String, Value> {
    let table = toml::Table::try_from(agent).expect("a config always serialises");
    let mut values = Map::new();
    for s in cfg.sweeps().unwrap_or_default() {
        if let Some((sec, key)) = s.key.split_once('.') {
            let v = &table[sec][key];
            values.insert(s.key.clone(), serde_json::to_value(v).unwrap_or_default());
        }
    }
    values
}

/// The agents' directories, metrics files and last metrics during a run.
pub struct Population {
    cfg: Config,
    root: PathBuf,
    dirs: Vec<RunDir>,
    logs: Vec<MetricsLog>,
    last: Vec<Option<Metrics>>,
    reported: Vec<bool>,
}

impl Population {
    /// Opens (or makes) every agent's directory under `dir` and its metrics
    /// files from `start_update` on, and writes each agent's own config.
    pub fn open(
        dir: &RunDir,
        cfg: &Config,
        trainer: &Trainer,
        start_update: u32,
    ) -> anyhow::Result<Self> {
        // Checkpoints live in the agents' directories.
        let _ = std::fs::remove_dir(dir.path.join("checkpoints"));
        let (mut dirs, mut logs) = (Vec::new(), Vec::new());
        for k in 0..trainer.agent_count() {
            let path = dir.agent_path(k);
            let d = if path.join("config.toml").exists() {
                RunDir::open(&path)?
            } else {
                RunDir::create(&path)?
            };
            d.write_config(trainer.agent_config(k))?;
            logs.push(d.metrics_log(start_update)?);
            dirs.push(d);
        }
        Ok(Population {
            cfg: cfg.clone(),
            root: dir.path.clone(),
            last: vec![None; dirs.len()],
            // Agents that stopped before a resume were reported then.
            reported: (0..dirs.len())
                .map(|k| trainer.agent_stopped(k).is_some())
                .collect(),
            dirs,
            logs,
        })
    }

    /// Agent `k`'s run directory.
    pub fn dir(&self, k: usize) -> &RunDir {
        &self.dirs[k]
    }

    /// Appends each learning agent's metrics of the update just run; returns
    /// a warning line for each agent that stopped in it.
    pub fn record(&mut self, trainer: &Trainer) -> anyhow::Result<Vec<String>> {
        let mut warnings = Vec::new();
        for k in 0..self.dirs.len() {
            if let Some(m) = &trainer.agent_metrics()[k] {
                self.logs[k].append(m)?;
                self.last[k] = Some(m.clone());
            }
            if let (Some(why), false) = (trainer.agent_stopped(k), self.reported[k]) {
                self.reported[k] = true;
                warnings.push(format!(
                    "warning: agent {k} stopped learning at {why}; the other agents go on"
                ));
            }
        }
        Ok(warnings)
    }

    /// "  best R (agent k)": the best return among the agents this update.
    pub fn best_of_update(trainer: &Trainer) -> String {
        trainer
            .agent_metrics()
            .iter()
            .enumerate()
            .filter_map(|(k, m)| Some((k, m.as_ref()?.mean_return?)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map_or(String::new(), |(k, r)| format!("  best {r:.2} (agent {k})"))
    }

    /// Adds `population` and the ranked `agents` table to the run's summary.
    pub fn add_to_summary(&self, s: &mut Value, trainer: &Trainer, ck_update: Option<u32>) {
        let k_agents = self.dirs.len();
        s["population"] = json!({
            "agents": k_agents,
            "envs_per_agent": self.cfg.train.num_envs / self.cfg.population.agents,
            "sweep": self.cfg.population.sweep,
            "stopped": (0..k_agents).filter(|&k| trainer.agent_stopped(k).is_some()).count(),
        });
        let mut rows: Vec<Value> = (0..k_agents)
            .map(|k| {
                let ac = trainer.agent_config(k);
                let m = &self.last[k];
                json!({
                    "agent": k,
                    "seed": ac.train.seed,
                    "values": sweep_values(&self.cfg, ac),
                    "status": if trainer.agent_stopped(k).is_some() { "stopped" } else { "learning" },
                    "stopped": trainer.agent_stopped(k),
                    "final_return": m.as_ref().and_then(|m| m.mean_return),
                    "final": m,
                    "checkpoint": ck_update.map(|u| self.dirs[k].checkpoint_path(u).display().to_string()),
                })
            })
            .collect();
        // Best final return first; agents with none, or stopped, last.
        let rank_key = |v: &Value| {
            if v["status"] == "learning" {
                v["final_return"].as_f64()
            } else {
                None
            }
        };
        rows.sort_by(|x, y| {
            rank_key(y)
                .partial_cmp(&rank_key(x))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
        for (i, row) in rows.iter_mut().enumerate() {
            row["rank"] = (i + 1).into();
        }
        s["agents"] = rows.into();
    }

    /// Each agent's own `summary.json`, so its directory reads as a run of
    /// its own: `common` (version, preset, engine) plus the agent's fields.
    pub fn write_summaries(
        &self,
        trainer: &Trainer,
        status: &str,
        ck_update: Option<u32>,
        common: &Value,
    ) -> anyhow::Result<()> {
        for (k, d) in self.dirs.iter().enumerate() {
            let ac = trainer.agent_config(k);
            let mut s = common.clone();
            for (key, v) in [
                (
                    "status",
                    json!(if trainer.agent_stopped(k).is_some() {
                        "stopped"
                    } else {
                        status
                    }),
                ),
                ("stopped", json!(trainer.agent_stopped(k))),
                ("population", json!(self.root.display().to_string())),
                ("agent", json!(k)),
                ("seed", json!(ac.train.seed)),
                ("values", Value::Object(sweep_values(&self.cfg, ac))),
                ("updates", json!(trainer.updates_done())),
                ("final", json!(self.last[k])),
                (
                    "checkpoint",
                    json!(ck_update.map(|u| d.checkpoint_path(u).display().to_string())),
                ),
            ] {
                s[key] = v;
            }
            d.write_summary(&s)?;
        }
        Ok(())
    }

    /// `curve.png`: each agent's curve from its own `metrics.jsonl`,
    /// coloured by sweep combination, under the mean and a band.
    pub fn write_curve(&self, trainer: &Trainer) -> anyhow::Result<()> {
        let combos = self.cfg.combinations()?;
        let groups: Vec<String> = (0..combos)
            .map(|c| {
                let v = sweep_values(&self.cfg, trainer.agent_config(c));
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
            curve_title(trainer.agent_config(0))
        );
        population_curve_png(&self.root.join("curve.png"), &title, &agents, &groups)
    }

    /// "best agent: k (values), seed s, return r; ..." from the final summary.
    pub fn best_line(summary: &Value) -> String {
        let best = &summary["agents"][0];
        let values = best["values"].as_object().map_or(String::new(), |v| {
            let parts: Vec<String> = v.iter().map(|(k, v)| format!("{k}={v}")).collect();
            if parts.is_empty() {
                String::new()
            } else {
                format!(" ({})", parts.join(", "))
            }
        });
        format!(
            "best agent: {}{values}, seed {}, return {}; summary.json ranks all {}",
            best["agent"],
            best["seed"],
            best["final_return"]
                .as_f64()
                .map_or("-".into(), |r| format!("{r:.2}")),
            summary["agents"].as_array().map_or(0, Vec::len)
        )
    }
}
