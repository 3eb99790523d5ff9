//! `gridnav bench`: throughput over a sweep of env counts on the chosen
//! adapter and, in the same run, the CPU backend.

use super::{compact, input, run, ConfigArgs, DeviceArgs, Failure, Output};
use gridnav::bench::{
    agent_counts, env_counts, measure, measure_population, BenchOptions, Point, PopulationPoint,
    Spread,
};
use gridnav::cpu::engine::CpuEngine;
use gridnav::engine::recording::Engine;
use gridnav::gpu::adapter::BackendChoice;
use gridnav::Error;

#[derive(clap::Args, Clone)]
pub struct BenchArgs {
    #[command(flatten)]
    pub cfg: ConfigArgs,
    /// Smallest env count of the sweep
    #[arg(long, default_value_t = 256)]
    pub min_envs: u32,
    /// Largest env count of the sweep (lowered to what the adapter can bind)
    #[arg(long, default_value_t = 16384)]
    pub max_envs: u32,
    /// Whole training updates are measured up to this env count
    #[arg(long, default_value_t = 4096)]
    pub max_train_envs: u32,
    /// Steps per env per rollout T
    #[arg(long, default_value_t = 128)]
    pub rollout_len: u32,
    /// Measured repetitions of each figure
    #[arg(long, default_value_t = 3)]
    pub reps: u32,
    /// Unmeasured repetitions first
    #[arg(long, default_value_t = 1)]
    pub warmup: u32,
    /// Skip the CPU backend's comparison figures
    #[arg(long)]
    pub no_cpu: bool,
    /// Measure populations instead: ppo updates of 1, 2, 4, ... up to K agents at --envs-per-agent each, and the gain over K single runs
    #[arg(long, value_name = "K")]
    pub agents: Option<u32>,
    /// Envs of each agent in the population sweep (--agents)
    #[arg(long, default_value_t = 64)]
    pub envs_per_agent: u32,
    #[command(flatten)]
    pub learning: super::bench_learning::LearningArgs,
}

/// One engine to measure, opened once for every size of the sweep, and its names.
struct Target {
    engine: Box<dyn Engine>,
    adapter: String,
    backend: String,
    driver: String,
}

fn targets(device: &DeviceArgs, no_cpu: bool) -> Result<Vec<Target>, Failure> {
    let req = device.request()?;
    let mut out = Vec::new();
    // Unlike `train`, a software rasterizer is measured too: that is the point.
    if let Some(o) = gridnav::device::open_adapter(&req)? {
        out.push(Target {
            engine: o.engine,
            adapter: o.adapter,
            backend: o.backend,
            driver: o.driver,
        });
    }
    if req.backend == BackendChoice::Cpu || !no_cpu || out.is_empty() {
        out.push(Target {
            engine: Box::new(CpuEngine::new()),
            adapter: "CPU backend".into(),
            backend: "cpu".into(),
            driver: format!("{} rayon threads", rayon::current_num_threads()),
        });
    }
    Ok(out)
}

/// The largest power-of-two N <= max whose buffers `engine` can bind.
fn largest_fitting(cfg: &gridnav::config::Checked, engine: &dyn Engine, max: u32) -> u32 {
    let mut n = max;
    while n > 1 {
        let fits = cfg
            .with_overrides(&[format!("train.num_envs={n}")])
            .map(|c| gridnav::learn::trainer::check_fits(&c, engine).is_ok())
            .unwrap_or(false);
        if fits {
            break;
        }
        n /= 2;
    }
    n
}

/// The config measured: the flags' config at `--rollout-len`, one agent.
fn bench_config(a: &BenchArgs) -> Result<gridnav::config::Checked, Failure> {
    if a.reps == 0 || a.min_envs == 0 || a.max_envs < a.min_envs {
        return Err(Error::input(
            "--reps must be >= 1 and 1 <= --min-envs <= --max-envs",
        ));
    }
    let cfg =
        input(a.cfg.load().and_then(|c| {
            Ok(c.with_overrides(&[format!("train.rollout_len={}", a.rollout_len)])?)
        }))?;
    if cfg.population != gridnav::config::PopulationConfig::default() {
        return Err(Error::input("bench measures one agent, or populations with --agents K: drop population.* from the config"));
    }
    Ok(cfg)
}

