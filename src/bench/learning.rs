//! Learning quality (`gridnav bench --learning`): how much return a config
//! reaches per env step, over several seeds.
//!
//! A configuration is trained as one population whose agents differ only in
//! their seed (`--sweep train.seed=1,...,S`), so every configuration sees the
//! same seeds and each agent is exactly the single run of its seed. From each
//! agent's per-update metrics it reports, at fixed budgets of env steps per
//! agent, the mean return of the episodes that ended in the last
//! [`WINDOW`] of the budget, and the area under the return curve; then the
//! spread of those figures over the seeds (median and quartiles). Training
//! is deterministic on one backend, so the figures are too: a change in
//! defaults or in the learning code shows as a change in them.

use crate::config::{Checked, Config};
use crate::error::Classify;
use crate::out::metrics::Metrics;
use crate::out::plot::{quartile_bands_png, QuartileBand};
use crate::run::dir::RunDir;
use crate::run::sweep_values;
use crate::{bail, Error, Result};
use serde::Serialize;
use std::path::Path;

/// The budgets of env steps per agent reported by default: 1, 2, 5 and 10 M.
pub const DEFAULT_BUDGETS: [u64; 4] = [1_000_000, 2_000_000, 5_000_000, 10_000_000];

/// The return at a budget B is that of the episodes that ended after
/// (1 - WINDOW) * B env steps, up to the first update that reaches B: one
/// update's episodes alone are a few hundred, and a tenth of the budget
/// spans enough updates to smooth them while lagging the policy little.
pub const WINDOW: f64 = 0.1;

/// Env steps and episodes of one agent's update, as its metrics give them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdatePoint {
    /// Env steps of this agent so far.
    pub env_steps: u64,
    /// Episodes that ended in the update.
    pub episodes: u32,
    /// Their mean return (meaningful only when `episodes > 0`).
    pub mean_return: f64,
}

impl UpdatePoint {
    pub fn of(m: &Metrics) -> UpdatePoint {
        UpdatePoint {
            env_steps: m.env_steps,
            episodes: m.episodes,
            mean_return: m.mean_return.unwrap_or(f64::NAN),
        }
    }
}

/// One seed's training curve.
#[derive(Clone, Debug, PartialEq)]
pub struct SeedCurve {
    pub seed: u32,
    pub points: Vec<UpdatePoint>,
}

/// One configuration: its seeds' curves and the config they share.
#[derive(Clone, Debug)]
pub struct Configuration {
    pub label: String,
    /// The first seed's config (the others differ only in `train.seed`).
    pub config: Config,
    pub seeds: Vec<SeedCurve>,
}

/// The spread of one figure over the seeds: quartiles with linear
/// interpolation between order statistics (numpy's default), min, max, mean.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Quartiles {
    pub n: usize,
    pub min: f64,
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
    pub max: f64,
    pub mean: f64,
}

impl Quartiles {
    /// Of the finite values; `None` when there are none.
    pub fn of(values: &[f64]) -> Option<Quartiles> {
        let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| {
            let pos = q * (v.len() - 1) as f64;
            let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
            v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
        };
        Some(Quartiles {
            n: v.len(),
            min: v[0],
            q1: at(0.25),
            median: at(0.5),
            q3: at(0.75),
            max: v[v.len() - 1],
            mean: v.iter().sum::<f64>() / v.len() as f64,
        })
    }
}

/// The index of the first update that reaches `budget` env steps.
fn reaching(points: &[UpdatePoint], budget: u64) -> Option<usize> {
    points.iter().position(|p| p.env_steps >= budget)
}

/// The mean return of the episodes that ended in the window of `budget`
/// ([`WINDOW`]), each episode counted once; `None` when the curve does not
/// reach the budget or no episode ended in the window.
pub fn return_at(points: &[UpdatePoint], budget: u64) -> Option<f64> {
    let last = reaching(points, budget)?;
    let from = (1.0 - WINDOW) * budget as f64;
    let (mut sum, mut n) = (0.0, 0u64);
    for p in &points[..=last] {
        if p.env_steps as f64 > from && p.episodes > 0 && p.mean_return.is_finite() {
            sum += p.mean_return * p.episodes as f64;
            n += p.episodes as u64;
        }
    }
    (n > 0).then(|| sum / n as f64)
}

