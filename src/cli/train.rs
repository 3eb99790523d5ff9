//! `gridnav train`: the update loop with its run directory, progress,
//! checkpoints, resume and Ctrl-C.

use super::population::{self, Population};
use super::{compact, input, open_engine, run, ConfigArgs, DeviceArgs, Failure, Output};
use anyhow::{bail, Context};
use gridnav::checkpoint::Checkpoint;
use gridnav::config::{value_name, Config};
use gridnav::metrics::Metrics;
use gridnav::plot::{curve_png, CurvePoint, Series};
use gridnav::run_dir::RunDir;
use gridnav::trainer::Trainer;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

pub struct TrainArgs {
    pub cfg: ConfigArgs,
    pub device: DeviceArgs,
    pub updates: Option<u32>,
    pub seed: Option<u32>,
    /// Agents trained side by side (population.agents).
    pub agents: Option<u32>,
    /// Per-agent values, each KEY=V1,V2,... (appended to population.sweep).
    pub sweeps: Vec<String>,
    pub out: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    pub output: Output,
}

/// Where a resume starts: the checkpoint and the run directory it continues.
fn resume_source(from: &Path, out: Option<&Path>) -> anyhow::Result<(PathBuf, PathBuf)> {
    if let (true, None, Some((pop, k))) = (from.is_dir(), out, RunDir::population_of(from)) {
        bail!(
            "{} is agent {k}'s directory in the population {}: resume the population with --resume {1}, or continue this agent alone with --out NEW_DIR",
            from.display(),
            pop.display()
        );
    }
    if from.is_dir() {
        let ck = RunDir::open(from)?
            .latest_checkpoint()
            .with_context(|| format!("{} has no checkpoints to resume from", from.display()))?;
        return Ok((ck, out.unwrap_or(from).to_path_buf()));
    }
    if !from.exists() {
        bail!("--resume {}: no such file or directory", from.display());
    }
    let run = RunDir::of_checkpoint(from);
    if let (None, Some((pop, k))) = (out, run.as_deref().and_then(RunDir::population_of)) {
        bail!(
            "{} is agent {k}'s checkpoint in the population {}: resume the population with --resume {1}, or continue this agent alone with --out NEW_DIR",
            from.display(),
            pop.display()
        );
    }
    match (out, run) {
        (Some(o), _) => Ok((from.to_path_buf(), o.to_path_buf())),
        (None, Some(run)) => Ok((from.to_path_buf(), run.to_path_buf())),
        (None, None) => bail!(
            "--resume {}: the checkpoint is not inside a run directory; give --out DIR for the resumed run",
            from.display()
        ),
    }
}