/// The env counts to measure on `engine`: up to the largest that fits, each a valid config.
fn sweep_counts(
    a: &BenchArgs,
    cfg: &gridnav::config::Checked,
    engine: &dyn Engine,
) -> Result<Vec<u32>, Failure> {
    let max = largest_fitting(cfg, engine, a.max_envs);
    let counts = env_counts(a.min_envs.min(max), max);
    // Every size of the sweep must be a valid config (the minibatch divides N * T).
    for &n in &counts {
        input(cfg.with_overrides(&[format!("train.num_envs={n}")]))?;
    }
    Ok(counts)
}

pub fn bench(a: &BenchArgs, device: &DeviceArgs, out: Output) -> Result<(), Failure> {
    if a.learning.learning {
        return super::bench_learning::bench_learning(
            &a.learning,
            &a.cfg,
            a.rollout_len,
            device,
            out,
        );
    }
    let cfg = bench_config(a)?;
    let targets = targets(device, a.no_cpu)?;
    let opts = BenchOptions {
        cfg: cfg.clone(),
        reps: a.reps,
        warmup: a.warmup,
        max_train_envs: a.max_train_envs,
    };
    gridnav::env::map_file::load(&cfg)?;
    if let Some(k) = a.agents {
        return bench_population(a, &cfg, &opts, targets, k, out);
    }
    let plans = targets
        .iter()
        .map(|t| sweep_counts(a, &cfg, &*t.engine))
        .collect::<Result<Vec<_>, _>>()?;
    let machine = gridnav::bench::Machine::probe();
    if !out.json && !out.quiet {
        print_preamble(&cfg, &machine);
    }
    let total: usize = plans.iter().map(Vec::len).sum();
    let pb = out.progress(total as u64, "env counts");
    let mut results = Vec::new();
    for (t, counts) in targets.into_iter().zip(plans) {
        let mut engine = t.engine;
        let timing = {
            engine.set_profiling(true);
            let p = engine.take_profile();
            engine.set_profiling(false);
            p.source
        };
        let mut points: Vec<Point> = Vec::new();
        for &n in &counts {
            pb.set_message(format!("{} N = {n}", t.adapter));
            let (mut p, back) = run(measure(engine, &opts, n))?;
            engine = back;
            if t.backend == "cpu" {
                p.one_thread = Some(run(gridnav::bench::measure_one_thread(&opts, n))?);
            }
            pb.inc(1);
            if !out.json && !out.quiet {
                pb.suspend(|| println!("{}", row(&t.adapter, &p, machine.peak_gflops)));
            }
            points.push(p);
        }
        results.push(serde_json::json!({
            "engine": engine.describe(),
            "adapter": t.adapter,
            "backend": t.backend,
            "driver": t.driver,
            "kernel_timing": timing,
            "points": points,
        }));
    }
    pb.finish_and_clear();
    if out.json {
        let v = serde_json::json!({
            "gridnav_version": env!("CARGO_PKG_VERSION"),
            "rollout_len": a.rollout_len,
            "reps": a.reps,
            "warmup": a.warmup,
            "config": toml::Value::try_from(&cfg).ok(),
            "machine": machine,
            "flops": gridnav::bench::Flops::of(&cfg.shader_dims()),
            "results": results,
        });
        println!("{v}");
    }
    Ok(())
}

/// The machine, the network's FLOPs and the table's header, before the rows.
fn print_preamble(cfg: &gridnav::config::Checked, machine: &gridnav::bench::Machine) {
    println!("{}", machine.describe());
    let f = gridnav::bench::Flops::of(&cfg.shader_dims());
    println!(
        "network {:?}: {:.1} kFLOP a rollout step, {:.1} kFLOP a gradient sample; ppo and a2c at {} epochs x {} minibatches",
        cfg.agent.hidden,
        f.rollout_per_step / 1e3,
        f.grad_per_sample / 1e3,
        cfg.train.epochs,
        cfg.train.minibatches
    );
    println!("{}", header());
}

