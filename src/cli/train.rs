//! `gridnav train`: flags into a [`Plan`], then the library's [`Run`] with a
//! progress display.

use super::{compact, input, open_device, run, ConfigArgs, DeviceArgs, Failure, Output};
use anyhow::Context;
use gridnav::run::{Plan, Run, RunSummary, Status, StepReport};
use gridnav::Error;
use indicatif::ProgressBar;
use std::io::Write;
use std::path::{Path, PathBuf};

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

/// The run the flags ask for: a new one from the config flags, or a resume.
pub fn plan(a: &TrainArgs) -> Result<Plan, Failure> {
    if let Some(from) = &a.resume {
        let c = &a.cfg;
        if c.preset.is_some()
            || c.config.is_some()
            || !c.sets.is_empty()
            || a.seed.is_some()
            || a.agents.is_some()
            || !a.sweeps.is_empty()
        {
            return Err(Error::input("--resume continues the checkpoint's own config: drop --preset/--config/--set/--seed/--agents/--sweep (--updates N sets a new total)"));
        }
        return Plan::resume(from, a.out.clone(), a.updates);
    }
    let mut sets = a.cfg.sets.clone();
    let flags = [
        ("train.updates", a.updates),
        ("train.seed", a.seed),
        ("population.agents", a.agents),
    ];
    for (key, v) in flags {
        if let Some(v) = v {
            sets.push(format!("{key}={v}"));
        }
    }
    let cfg = input(
        ConfigArgs {
            sets,
            ..a.cfg.clone()
        }
        .load(),
    )?;
    let cfg = input(cfg.with_sweeps(&a.sweeps, a.agents.is_some()))?;
    Plan::new(cfg, &a.cfg.name(), a.out.clone())
}

/// `gridnav train` in one process.
pub fn local(a: TrainArgs) -> Result<(), Failure> {
    let out = a.output;
    let plan = plan(&a)?;
    let opened = open_device(&a.device, out)?;
    let r = Run::start(plan, opened)?;
    drive(r, out, true)
}

/// Runs `r` to its end with the display `out` asks for; `ctrl_c` installs
/// the Ctrl-C handler (an MPI job leaves SIGINT to mpirun).
pub fn drive(mut r: Run, out: Output, ctrl_c: bool) -> Result<(), Failure> {
    if !out.quiet {
        for note in r.notes() {
            eprintln!("{note}");
        }
        eprintln!("{}", r.start_line());
    }
    if ctrl_c {
        run(r.stop_on_ctrl_c().context("installing the Ctrl-C handler"))?;
    }
    let (start, total) = (r.start_update(), r.total_updates());
    let pb = out.progress((total - start) as u64, "updates");
    let mut stdout = std::io::stdout().lock();
    while !r.is_finished() {
        match r.step() {
            Ok(step) => show_step(&step, &pb, out, &mut stdout, start, total),
            Err(e) => {
                pb.abandon();
                return Err(e);
            }
        }
    }
    let dir = r.dir().to_path_buf();
    let exchange = r.trainer().shards().map(exchange_line);
    let summary = r.finish()?;
    if let (Some(line), false) = (exchange, out.quiet || out.json) {
        eprintln!("{line}");
    }
    if summary.status == Status::Interrupted {
        pb.abandon();
        return Err(Error::Interrupted(format!(
            "interrupted after update {}: checkpoint {}; continue with `gridnav train --resume {}`",
            summary.updates,
            summary.checkpoint.as_deref().unwrap_or("none"),
            dir.display()
        )));
    }
    pb.finish_and_clear();
    if !out.quiet && !out.json {
        saved_lines(&summary, &dir);
    }
    Ok(())
}

/// One update on the bar, as a line, or as JSON.
fn show_step(
    step: &StepReport,
    pb: &ProgressBar,
    out: Output,
    stdout: &mut impl Write,
    start: u32,
    total: u32,
) {
    for w in &step.warnings {
        pb.suspend(|| eprintln!("{w}"));
    }
    let m = &step.metrics;
    // A population's line also names its best agent of the update.
    let best = step
        .best
        .map_or(String::new(), |(k, r)| format!("  best {r:.2} (agent {k})"));
    let line = format!("{}{best}", m.line());
    let done = m.update;
    if out.json {
        let json = serde_json::to_string(m).expect("metrics serialise");
        let _ = writeln!(stdout, "{json}");
    } else if out.bar {
        pb.set_message(format!(
            "steps {}  sps {}  return {}{best}",
            compact(m.env_steps as f64),
            compact(m.sps),
            m.mean_return.map_or("-".into(), |r| format!("{r:.2}"))
        ));
        pb.set_position((done - start) as u64);
        if done % (total / 10).max(1) == 0 || done == total {
            pb.println(&line);
        }
    } else if !out.quiet || done == total {
        let _ = writeln!(stdout, "{line}");
    }
}

/// Where a completed run was saved.
fn saved_lines(summary: &RunSummary, dir: &Path) {
    let events = gridnav::out::tensorboard::event_files(dir).is_ok_and(|f| !f.is_empty());
    let tb = if events {
        "events.out.tfevents.*, "
    } else {
        ""
    };
    let files = format!("config.toml, metrics.csv, metrics.jsonl, {tb}curve.png, summary.json");
    if let Some(best) = summary.best_line() {
        eprintln!("{best}");
        eprintln!(
            "run saved in {}: {files}, agents/agent-NNNN/ (config, metrics, {tb}checkpoints per agent)",
            dir.display()
        );
        return;
    }
    let ck = summary.checkpoint.as_deref().map_or(String::new(), |p| {
        Path::new(p)
            .strip_prefix(dir)
            .unwrap_or(Path::new(p))
            .display()
            .to_string()
    });
    eprintln!("run saved in {}: {files}, {ck}", dir.display());
}

/// What a sharded run's gradient exchange cost (measured on this process).
fn exchange_line(s: &gridnav::dist::Shards) -> String {
    let e = s.exchange();
    format!(
        "{} shards over {} ({} here): gradient exchange {} us per minibatch (median of {}; {} us back to back), {} bytes sent and {} gathered",
        s.total,
        match s.ranks() {
            1 => "1 process".to_string(),
            r => format!("{r} MPI ranks"),
        },
        s.local,
        e.median_us().map_or("-".into(), |us| format!("{us:.1}")),
        e.micros.len(),
        e.probe_median_us().map_or("-".into(), |us| format!("{us:.1}")),
        e.bytes_sent,
        e.bytes_gathered
    )
}
