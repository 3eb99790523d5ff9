//! The measurements behind `gridnav bench`: for one engine and one env count
//! N, the env alone (random actions), the fused rollout, both GAE kernels,
//! the gradient, and whole `ppo` and `a2c` updates, each repeated after a
//! warm-up. Kernel figures come from the engine's profile (GPU timestamp
//! queries, or the CPU backend's wall clock per dispatch), so transfers do not
//! count; whole updates are wall time, split into kernels, the engine's other
//! work (uploads, submits, readbacks) and the host's (Adam, clipping, shuffles).
//! Inputs are seeded, so two runs measure the same work.

pub mod learning;

use crate::config::Checked;
use crate::engine::kernels;
use crate::engine::recording::{Engine, Profile};
use crate::engine::shaders::Kernel;
use crate::learn::model::{init_params, HostRng};
use crate::learn::trainer::Trainer;
use serde::Serialize;
use std::time::Instant;

/// Median, min and max of repeated measurements.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    pub max: f64,
}

impl Spread {
    pub fn of(mut v: Vec<f64>) -> Option<Spread> {
        v.retain(|x| x.is_finite());
        if v.is_empty() {
            return None;
        }
        v.sort_by(|a, b| a.total_cmp(b));
        Some(Spread {
            median: v[v.len() / 2],
            min: v[0],
            max: v[v.len() - 1],
        })
    }
}

/// What to measure.
#[derive(Clone, Debug)]
pub struct BenchOptions {
    /// Env and network settings (num_envs and the loss are set per measurement).
    pub cfg: Checked,
    /// Measured repetitions after the warm-up.
    pub reps: u32,
    /// Unmeasured repetitions first (shader compilation, caches).
    pub warmup: u32,
    /// Whole training updates are measured up to this N (they cost the most).
    pub max_train_envs: u32,
}

/// Median seconds of one `ppo` update, by where they went.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct UpdateSplit {
    pub total_s: f64,
    /// The rollout kernel.
    pub rollout_s: f64,
    /// GAE and explained-variance kernels.
    pub advantage_s: f64,
    /// Advantage statistics, gradient and gradient-reduce kernels.
    pub learn_s: f64,
    /// Inside the engine but not in a kernel: uploads, submits, readbacks, waits.
    pub engine_other_s: f64,
    /// On the host: Adam, clipping, minibatch shuffles, bookkeeping.
    pub host_s: f64,
}

/// Every figure at one N. Rates are per second; None where not measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Point {
    pub num_envs: u32,
    pub rollout_len: u32,
    /// env_step kernel, actions given (env steps/s).
    pub env_steps_per_s: Option<Spread>,
    /// Fused rollout kernel: env + actor + critic + sampling (env steps/s).
    pub rollout_steps_per_s: Option<Spread>,
    /// GAE by the per-env loop (elements/s).
    pub gae_loop_per_s: Option<Spread>,
    /// GAE by the time-parallel scan (elements/s).
    pub gae_scan_per_s: Option<Spread>,
    /// Gradient samples/s of the `ppo` updates (adv stats + grad + reduce).
    pub grad_samples_per_s: Option<Spread>,
    /// The rollout's median rate in GFLOP/s ([`Flops::rollout_per_step`]).
    pub rollout_gflops: Option<f64>,
    /// The gradient's median rate in GFLOP/s ([`Flops::grad_per_sample`]).
    pub grad_gflops: Option<f64>,
    /// Whole `ppo` updates at the config's epochs and minibatches, env steps/s.
    pub ppo_sps: Option<Spread>,
    /// Whole `a2c` updates at the config's epochs and minibatches, env steps/s.
    pub a2c_sps: Option<Spread>,
    /// Where a `ppo` update's time went (medians).
    pub ppo_split: Option<UpdateSplit>,
    /// Engine memory of a training run per env, bytes.
    pub bytes_per_env: Option<f64>,
    /// The CPU backend on one thread: env_step and rollout (env steps/s), so
    /// the scaling to all threads is the ratio to the figures above.
    pub one_thread: Option<OneThread>,
}

/// Kernel rates of the CPU backend on a pool of one thread.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OneThread {
    pub env_steps_per_s: Option<Spread>,
    pub rollout_steps_per_s: Option<Spread>,
}

/// env_step and rollout rates of the CPU backend on one thread at N = `n`.
pub fn measure_one_thread(o: &BenchOptions, n: u32) -> anyhow::Result<OneThread> {
    let mut engine = crate::cpu::engine::CpuEngine::with_threads(1)?;
    let (env, rollout) = kernel_rates(&mut engine, o, n)?;
    Ok(OneThread {
        env_steps_per_s: env,
        rollout_steps_per_s: rollout,
    })
}