/// `bench --agents K`: the population sweep on every target.
fn bench_population(
    a: &BenchArgs,
    cfg: &gridnav::config::Checked,
    opts: &BenchOptions,
    targets: Vec<Target>,
    max_agents: u32,
    out: Output,
) -> Result<(), Failure> {
    let counts = agent_counts(max_agents);
    // Every population of the sweep must be a valid config before anything runs.
    for &k in &counts {
        input(cfg.with_overrides(&[
            format!("train.num_envs={}", k * a.envs_per_agent),
            format!("population.agents={k}"),
        ]))?;
    }
    if !out.json && !out.quiet {
        println!(
            "{:<22} {:>7} {:>9} {:>9} {:>10} {:>10}",
            "engine", "agents", "envs", "ppo SPS", "update ms", "gain vs K"
        );
    }
    let pb = out.progress((counts.len() * targets.len()) as u64, "populations");
    let mut results = Vec::new();
    for t in targets {
        let mut engine = t.engine;
        let mut points: Vec<PopulationPoint> = Vec::new();
        for &k in &counts {
            pb.set_message(format!("{} K = {k}", t.adapter));
            let (mut p, back) = run(measure_population(engine, opts, k, a.envs_per_agent))?;
            engine = back;
            let single = points.first().and_then(|s| s.ppo_sps).map(|s| s.median);
            p.gain_vs_single_runs = match (p.ppo_sps, single) {
                (Some(s), Some(one)) => Some(s.median / one),
                (Some(_), None) if k == 1 => Some(1.0),
                _ => None,
            };
            pb.inc(1);
            if !out.json && !out.quiet {
                let line = population_row(&t.adapter, k, a.envs_per_agent, &p);
                pb.suspend(|| println!("{line}"));
            }
            points.push(p);
        }
        results.push(serde_json::json!({
            "adapter": t.adapter,
            "backend": t.backend,
            "driver": t.driver,
            "population": points,
        }));
    }
    pb.finish_and_clear();
    if out.json {
        let v = serde_json::json!({
            "gridnav_version": env!("CARGO_PKG_VERSION"),
            "rollout_len": a.rollout_len,
            "envs_per_agent": a.envs_per_agent,
            "reps": a.reps,
            "warmup": a.warmup,
            "config": toml::Value::try_from(cfg).ok(),
            "results": results,
        });
        println!("{v}");
    }
    Ok(())
}

/// One population point as a table row.
fn population_row(adapter: &str, k: u32, envs_per_agent: u32, p: &PopulationPoint) -> String {
    let short: String = adapter
        .split(" (")
        .next()
        .unwrap_or("")
        .chars()
        .take(22)
        .collect();
    format!(
        "{:<22} {:>7} {:>9} {:>9} {:>10} {:>10}",
        short,
        k,
        k * envs_per_agent,
        p.ppo_sps.map_or("-".into(), |s| compact(s.median)),
        p.update_s
            .map_or("-".into(), |s| format!("{:.1}", s.median * 1e3)),
        p.gain_vs_single_runs
            .map_or("-".into(), |g| format!("{g:.2}x")),
    )
}

pub fn header() -> String {
    format!(
        "{:<22} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>13} {:>9} {:>9} {:>8} {:>9}",
        "engine",
        "N",
        "env/s",
        "rollout/s",
        "gae-loop",
        "gae-scan",
        "grad/s",
        "GFLOP/s %pk",
        "ppo SPS",
        "a2c SPS",
        "host ms",
        "B/env"
    )
}

/// One point as a table row; `peak` is the CPU's (lavapipe runs on the same cores).
fn row(engine: &str, p: &Point, peak: Option<f64>) -> String {
    let f = |s: &Option<Spread>| s.map_or("-".to_string(), |s| compact(s.median));
    // "llvmpipe (LLVM 15.0.6, 256 bits)" -> "llvmpipe".
    let short = engine.split(" (").next().unwrap_or(engine);
    let name: String = short.chars().take(22).collect();
    format!(
        "{:<22} {:>7} {:>9} {:>9} {:>9} {:>9} {:>9} {:>13} {:>9} {:>9} {:>8} {:>9}",
        name,
        p.num_envs,
        f(&p.env_steps_per_s),
        f(&p.rollout_steps_per_s),
        f(&p.gae_loop_per_s),
        f(&p.gae_scan_per_s),
        f(&p.grad_samples_per_s),
        match (p.grad_gflops, peak) {
            (Some(g), Some(pk)) => format!("{g:.1} {:>4.0}%", 100.0 * g / pk),
            (Some(g), None) => format!("{g:.1}"),
            _ => "-".into(),
        },
        f(&p.ppo_sps),
        f(&p.a2c_sps),
        p.ppo_split.map_or("-".into(), |s| format!(
            "{:.2}",
            (s.host_s + s.engine_other_s) * 1e3
        )),
        p.bytes_per_env.map_or("-".into(), |b| format!("{b:.0}")),
    )
}
