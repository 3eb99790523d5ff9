//! `gridnav bench --learning`: the flags of the learning-quality benchmark,
//! its training run and its table (the figures are [`gridnav::bench::learning`]'s).

use super::{input, open_device, run, ConfigArgs, DeviceArgs, Failure, Output};
use gridnav::bench::learning::{
    budget_name, population_config, read_run, to_json, write_png, Report, DEFAULT_BUDGETS,
};
use gridnav::run::{Plan, Run, Status};
use gridnav::Error;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Clone, Default)]
pub struct LearningArgs {
    /// Measure learning quality instead: mean return at budgets of env steps over --seeds seeds (JSON and a curve PNG in --out)
    #[arg(long)]
    pub learning: bool,
    /// Seeds of the learning benchmark: train.seed, train.seed + 1, ... (one agent each)
    #[arg(long, default_value_t = 8, value_name = "S")]
    pub seeds: u32,
    /// Budgets of env steps per seed, in millions, comma-separated
    #[arg(long, value_delimiter = ',', default_values_t = DEFAULT_BUDGETS.map(|b| b as f64 / 1e6), value_name = "M,...")]
    pub budgets: Vec<f64>,
    /// Envs per seed of the learning benchmark
    #[arg(long, default_value_t = 1024, value_name = "N")]
    pub learning_envs: u32,
    /// Report on population run directories trained before (agents grouped by their swept values other than the seed) instead of training
    #[arg(long, value_name = "DIR")]
    pub from: Vec<PathBuf>,
    /// Directory for the training run, learning.json and learning.png [default: runs/learning-<UTC timestamp>; with --from, none]
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
}

/// The budgets in env steps, ascending.
fn budgets(a: &LearningArgs) -> anyhow::Result<Vec<u64>> {
    let mut b: Vec<u64> = Vec::new();
    for &m in &a.budgets {
        if !(m.is_finite() && m > 0.0 && m <= 1e6) {
            anyhow::bail!("--budgets {m}: give millions of env steps, each > 0, e.g. 1,2,5,10");
        }
        b.push((m * 1e6).round() as u64);
    }
    b.sort_unstable();
    b.dedup();
    Ok(b)
}

pub fn bench_learning(
    a: &LearningArgs,
    cfg_args: &ConfigArgs,
    rollout_len: u32,
    device: &DeviceArgs,
    out: Output,
) -> Result<(), Failure> {
    let budgets = input(budgets(a))?;
    let mut configs = Vec::new();
    let dir = if a.from.is_empty() {
        let base = input(cfg_args.load())?;
        let first = base.train.seed;
        let seeds: Vec<u32> = (0..a.seeds).map(|i| first.wrapping_add(i)).collect();
        let max = *budgets.last().expect("clap gives a default");
        let cfg = input(population_config(
            &base,
            &seeds,
            a.learning_envs,
            rollout_len,
            max,
        ))?;
        let dir = a
            .out
            .clone()
            .unwrap_or_else(|| gridnav::run::dir::RunDir::default_path("learning"));
        train(cfg, &dir, device, out)?;
        configs.extend(run(read_run(&dir, &cfg_args.name()))?);
        Some(dir)
    } else {
        if a.out.as_ref().is_some_and(|o| a.from.contains(o)) {
            return Err(Error::input(
                "--out must not be one of the --from directories",
            ));
        }
        for d in &a.from {
            let name = d
                .file_name()
                .map_or("run".into(), |n| n.to_string_lossy().into_owned());
            configs.extend(input(read_run(d, &name))?);
        }
        a.out.clone()
    };
    let reports: Vec<Report> = configs.iter().map(|c| c.report(&budgets)).collect();
    let json = to_json(&reports, &budgets);
    if let Some(dir) = &dir {
        run(write_outputs(dir, &json, &reports))?;
    }
    if out.json {
        println!("{json}");
    } else if !out.quiet {
        print!("{}", table(&reports, &budgets));
        if let Some(dir) = &dir {
            eprintln!(
                "learning.json and learning.png written in {}",
                dir.display()
            );
        }
    }
    Ok(())
}

/// Trains the seeds' population into `dir`, showing progress on a bar.
fn train(
    cfg: gridnav::config::Checked,
    dir: &Path,
    device: &DeviceArgs,
    out: Output,
) -> Result<(), Failure> {
    let plan = Plan::new(cfg, "learning", Some(dir.to_path_buf()))?;
    let opened = open_device(device, out)?;
    let mut r = Run::start(plan, opened)?;
    if !out.quiet && !out.json {
        eprintln!("{}", r.start_line());
    }
    run(r.stop_on_ctrl_c())?;
    let pb = out.progress(r.total_updates() as u64, "updates");
    while !r.is_finished() {
        let step = r.step()?;
        for w in &step.warnings {
            pb.suspend(|| eprintln!("{w}"));
        }
        pb.inc(1);
    }
    pb.finish_and_clear();
    let summary = r.finish()?;
    if summary.status == Status::Interrupted {
        return Err(Error::Interrupted(format!(
            "interrupted after update {}: the run so far is in {}",
            summary.updates,
            dir.display()
        )));
    }
    Ok(())
}

fn write_outputs(dir: &Path, json: &serde_json::Value, reports: &[Report]) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir)?;
    let text = serde_json::to_string_pretty(json)? + "\n";
    gridnav::out::atomic::write_bytes(&dir.join("learning.json"), text.as_bytes())?;
    write_png(
        &dir.join("learning.png"),
        "mean episode return over seeds: median, interquartile band",
        reports,
    )?;
    Ok(())
}

/// One row per configuration: median [q1, q3] at each budget, then the AUC.
fn table(reports: &[Report], budgets: &[u64]) -> String {
    let width = reports
        .iter()
        .map(|r| r.label.len())
        .max()
        .unwrap_or(5)
        .max(13);
    let mut s = format!("{:<width$} {:>5}", "configuration", "seeds");
    for &b in budgets {
        s += &format!(" {:>21}", format!("return@{}", budget_name(b)));
    }
    s += &format!(" {:>21}\n", "auc");
    let cell = |v: Option<&gridnav::bench::learning::AtBudget>| match v.and_then(|a| a.spread) {
        Some(q) => format!("{:.1} [{:.1}, {:.1}]", q.median, q.q1, q.q3),
        None => "-".into(),
    };
    for r in reports {
        s += &format!("{:<width$} {:>5}", r.label, r.seeds.len());
        for &b in budgets {
            let v = r.mean_return.iter().find(|m| m.env_steps == b);
            s += &format!(" {:>21}", cell(v));
        }
        s += &format!(" {:>21}\n", cell(r.auc.as_ref()));
    }
    s
}