pub fn train(a: TrainArgs) -> Result<(), Failure> {
    let out = a.output;
    // The run's config, and its agents' checkpoints when it continues one.
    let (cfg, resumed, dir) = match &a.resume {
        Some(from) => {
            let c = &a.cfg;
            if c.preset.is_some()
                || c.config.is_some()
                || !c.sets.is_empty()
                || a.seed.is_some()
                || a.agents.is_some()
                || !a.sweeps.is_empty()
            {
                return Err(Failure::Input(anyhow::anyhow!(
                    "--resume continues the checkpoint's own config: drop --preset/--config/--set/--seed/--agents/--sweep (--updates N sets a new total)"
                )));
            }
            let population = from.is_dir() && RunDir { path: from.clone() }.is_population();
            let (cfg, cks, source, dir_path) = if population {
                let (cfg, cks) = input(population::checkpoints(&RunDir { path: from.clone() }))?;
                (
                    cfg,
                    cks,
                    Some(from.clone()),
                    a.out.clone().unwrap_or(from.clone()),
                )
            } else {
                let (ck_path, dir_path) = input(resume_source(from, a.out.as_deref()))?;
                let ck = input(Checkpoint::load(&ck_path))?;
                let source = RunDir::of_checkpoint(&ck_path);
                (ck.config.clone(), vec![(ck, ck_path)], source, dir_path)
            };
            let mut cfg = cfg;
            if let Some(u) = a.updates {
                cfg = input(cfg.with_overrides(&[format!("train.updates={u}")]))?;
            }
            let (ck0, ck0_path) = &cks[0];
            if ck0.update >= cfg.train.updates {
                return Err(Failure::Input(anyhow::anyhow!(
                    "{} is at update {} of {}: nothing left to run (--updates N sets a new total)",
                    ck0_path.display(),
                    ck0.update,
                    cfg.train.updates
                )));
            }
            // The run the checkpoint came from, when it sits in one.
            let dir = if source.as_deref() == Some(dir_path.as_path()) || a.out.is_none() {
                input(RunDir::open(&dir_path))?
            } else {
                // A new directory for the continued run, with the metrics so far.
                let d = input(RunDir::create(&dir_path))?;
                if let Some(src) = &source {
                    input(d.copy_metrics_from(src))?;
                    if population {
                        let src = RunDir { path: src.clone() };
                        for k in 0..cks.len() {
                            let to = input(RunDir::create(&d.agent_path(k)))?;
                            input(to.copy_metrics_from(&src.agent_path(k)))?;
                        }
                    }
                }
                d
            };
            // Checkpoints past the one resumed belong to the run being replaced.
            let update = ck0.update;
            dir.remove_checkpoints_after(update);
            if population {
                for k in 0..cks.len() {
                    RunDir {
                        path: dir.agent_path(k),
                    }
                    .remove_checkpoints_after(update);
                }
            }
            (cfg, Some(cks), Some(dir))
        }
        None => {
            let mut sets = a.cfg.sets.clone();
            if let Some(u) = a.updates {
                sets.push(format!("train.updates={u}"));
            }
            if let Some(s) = a.seed {
                sets.push(format!("train.seed={s}"));
            }
            if let Some(k) = a.agents {
                sets.push(format!("population.agents={k}"));
            }
            let mut cfg = input(
                ConfigArgs {
                    sets,
                    ..a.cfg.clone()
                }
                .load(),
            )?;
            if !a.sweeps.is_empty() {
                let combos_before = cfg.combinations().unwrap_or(1);
                cfg.population.sweep.extend(a.sweeps.iter().cloned());
                if a.agents.is_none() && cfg.population.agents as usize == combos_before {
                    // One agent per combination unless --agents says more
                    // (population.agents = 1 resolves to the combinations).
                    cfg.population.agents = 1;
                }
                cfg = input(cfg.with_overrides(&[]).context("--sweep"))?;
            }
            (cfg, None, None)
        }
    };
    let k_agents = cfg.population.agents as usize;
    let population = k_agents > 1;
    // A bad map file is bad input: say so before any engine starts (a resumed
    // run takes its maps from the checkpoint).
    let bank = match resumed {
        None => input(gridnav::mapfile::load(&cfg))?,
        Some(_) => Vec::new(),
    };
    let opened = open_engine(&a.device, cfg.shader_dims(), out)?;
    let engine_name = opened.engine.describe();
    input(gridnav::trainer::check_fits(&cfg, &*opened.engine))?;
    let mut trainer = match &resumed {
        Some(cks) => {
            let (ck, path) = &cks[0];
            if ck.engine != opened.engine.results_id() && !out.quiet {
                eprintln!(
                    "note: {} was written on {}, resuming on {engine_name}: the run goes on, but not bit for bit as it would have",
                    path.display(),
                    ck.engine
                );
            }
            let cks: Vec<Checkpoint> = cks.iter().map(|c| c.0.clone()).collect();
            run(Trainer::from_checkpoints(cfg.clone(), &cks, opened.engine))?
        }
        None => run(Trainer::with_map_bank(cfg.clone(), opened.engine, bank))?,
    };
    // A new run's directory is made only once the config, adapter and buffers are known good.
    let dir = match dir {
        Some(d) => d,
        None => {
            let path = a
                .out
                .clone()
                .unwrap_or_else(|| RunDir::default_path(&a.cfg.name()));
            input(RunDir::create(&path))?
        }
    };
    let start_update = trainer.updates_done();
    // A resumed run keeps the name its first summary gave it.
    let preset = match &resumed {
        None => a.cfg.name(),
        Some(_) => dir
            .read_summary()
            .and_then(|v| v["preset"].as_str().map(String::from))
            .unwrap_or_else(|| "resumed".into()),
    };
    input(dir.write_config(&cfg))?;
    let mut log = input(dir.metrics_log(start_update))?;
    // A population's agents each have a run directory of their own.
    let mut pop = match population {
        true => Some(input(Population::open(&dir, &cfg, &trainer, start_update))?),
        false => None,
    };
    let t = &cfg.train;
    if !out.quiet {
        let e = &cfg.env;
        let who = if population {
            format!(
                "{k_agents} agents x {} envs",
                t.num_envs / cfg.population.agents
            )
        } else {
            format!("{} envs", t.num_envs)
        };
        eprintln!(
            "gridnav {}: {} on {engine_name}, {who} x {} steps, {}x{} {} map, updates {}..{} -> {}",
            env!("CARGO_PKG_VERSION"),
            value_name(&t.algo),
            t.rollout_len,
            e.width,
            e.height,
            value_name(&e.map),
            start_update + 1,
            t.updates,
            dir.path.display()
        );
    }

    // Ctrl-C asks the loop to stop after the current update; a second one exits at once.
    let stop = Arc::new(AtomicBool::new(false));
    for register in [
        signal_hook::flag::register_conditional_shutdown(
            signal_hook::consts::SIGINT,
            130,
            stop.clone(),
        ),
        signal_hook::flag::register(signal_hook::consts::SIGINT, stop.clone()),
    ] {
        run(register.context("installing the Ctrl-C handler"))?;
    }

    let started = Instant::now();
    let steps_before = trainer.env_steps_done();
    let pb = out.progress((t.updates - start_update) as u64, "updates");
    let log_every = (t.updates / 10).max(1);
    let mut stdout = std::io::stdout().lock();
    let mut last: Option<Metrics> = None;
    // The newest checkpoint: its update and (one agent) file.
    let mut last_ck: Option<(u32, PathBuf)> =
        resumed.as_ref().map(|r| (r[0].0.update, r[0].1.clone()));
    let ck_name = |ck: &Option<(u32, PathBuf)>| {
        ck.as_ref().map(|(u, p)| {
            if population {
                format!(
                    "{}/agents/agent-*/checkpoints/update-{u:06}.safetensors",
                    dir.path.display()
                )
            } else {
                p.display().to_string()
            }
        })
    };
    let common = serde_json::json!({
        "gridnav_version": env!("CARGO_PKG_VERSION"),
        "preset": preset,
        "adapter": opened.adapter,
        "backend": opened.backend,
        "engine": engine_name,
    });
    let summary = |trainer: &Trainer,
                   pop: &Option<Population>,
                   last: &Option<Metrics>,
                   status: &str,
                   ck: &Option<(u32, PathBuf)>| {
        let wall = started.elapsed().as_secs_f64();
        let steps = trainer.env_steps_done() - steps_before;
        let mut s = common.clone();
        for (key, v) in [
            ("status", serde_json::json!(status)),
            ("seed", cfg.train.seed.into()),
            ("updates", trainer.updates_done().into()),
            ("env_steps", trainer.env_steps_done().into()),
            ("episodes", trainer.episodes_done().into()),
            (
                "resumed_from_update",
                serde_json::json!(resumed.as_ref().map(|r| r[0].0.update)),
            ),
            ("wall_time_s", wall.into()),
            ("sps", (steps as f64 / wall.max(1e-9)).into()),
            ("final", serde_json::json!(last)),
            ("checkpoint", serde_json::json!(ck_name(ck))),
        ] {
            s[key] = v;
        }
        if let Some(p) = pop {
            p.add_to_summary(&mut s, trainer, ck.as_ref().map(|c| c.0));
        }
        s
    };
    // The run's summary.json and, in a population, every agent's.
    let write_summaries = |trainer: &Trainer,
                           pop: &Option<Population>,
                           last: &Option<Metrics>,
                           status: &str,
                           ck: &Option<(u32, PathBuf)>|
     -> anyhow::Result<serde_json::Value> {
        let s = summary(trainer, pop, last, status, ck);
        dir.write_summary(&s)?;
        if let Some(p) = pop {
            p.write_summaries(trainer, status, ck.as_ref().map(|c| c.0), &common)?;
        }
        Ok(s)
    };
    for u in start_update..t.updates {
        let m = match trainer.update() {
            Ok(m) => m,
            Err(e) => {
                pb.abandon();
                let _ = write_summaries(&trainer, &pop, &last, "failed", &last_ck);
                let kept = ck_name(&last_ck).map_or("no checkpoint was written yet".into(), |p| {
                    format!("the last good checkpoint is {p}")
                });
                return Err(Failure::Run(anyhow::anyhow!("{e:#}; {kept}")));
            }
        };
        run(log.append(&m))?;
        let mut best = String::new();
        if let Some(p) = &mut pop {
            for line in run(p.record(&trainer))? {
                pb.suspend(|| eprintln!("{line}"));
            }
            // A population's line also names its best agent of the update.
            best = Population::best_of_update(&trainer);
        }
        let line = format!("{}{best}", m.line());
        let done = u + 1;
        if out.json {
            let _ = writeln!(
                stdout,
                "{}",
                serde_json::to_string(&m).expect("metrics serialise")
            );
        } else if out.bar {
            pb.set_message(format!(
                "steps {}  sps {}  return {}{best}",
                compact(m.env_steps as f64),
                compact(m.sps),
                m.mean_return.map_or("-".into(), |r| format!("{r:.2}"))
            ));
            pb.set_position((done - start_update) as u64);
            if done % log_every == 0 || done == t.updates {
                pb.println(&line);
            }
        } else if !out.quiet || done == t.updates {
            let _ = writeln!(stdout, "{line}");
        }
        // Ctrl-C during the last update just lets the run complete.
        let interrupted = stop.load(Ordering::SeqCst) && done < t.updates;
        let every = cfg.run.checkpoint_every;
        if interrupted || done == t.updates || (every > 0 && done % every == 0) {
            let cks = run(trainer.agent_checkpoints())?;
            let own = |k: usize| pop.as_ref().map_or(&dir, |p| p.dir(k));
            let mut path = dir.checkpoint_path(done);
            for (k, ck) in cks.iter().enumerate() {
                path = own(k).checkpoint_path(done);
                run(ck.save(&path).context("keeping the previous checkpoint"))?;
            }
            // Pruned only once every agent has this update, so a crash in
            // between leaves an update that all agents share.
            for k in 0..cks.len() {
                own(k).prune_checkpoints(cfg.run.keep_checkpoints);
            }
            last_ck = Some((done, path));
            let curve = match &pop {
                Some(p) => p.write_curve(&trainer),
                None => write_curve(&dir, &cfg),
            };
            if let Err(e) = curve {
                pb.suspend(|| eprintln!("warning: {e:#}"));
            }
        }
        last = Some(m);
        if interrupted {
            pb.abandon();
            run(write_summaries(
                &trainer,
                &pop,
                &last,
                "interrupted",
                &last_ck,
            ))?;
            return Err(Failure::Interrupted(format!(
                "interrupted after update {done}: checkpoint {}; continue with `gridnav train --resume {}`",
                ck_name(&last_ck).expect("just written"),
                dir.path.display()
            )));
        }
    }
    pb.finish_and_clear();
    let final_summary = run(write_summaries(
        &trainer,
        &pop,
        &last,
        "completed",
        &last_ck,
    ))?;
    if !out.quiet && !out.json {
        if population {
            eprintln!("{}", Population::best_line(&final_summary));
            eprintln!(
                "run saved in {}: config.toml, metrics.csv, metrics.jsonl, curve.png, summary.json, agents/agent-NNNN/ (config, metrics, checkpoints per agent)",
                dir.path.display()
            );
        } else {
            eprintln!(
                "run saved in {}: config.toml, metrics.csv, metrics.jsonl, curve.png, summary.json, {}",
                dir.path.display(),
                last_ck.map_or(String::new(), |(_, p)| p
                    .strip_prefix(&dir.path)
                    .unwrap_or(&p)
                    .display()
                    .to_string())
            );
        }
    }
    Ok(())
}