/// The area under the return curve up to `budget`, divided by its width:
/// the mean over the updates up to the first that reaches the budget of each
/// update's mean return, leaving out the updates in which no episode had
/// ended yet (an update's env steps are the same throughout one run, so
/// every update weighs the same width).
pub fn area_under_curve(points: &[UpdatePoint], budget: u64) -> Option<f64> {
    let last = reaching(points, budget)?;
    let vals: Vec<f64> = points[..=last]
        .iter()
        .filter(|p| p.episodes > 0 && p.mean_return.is_finite())
        .map(|p| p.mean_return)
        .collect();
    (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64)
}

/// One figure at one budget: each seed's value and their spread.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AtBudget {
    /// Env steps per agent.
    pub env_steps: u64,
    /// Per seed, in seed order; null where the seed has no value.
    pub per_seed: Vec<Option<f64>>,
    pub spread: Option<Quartiles>,
}

/// The quartiles over the seeds of one update of the curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct CurveRow {
    pub update: u32,
    pub env_steps: u64,
    pub q1: f64,
    pub median: f64,
    pub q3: f64,
}

/// A configuration's figures.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Report {
    pub label: String,
    pub seeds: Vec<u32>,
    pub envs_per_agent: u32,
    pub rollout_len: u32,
    pub updates: usize,
    /// Mean return at each budget ([`return_at`]).
    pub mean_return: Vec<AtBudget>,
    /// [`area_under_curve`] up to the largest budget every seed reaches.
    pub auc: Option<AtBudget>,
    /// Per update, the quartiles over the seeds of its mean return.
    pub curve: Vec<CurveRow>,
    /// The config of the first seed, as TOML.
    pub config: toml::Value,
}

impl Configuration {
    /// The figures at `budgets` (env steps per agent).
    pub fn report(&self, budgets: &[u64]) -> Report {
        let at = |f: &dyn Fn(&[UpdatePoint]) -> Option<f64>, b: u64| {
            let per_seed: Vec<Option<f64>> = self.seeds.iter().map(|s| f(&s.points)).collect();
            let vals: Vec<f64> = per_seed.iter().flatten().copied().collect();
            AtBudget {
                env_steps: b,
                spread: Quartiles::of(&vals),
                per_seed,
            }
        };
        let reached = |b: u64| self.seeds.iter().all(|s| reaching(&s.points, b).is_some());
        let mean_return = budgets
            .iter()
            .filter(|&&b| reached(b))
            .map(|&b| at(&|p| return_at(p, b), b))
            .collect();
        let auc = budgets
            .iter()
            .copied()
            .filter(|&b| reached(b))
            .max()
            .map(|b| at(&|p| area_under_curve(p, b), b));
        let updates = self.seeds.iter().map(|s| s.points.len()).max().unwrap_or(0);
        let curve = (0..updates)
            .filter_map(|u| {
                let vals: Vec<f64> = self
                    .seeds
                    .iter()
                    .filter_map(|s| s.points.get(u))
                    .filter(|p| p.episodes > 0)
                    .map(|p| p.mean_return)
                    .collect();
                let q = Quartiles::of(&vals)?;
                let steps = self.seeds.iter().find_map(|s| s.points.get(u))?.env_steps;
                Some(CurveRow {
                    update: u as u32 + 1,
                    env_steps: steps,
                    q1: q.q1,
                    median: q.median,
                    q3: q.q3,
                })
            })
            .collect();
        Report {
            label: self.label.clone(),
            seeds: self.seeds.iter().map(|s| s.seed).collect(),
            envs_per_agent: self.config.train.num_envs,
            rollout_len: self.config.train.rollout_len,
            updates,
            mean_return,
            auc,
            curve,
            config: toml::Value::try_from(&self.config)
                .unwrap_or(toml::Value::Table(Default::default())),
        }
    }
}