/// env_step and rollout kernel rates at N = `n`.
fn kernel_rates(
    engine: &mut dyn Engine,
    o: &BenchOptions,
    n: u32,
) -> anyhow::Result<(Option<Spread>, Option<Spread>)> {
    let cfg = o.cfg.with_overrides(&[format!("train.num_envs={n}")])?;
    let d = cfg.shader_dims();
    let work = n as f64 * cfg.train.rollout_len as f64;
    let mut rng = HostRng::new(7, 0xBE7C);
    let actions: Vec<u32> = (0..work as usize).map(|_| rng.below(d.n_actions)).collect();
    let params = init_params(&d, cfg.agent.init, 1);
    let bank = crate::env::map_file::load(&cfg)?;
    let mut p = cfg.env_params(n, n);
    p.file_maps = bank.len() as u32 / d.map_words();
    let agents = [cfg.agent_params()];
    let envs = kernels::env_reset(engine, &d, &p, &agents, &bank)?;
    let env_runs = repeat(engine, o, |e| {
        kernels::env_step(e, &d, &p, &agents, &envs, &actions).map(|_| ())
    })?;
    let rollout_runs = repeat(engine, o, |e| {
        kernels::rollout(e, &d, &p, &agents, &params, &envs).map(|_| ())
    })?;
    Ok((
        kernel_rate(&env_runs, &[Kernel::EnvStep], work),
        kernel_rate(&rollout_runs, &[Kernel::Rollout], work),
    ))
}

/// Runs `f` warm-up + reps times; returns the measured (profile, wall seconds).
fn repeat(
    engine: &mut dyn Engine,
    o: &BenchOptions,
    mut f: impl FnMut(&mut dyn Engine) -> anyhow::Result<()>,
) -> anyhow::Result<Vec<(Profile, f64)>> {
    let mut out = Vec::new();
    for rep in 0..o.warmup + o.reps {
        engine.set_profiling(true);
        let start = Instant::now();
        f(engine)?;
        let wall = start.elapsed().as_secs_f64();
        let p = engine.take_profile();
        engine.set_profiling(false);
        if rep >= o.warmup {
            out.push((p, wall));
        }
    }
    Ok(out)
}

/// `work` units per second of `kernels`' time in each repetition (None without timestamps).
fn kernel_rate(runs: &[(Profile, f64)], kernels: &[Kernel], work: f64) -> Option<Spread> {
    Spread::of(
        runs.iter()
            .filter(|(p, _)| !p.kernels.is_empty())
            .map(|(p, _)| work / kernels.iter().map(|k| p.seconds(*k)).sum::<f64>())
            .collect(),
    )
}

