//! `gridnav train`: the update loop with its run directory, progress,
//! checkpoints, resume and Ctrl-C.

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
    pub out: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    pub output: Output,
}

/// Where a resume starts: the checkpoint and the run directory it continues.
fn resume_source(from: &Path, out: Option<&Path>) -> anyhow::Result<(PathBuf, PathBuf)> {
    if from.is_dir() {
        let ck = RunDir::open(from)?
            .latest_checkpoint()
            .with_context(|| format!("{} has no checkpoints to resume from", from.display()))?;
        return Ok((ck, out.unwrap_or(from).to_path_buf()));
    }
    if !from.exists() {
        bail!("--resume {}: no such file or directory", from.display());
    }
    match (out, RunDir::of_checkpoint(from)) {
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
    // The run's config, and its checkpoint when it continues one.
    let (cfg, resumed, dir) = match &a.resume {
        Some(from) => {
            let c = &a.cfg;
            if c.preset.is_some() || c.config.is_some() || !c.sets.is_empty() || a.seed.is_some() {
                return Err(Failure::Input(anyhow::anyhow!(
                    "--resume continues the checkpoint's own config: drop --preset/--config/--set/--seed (--updates N sets a new total)"
                )));
            }
            let (ck_path, dir_path) = input(resume_source(from, a.out.as_deref()))?;
            let ck = input(Checkpoint::load(&ck_path))?;
            let mut cfg = ck.config.clone();
            if let Some(u) = a.updates {
                cfg = input(cfg.with_overrides(&[format!("train.updates={u}")]))?;
            }
            if ck.update >= cfg.train.updates {
                return Err(Failure::Input(anyhow::anyhow!(
                    "{} is at update {} of {}: nothing left to run (--updates N sets a new total)",
                    ck_path.display(),
                    ck.update,
                    cfg.train.updates
                )));
            }
            // The run the checkpoint came from, when it sits in one.
            let source = RunDir::of_checkpoint(&ck_path);
            let dir = if source.as_deref() == Some(dir_path.as_path()) || a.out.is_none() {
                input(RunDir::open(&dir_path))?
            } else {
                // A new directory for the continued run, with the metrics so far.
                let d = input(RunDir::create(&dir_path))?;
                if let Some(src) = &source {
                    input(d.copy_metrics_from(src))?;
                }
                d
            };
            // Checkpoints past the one resumed belong to the run being replaced.
            dir.remove_checkpoints_after(ck.update);
            (cfg, Some((ck, ck_path)), Some(dir))
        }
        None => {
            let mut sets = a.cfg.sets.clone();
            if let Some(u) = a.updates {
                sets.push(format!("train.updates={u}"));
            }
            if let Some(s) = a.seed {
                sets.push(format!("train.seed={s}"));
            }
            let cfg = input(
                ConfigArgs {
                    sets,
                    ..a.cfg.clone()
                }
                .load(),
            )?;
            (cfg, None, None)
        }
    };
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
        Some((ck, path)) => {
            if ck.engine != opened.engine.results_id() && !out.quiet {
                eprintln!(
                    "note: {} was written on {}, resuming on {engine_name}: the run goes on, but not bit for bit as it would have",
                    path.display(),
                    ck.engine
                );
            }
            run(Trainer::from_checkpoint(ck, opened.engine))?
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
    let t = &cfg.train;
    if !out.quiet {
        let e = &cfg.env;
        eprintln!(
            "gridnav {}: {} on {engine_name}, {} envs x {} steps, {}x{} {} map, updates {}..{} -> {}",
            env!("CARGO_PKG_VERSION"),
            value_name(&t.algo),
            t.num_envs,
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
    let mut last_ck: Option<PathBuf> = resumed.as_ref().map(|r| r.1.clone());
    let summary =
        |trainer: &Trainer, last: &Option<Metrics>, status: &str, ck: &Option<PathBuf>| {
            let wall = started.elapsed().as_secs_f64();
            let steps = trainer.env_steps_done() - steps_before;
            serde_json::json!({
                "status": status,
                "gridnav_version": env!("CARGO_PKG_VERSION"),
                "preset": preset,
                "seed": cfg.train.seed,
                "adapter": opened.adapter,
                "backend": opened.backend,
                "engine": engine_name,
                "updates": trainer.updates_done(),
                "env_steps": trainer.env_steps_done(),
                "episodes": trainer.episodes_done(),
                "resumed_from_update": resumed.as_ref().map(|r| r.0.update),
                "wall_time_s": wall,
                "sps": steps as f64 / wall.max(1e-9),
                "final": last,
                "checkpoint": ck.as_ref().map(|p| p.display().to_string()),
            })
        };
    for u in start_update..t.updates {
        let m = match trainer.update() {
            Ok(m) => m,
            Err(e) => {
                pb.abandon();
                let _ = dir.write_summary(&summary(&trainer, &last, "failed", &last_ck));
                let kept = last_ck
                    .as_ref()
                    .map_or("no checkpoint was written yet".into(), |p| {
                        format!("the last good checkpoint is {}", p.display())
                    });
                return Err(Failure::Run(anyhow::anyhow!("{e:#}; {kept}")));
            }
        };
        run(log.append(&m))?;
        let done = u + 1;
        if out.json {
            let _ = writeln!(
                stdout,
                "{}",
                serde_json::to_string(&m).expect("metrics serialise")
            );
        } else if out.bar {
            pb.set_message(format!(
                "steps {}  sps {}  return {}",
                compact(m.env_steps as f64),
                compact(m.sps),
                m.mean_return.map_or("-".into(), |r| format!("{r:.2}"))
            ));
            pb.set_position((done - start_update) as u64);
            if done % log_every == 0 || done == t.updates {
                pb.println(m.line());
            }
        } else if !out.quiet || done == t.updates {
            let _ = writeln!(stdout, "{}", m.line());
        }
        // Ctrl-C during the last update just lets the run complete.
        let interrupted = stop.load(Ordering::SeqCst) && done < t.updates;
        let every = cfg.run.checkpoint_every;
        if interrupted || done == t.updates || (every > 0 && done % every == 0) {
            let path = dir.checkpoint_path(done);
            let ck = run(trainer.checkpoint())?;
            run(ck.save(&path).context("keeping the previous checkpoint"))?;
            dir.prune_checkpoints(cfg.run.keep_checkpoints);
            last_ck = Some(path);
            if let Err(e) = write_curve(&dir, &cfg) {
                pb.suspend(|| eprintln!("warning: {e:#}"));
            }
        }
        last = Some(m);
        if interrupted {
            pb.abandon();
            run(dir.write_summary(&summary(&trainer, &last, "interrupted", &last_ck)))?;
            return Err(Failure::Interrupted(format!(
                "interrupted after update {done}: checkpoint {}; continue with `gridnav train --resume {}`",
                last_ck.as_ref().expect("just written").display(),
                dir.path.display()
            )));
        }
    }
    pb.finish_and_clear();
    run(dir.write_summary(&summary(&trainer, &last, "completed", &last_ck)))?;
    if !out.quiet && !out.json {
        eprintln!(
            "run saved in {}: config.toml, metrics.csv, metrics.jsonl, curve.png, summary.json, {}",
            dir.path.display(),
            last_ck.map_or(String::new(), |p| p
                .strip_prefix(&dir.path)
                .unwrap_or(&p)
                .display()
                .to_string())
        );
    }
    Ok(())
}

/// `curve.png` from every row of `metrics.jsonl`.
pub fn write_curve(dir: &RunDir, cfg: &Config) -> anyhow::Result<()> {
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
    let e = &cfg.env;
    let dynamics = match cfg.env.dynamics {
        gridnav::config::Dynamics::Grid => String::new(),
        d => format!("{}, ", value_name(&d)),
    };
    let title = format!(
        "{}, {dynamics}{} envs, {}x{} {} map (density {}), seed {}",
        value_name(&cfg.train.algo),
        cfg.train.num_envs,
        e.width,
        e.height,
        value_name(&e.map),
        e.density,
        cfg.train.seed
    );
    let series = [Series {
        label: "mean episode return".into(),
        points,
    }];
    curve_png(&dir.path.join("curve.png"), &title, &series)
}