/// The curve points of a run directory's `metrics.jsonl`.
pub(super) fn curve_points(dir: &RunDir) -> anyhow::Result<Vec<CurvePoint>> {
    let mut episodes = 0.0;
    let mut points = Vec::new();
    for row in dir.read_metrics()? {
        episodes += row["episodes"].as_f64().unwrap_or(0.0);
        if let (Some(r), Some(s)) = (row["mean_return"].as_f64(), row["env_steps"].as_f64()) {
            points.push(CurvePoint {
                episodes,
                env_steps: s,
                mean_return: r,
            });
        }
    }
    Ok(points)
}

/// `curve.png` from every row of `metrics.jsonl`.
pub fn write_curve(dir: &RunDir, cfg: &Config) -> anyhow::Result<()> {
    let series = [Series {
        label: "mean episode return".into(),
        points: curve_points(dir)?,
    }];
    curve_png(&dir.path.join("curve.png"), &curve_title(cfg), &series)
}

/// A curve's title: loss, dynamics, envs, map and seed.
pub(super) fn curve_title(cfg: &Config) -> String {
    let e = &cfg.env;
    let dynamics = match cfg.env.dynamics {
        gridnav::config::Dynamics::Grid => String::new(),
        d => format!("{}, ", value_name(&d)),
    };
    format!(
        "{}, {dynamics}{} env{}, {}x{} {} map (density {}), seed {}",
        value_name(&cfg.train.algo),
        cfg.train.num_envs,
        if cfg.train.num_envs == 1 { "" } else { "s" },
        e.width,
        e.height,
        value_name(&e.map),
        e.density,
        cfg.train.seed
    )
}