/// Every figure for N = `n` on `engine`, which the trainers of the whole
/// updates take in turn and give back.
pub fn measure(
    mut engine: Box<dyn Engine>,
    o: &BenchOptions,
    n: u32,
) -> anyhow::Result<(Point, Box<dyn Engine>)> {
    let cfg = o.cfg.with_overrides(&[
        format!("train.num_envs={n}"),
        "train.updates=1000000".into(),
    ])?;
    let d = cfg.shader_dims();
    let t = cfg.train.rollout_len;
    let p = cfg.env_params(n, n);
    let work = n as f64 * t as f64;
    let mut rng = HostRng::new(7, 0xBE7C);
    let actions: Vec<u32> = (0..work as usize).map(|_| rng.below(d.n_actions)).collect();
    let params = init_params(&d, cfg.agent.init, 1);
    let bank = crate::env::map_file::load(&cfg)?;
    let mut p = p;
    p.file_maps = bank.len() as u32 / d.map_words();
    let agents = [cfg.agent_params()];
    let envs = kernels::env_reset(&mut *engine, &d, &p, &agents, &bank)?;

    let env_runs = repeat(&mut *engine, o, |e| {
        kernels::env_step(e, &d, &p, &agents, &envs, &actions).map(|_| ())
    })?;
    let mut last = None;
    let rollout_runs = repeat(&mut *engine, o, |e| {
        last = Some(kernels::rollout(e, &d, &p, &agents, &params, &envs)?);
        Ok(())
    })?;
    let r = last.expect("at least one rollout");
    let gp = crate::engine::layout::GaeParams {
        n_envs: n,
        envs_per_agent: n,
        ..cfg.gae_params()
    };
    let loop_runs = repeat(&mut *engine, o, |e| {
        kernels::gae(e, &d, false, &gp, &agents, &r.transitions, &r.last_value).map(|_| ())
    })?;
    let scan_runs = repeat(&mut *engine, o, |e| {
        kernels::gae(e, &d, true, &gp, &agents, &r.transitions, &r.last_value).map(|_| ())
    })?;

    let mut point = Point {
        num_envs: n,
        rollout_len: t,
        env_steps_per_s: kernel_rate(&env_runs, &[Kernel::EnvStep], work),
        rollout_steps_per_s: kernel_rate(&rollout_runs, &[Kernel::Rollout], work),
        gae_loop_per_s: kernel_rate(&loop_runs, &[Kernel::GaeLoop], work),
        gae_scan_per_s: kernel_rate(&scan_runs, &[Kernel::GaeScan], work),
        grad_samples_per_s: None,
        rollout_gflops: None,
        grad_gflops: None,
        ppo_sps: None,
        a2c_sps: None,
        ppo_split: None,
        bytes_per_env: None,
        one_thread: None,
    };
    if n > o.max_train_envs || crate::learn::trainer::check_fits(&cfg, &*engine).is_err() {
        return Ok((point, engine));
    }

    // Whole updates, each loss on a fresh trainer, at the config's epochs
    // and minibatches: what `train` runs with the same config.
    let ppo = cfg.with_overrides(&["train.algo=\"ppo\"".into()])?;
    let mut trainer = Trainer::new(ppo.clone(), engine)?;
    let mut sps = Vec::new();
    let mut grad = Vec::new();
    let mut splits = Vec::new();
    let learn = [Kernel::AdvStats, Kernel::Grad, Kernel::GradReduce];
    for rep in 0..o.warmup + o.reps {
        trainer.engine_mut().set_profiling(true);
        let m = trainer.update()?;
        let prof = trainer.engine_mut().take_profile();
        trainer.engine_mut().set_profiling(false);
        if rep < o.warmup {
            continue;
        }
        let timing = trainer.last_timing();
        sps.push(m.sps);
        let samples = ppo.train.epochs as f64 * work;
        if !prof.kernels.is_empty() {
            let learn_s: f64 = learn.iter().map(|k| prof.seconds(*k)).sum();
            grad.push(samples / learn_s);
            splits.push(UpdateSplit {
                total_s: timing.total_s,
                rollout_s: prof.seconds(Kernel::Rollout),
                advantage_s: prof.seconds(Kernel::GaeLoop)
                    + prof.seconds(Kernel::GaeScan)
                    + prof.seconds(Kernel::EvPartials),
                learn_s,
                engine_other_s: (timing.engine_s - prof.total()).max(0.0),
                host_s: timing.total_s - timing.engine_s,
            });
        }
    }
    point.bytes_per_env = Some(trainer.buffer_bytes() as f64 / n as f64);
    let engine = trainer.into_engine();
    point.ppo_sps = Spread::of(sps);
    point.grad_samples_per_s = Spread::of(grad);
    point.ppo_split = median_split(splits);

    let a2c = cfg.with_overrides(&["train.algo=\"a2c\"".into()])?;
    let mut trainer = Trainer::new(a2c, engine)?;
    let mut sps = Vec::new();
    for rep in 0..o.warmup + o.reps {
        let m = trainer.update()?;
        if rep >= o.warmup {
            sps.push(m.sps);
        }
    }
    point.a2c_sps = Spread::of(sps);
    let flops = Flops::of(&d);
    point.rollout_gflops = point
        .rollout_steps_per_s
        .map(|s| s.median * flops.rollout_per_step / 1e9);
    point.grad_gflops = point
        .grad_samples_per_s
        .map(|s| s.median * flops.grad_per_sample / 1e9);
    Ok((point, trainer.into_engine()))
}

/// The arithmetic the kernels do, counted from the network's shape: a
/// multiply-add is 2 FLOPs; biases, activations, the softmax and the losses
/// are not counted (under 2 % of the total at 32-32).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Flops {
    /// The actor's and the critic's forward pass for one env step.
    pub rollout_per_step: f64,
    /// One gradient sample: both forward passes again, the backward passes
    /// to the first hidden layer and every weight's gradient.
    pub grad_per_sample: f64,
}

impl Flops {
    pub fn of(d: &crate::engine::shaders::ShaderDims) -> Flops {
        let (od, n1, n2, na) = d.net_sizes();
        let (od, n1, n2, na) = (od as f64, n1 as f64, n2 as f64, na as f64);
        let weights = |heads: f64| od * n1 + n1 * n2 + n2 * heads;
        let forward = weights(na) + weights(1.0);
        // Deltas through the head and layer 2 of each net (the value head's is a product).
        let backward = (na * n2 + n2 * n1) + (n2 + n2 * n1);
        Flops {
            rollout_per_step: 2.0 * forward,
            grad_per_sample: 2.0 * (forward + backward + forward),
        }
    }
}

/// What `gridnav bench` assumes of the machine it runs on, printed with its
/// figures so that figures from different machines can be told apart.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Machine {
    /// The CPU's model name (`/proc/cpuinfo` on Linux; "unknown" elsewhere).
    pub cpu: String,
    /// Hardware threads the CPU backend runs on.
    pub threads: usize,
    /// The lane width the CPU backend runs ([`crate::cpu::lanes::preferred`]).
    pub lanes: String,
    /// f32 lanes of one vector operation at that width.
    pub lanes_f32: usize,
    /// Whether the CPU has fused multiply-add.
    pub fma: bool,
    /// The clock read from the OS, GHz (the current one: turbo and
    /// throttling move it).
    pub ghz: Option<f64>,
    /// threads x 2 vector units x lanes x (2 FLOPs with FMA, else 1) x GHz.
    pub peak_gflops: Option<f64>,
}