/// The population that trains `base` on `seeds`: one agent per seed with
/// `envs_per_agent` envs of `rollout_len` steps, for the updates that reach
/// the largest budget, with no event files and one checkpoint at the end.
pub fn population_config(
    base: &Config,
    seeds: &[u32],
    envs_per_agent: u32,
    rollout_len: u32,
    max_budget: u64,
) -> Result<Checked> {
    if seeds.is_empty() || envs_per_agent == 0 || rollout_len == 0 || max_budget == 0 {
        bail!(
            Input,
            "--seeds, --learning-envs, --rollout-len and every budget must be >= 1"
        );
    }
    if base.population != crate::config::PopulationConfig::default() {
        bail!(
            Input,
            "bench --learning sweeps the seeds itself: drop population.* from the config"
        );
    }
    let per_update = envs_per_agent as u64 * rollout_len as u64;
    let updates = max_budget.div_ceil(per_update);
    if updates > 1 << 30 {
        bail!(
            Input,
            "the largest budget needs {updates} updates: use fewer env steps"
        );
    }
    let num_envs = (seeds.len() as u64) * envs_per_agent as u64;
    if num_envs > u32::MAX as u64 {
        bail!(
            Input,
            "{} seeds x {envs_per_agent} envs is too many envs",
            seeds.len()
        );
    }
    let list: Vec<String> = seeds.iter().map(u32::to_string).collect();
    let mut cfg = base
        .with_overrides(&[
            format!("train.num_envs={num_envs}"),
            format!("train.rollout_len={rollout_len}"),
            format!("train.updates={updates}"),
            "run.tensorboard=false".into(),
            "run.checkpoint_every=0".into(),
        ])?
        .into_config();
    cfg.population.agents = 1;
    cfg.population.sweep = vec![format!("train.seed={}", list.join(","))];
    // population.agents = 1 with a sweep resolves to one agent per seed.
    cfg.with_overrides(&[])
}

/// The configurations of a run directory: a population's agents grouped by
/// their swept values other than the seed (one group per combination), or a
/// single run as one configuration of one seed. Labels start with `name`
/// and add the swept values when the population has any besides the seed.
pub fn read_run(dir: &Path, name: &str) -> Result<Vec<Configuration>> {
    if !dir.is_dir() {
        bail!(Checkpoint, "{} is not a run directory", dir.display());
    }
    let run = RunDir {
        path: dir.to_path_buf(),
    };
    // A run directory that cannot be read is the directory's problem, like a checkpoint's.
    let read = |d: &RunDir| -> Result<(Config, SeedCurve)> {
        let path = d.path.join("config.toml");
        let text = std::fs::read_to_string(&path)
            .or_checkpoint(format_args!("cannot read {}", path.display()))?;
        let cfg = Config::from_saved_toml(&text)
            .map_err(|e| e.context(path.display()).into_kind(Error::Checkpoint))?;
        let points = d
            .read_metrics()
            .map_err(|e| Error::checkpoint(format!("{e:#}")))?
            .into_iter()
            .map(|v| serde_json::from_value::<Metrics>(v).map(|m| UpdatePoint::of(&m)))
            .collect::<Result<Vec<_>, _>>()
            .or_checkpoint(format_args!(
                "{}: a metrics row does not parse",
                d.path.display()
            ))?;
        let seed = cfg.train.seed;
        Ok((cfg.into_config(), SeedCurve { seed, points }))
    };
    if !run.is_population() {
        let (config, curve) = read(&run)?;
        return Ok(vec![Configuration {
            label: name.to_string(),
            config,
            seeds: vec![curve],
        }]);
    }
    let (pop, _) = read(&run)?;
    let mut groups: Vec<(serde_json::Map<String, serde_json::Value>, Configuration)> = Vec::new();
    for k in 0..pop.population.agents as usize {
        let (cfg, curve) = read(&RunDir {
            path: run.agent_path(k),
        })?;
        let mut values = sweep_values(&pop, &cfg);
        values.remove("train.seed");
        match groups.iter_mut().find(|g| g.0 == values) {
            Some(g) => g.1.seeds.push(curve),
            None => {
                let mut label = name.to_string();
                for (key, v) in &values {
                    let short = key.strip_prefix("train.").unwrap_or(key);
                    // Swept f32 settings read back as f64: 0.03 would show as
                    // 0.029999999329447746; f32's shortest form is the value given.
                    let v = match v.as_f64() {
                        Some(f) if !v.is_i64() && !v.is_u64() => (f as f32).to_string(),
                        _ => v.to_string(),
                    };
                    label += &format!(" {short}={v}");
                }
                groups.push((
                    values,
                    Configuration {
                        label,
                        config: cfg,
                        seeds: vec![curve],
                    },
                ));
            }
        }
    }
    Ok(groups.into_iter().map(|g| g.1).collect())
}

/// The benchmark's JSON: the budgets, the window and every configuration's report.
pub fn to_json(reports: &[Report], budgets: &[u64]) -> serde_json::Value {
    serde_json::json!({
        "gridnav_version": env!("CARGO_PKG_VERSION"),
        "budgets_env_steps": budgets,
        "window": WINDOW,
        "configurations": reports,
    })
}

/// The curves as a PNG: per configuration its median over an interquartile band.
pub fn write_png(path: &Path, title: &str, reports: &[Report]) -> Result<()> {
    let bands: Vec<QuartileBand> = reports
        .iter()
        .map(|r| QuartileBand {
            label: format!("{} ({} seeds)", r.label, r.seeds.len()),
            points: r
                .curve
                .iter()
                .map(|c| (c.env_steps as f64, c.q1, c.median, c.q3))
                .collect(),
        })
        .collect();
    quartile_bands_png(path, title, &bands)
}

/// "1M", "2.5M", "500k": a budget as the table's header names it.
pub fn budget_name(b: u64) -> String {
    if b >= 1_000_000 {
        let m = b as f64 / 1e6;
        format!("{}M", trim(m))
    } else {
        format!("{}k", trim(b as f64 / 1e3))
    }
}

fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(env_steps: u64, episodes: u32, mean_return: f64) -> UpdatePoint {
        UpdatePoint {
            env_steps,
            episodes,
            mean_return,
        }
    }

    #[test]
    fn quartiles_interpolate_as_numpy() {
        // numpy.percentile([7, 1, 3, 9, 5], [25, 50, 75]) = 3, 5, 7;
        // of [4, 1, 2, 3]: 1.75, 2.5, 3.25.
        let q = Quartiles::of(&[7.0, 1.0, 3.0, 9.0, 5.0]).unwrap();
        assert_eq!(
            (q.q1, q.median, q.q3, q.min, q.max),
            (3.0, 5.0, 7.0, 1.0, 9.0)
        );
        let q = Quartiles::of(&[4.0, 1.0, 2.0, f64::NAN, 3.0]).unwrap();
        assert_eq!(
            (q.n, q.q1, q.median, q.q3, q.mean),
            (4, 1.75, 2.5, 3.25, 2.5)
        );
        assert!(Quartiles::of(&[f64::NAN]).is_none());
    }

    #[test]
    fn return_at_weights_episodes_in_the_window() {
        let pts = [
            pt(300, 0, f64::NAN),
            pt(600, 2, 10.0),
            pt(900, 1, 40.0),
            pt(1200, 3, 20.0),
        ];
        // Budget 1000: window (900, 1200] holds only the last update.
        assert_eq!(return_at(&pts, 1000), Some(20.0));
        // Budget 1200: window (1080, 1200], the same update.
        assert_eq!(return_at(&pts, 1200), Some(20.0));
        // Budget 650: reached at 900; window (585, 900]: (2*10 + 40) / 3.
        assert_eq!(return_at(&pts, 650), Some(20.0));
        // Budget 200: reached at update 1, no episodes yet.
        assert_eq!(return_at(&pts, 200), None);
        assert_eq!(return_at(&pts, 1201), None);
        // AUC up to 900: updates 2 and 3 (update 1 had no episode).
        assert_eq!(area_under_curve(&pts, 900), Some(25.0));
    }

    #[test]
    fn a_report_covers_the_budgets_every_seed_reaches() {
        let cfg = Config::default();
        let c = Configuration {
            label: "x".into(),
            config: cfg,
            seeds: vec![
                SeedCurve {
                    seed: 1,
                    points: vec![pt(100, 1, 1.0), pt(200, 1, 3.0)],
                },
                SeedCurve {
                    seed: 2,
                    points: vec![pt(100, 1, 5.0), pt(200, 1, 7.0), pt(300, 1, 9.0)],
                },
            ],
        };
        let r = c.report(&[100, 200, 300]);
        assert_eq!(r.mean_return.len(), 2);
        assert_eq!(r.mean_return[1].per_seed, vec![Some(3.0), Some(7.0)]);
        assert_eq!(r.mean_return[1].spread.unwrap().median, 5.0);
        let auc = r.auc.unwrap();
        assert_eq!(
            (auc.env_steps, auc.per_seed.clone()),
            (200, vec![Some(2.0), Some(6.0)])
        );
        assert_eq!(r.curve.len(), 3);
        assert_eq!(r.curve[2].median, 9.0);
        assert_eq!(budget_name(2_500_000), "2.5M");
        assert_eq!(budget_name(500_000), "500k");
    }
}