impl Machine {
    pub fn probe() -> Machine {
        let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let field = |name: &str| {
            info.lines()
                .find(|l| l.starts_with(name))
                .and_then(|l| l.split(':').nth(1))
                .map(|v| v.trim().to_string())
        };
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let w = crate::cpu::lanes::preferred();
        let fma = cpu_has_fma();
        let ghz = field("cpu MHz")
            .and_then(|v| v.parse::<f64>().ok())
            .map(|m| m / 1e3);
        // Two vector FMA (or add and multiply) units a core is what every
        // x86-64 core since Haswell and Zen has, and Arm's big cores.
        let per_cycle = 2.0 * w.lanes() as f64 * if fma { 2.0 } else { 1.0 };
        Machine {
            cpu: field("model name").unwrap_or_else(|| "unknown".into()),
            threads,
            lanes: w.name().into(),
            lanes_f32: w.lanes(),
            fma,
            ghz,
            peak_gflops: ghz.map(|g| threads as f64 * per_cycle * g),
        }
    }

    /// One line for the table's head.
    pub fn describe(&self) -> String {
        let peak = match (self.ghz, self.peak_gflops) {
            (Some(g), Some(p)) => format!(
                "f32 peak {p:.0} GFLOP/s assumed ({} threads x 2 units x {} lanes x {} x {g:.2} GHz)",
                self.threads,
                self.lanes_f32,
                if self.fma { "2 (FMA)" } else { "1" }
            ),
            _ => "no clock reading, so no peak".into(),
        };
        format!(
            "CPU: {}, {} threads, lanes {}, FMA {}; {peak}",
            self.cpu,
            self.threads,
            self.lanes,
            if self.fma { "yes" } else { "no" }
        )
    }
}

fn cpu_has_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(target_arch = "aarch64")]
    {
        true
    }
    #[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
    {
        false
    }
}

/// Throughput of a population of `agents` agents at one number of envs per agent.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PopulationPoint {
    pub agents: u32,
    pub envs_per_agent: u32,
    /// Whole `ppo` updates of all agents, env steps/s.
    pub ppo_sps: Option<Spread>,
    /// Seconds per update of the whole population.
    pub update_s: Option<Spread>,
    /// Median SPS over the median SPS of one agent alone (filled in by the
    /// caller): K single runs one after another run at one agent's SPS, so
    /// this is the speed-up of training them together.
    pub gain_vs_single_runs: Option<f64>,
}

/// Whole `ppo` updates of a population of `agents` agents with `envs_per_agent`
/// envs each on `engine`, which the population's trainer takes and gives back.
pub fn measure_population(
    engine: Box<dyn Engine>,
    o: &BenchOptions,
    agents: u32,
    envs_per_agent: u32,
) -> anyhow::Result<(PopulationPoint, Box<dyn Engine>)> {
    let cfg = o.cfg.with_overrides(&[
        "train.algo=\"ppo\"".into(),
        format!("train.num_envs={}", agents * envs_per_agent),
        format!("population.agents={agents}"),
        "train.updates=1000000".into(),
    ])?;
    let mut trainer = Trainer::new(cfg, engine)?;
    let (mut sps, mut secs) = (Vec::new(), Vec::new());
    for rep in 0..o.warmup + o.reps {
        let m = trainer.update()?;
        if rep >= o.warmup {
            sps.push(m.sps);
            secs.push(trainer.last_timing().total_s);
        }
    }
    let point = PopulationPoint {
        agents,
        envs_per_agent,
        ppo_sps: Spread::of(sps),
        update_s: Spread::of(secs),
        gain_vs_single_runs: None,
    };
    Ok((point, trainer.into_engine()))
}

/// 1, 2, 4, ... up to `max` (and `max` itself when it is not a power of two).
pub fn agent_counts(max: u32) -> Vec<u32> {
    env_counts(1, max.max(1))
}

/// The split of the median-time update.
fn median_split(mut v: Vec<UpdateSplit>) -> Option<UpdateSplit> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_s.total_cmp(&b.total_s));
    Some(v[v.len() / 2])
}

/// N = 256, 512, ... up to `max` (and `max` itself when it is not a power of two).
pub fn env_counts(min: u32, max: u32) -> Vec<u32> {
    let mut out = Vec::new();
    let mut n = min.max(1).next_power_of_two();
    while n < max {
        out.push(n);
        n *= 2;
    }
    out.push(max);
    out
}
