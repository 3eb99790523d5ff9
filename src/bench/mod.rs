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
use crate::engine::layout::{AgentParams, EnvParams};
use crate::engine::recording::{Engine, Profile};
use crate::engine::shaders::{Kernel, ShaderDims};
use crate::learn::model::{init_params, HostRng};
use crate::learn::trainer::{check_fits, EngineBack, Trainer, UpdateTiming};
use crate::{Error, Result};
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
pub fn measure_one_thread(o: &BenchOptions, n: u32) -> Result<OneThread> {
    let mut engine = crate::cpu::engine::CpuEngine::with_threads(1).map_err(device)?;
    let (env, rollout) = kernel_rates(&mut engine, o, n)?;
    Ok(OneThread {
        env_steps_per_s: env,
        rollout_steps_per_s: rollout,
    })
}

/// An engine's failure, its class (a device fault, a recording the
/// contracts refused) as the engine gave it.
fn device(e: Error) -> Error {
    e
}

/// The env kernels' inputs at N = `n`: seeded random actions and initial
/// parameters, the uniform and the agent, and the envs reset on `engine`.
struct EnvInputs {
    cfg: Checked,
    d: ShaderDims,
    p: EnvParams,
    agents: [AgentParams; 1],
    actions: Vec<u32>,
    params: Vec<f32>,
    envs: kernels::Envs,
    /// Env steps of one rollout, N * T.
    work: f64,
}

impl EnvInputs {
    fn new(engine: &mut dyn Engine, o: &BenchOptions, sets: &[String]) -> Result<EnvInputs> {
        let cfg = o.cfg.with_overrides(sets)?;
        let n = cfg.train.num_envs;
        let d = cfg.shader_dims();
        let work = n as f64 * cfg.train.rollout_len as f64;
        let mut rng = HostRng::new(7, 0xBE7C);
        let actions: Vec<u32> = (0..work as usize).map(|_| rng.below(d.n_actions)).collect();
        let params = init_params(&d, cfg.agent.init, 1);
        let bank =
            crate::env::map_file::load(&cfg).map_err(|e| Error::checkpoint(format!("{e:#}")))?;
        let mut p = cfg.env_params(n, n);
        p.file_maps = bank.len() as u32 / d.map_words();
        let agents = [cfg.agent_params()];
        let envs = kernels::env_reset(engine, &d, &p, &agents, &bank).map_err(device)?;
        Ok(EnvInputs {
            cfg,
            d,
            p,
            agents,
            actions,
            params,
            envs,
            work,
        })
    }

    /// The env_step kernel's measured repetitions.
    fn env_runs(&self, engine: &mut dyn Engine, o: &BenchOptions) -> Result<Vec<(Profile, f64)>> {
        let (d, p, agents) = (&self.d, &self.p, &self.agents);
        repeat(engine, o, |e| {
            kernels::env_step(e, d, p, agents, &self.envs, &self.actions).map(|_| ())
        })
    }

    /// The rollout kernel's measured repetitions and the last rollout.
    fn rollout_runs(
        &self,
        engine: &mut dyn Engine,
        o: &BenchOptions,
    ) -> Result<(Vec<(Profile, f64)>, kernels::Rollout)> {
        let (d, p, agents) = (&self.d, &self.p, &self.agents);
        let mut last = None;
        let runs = repeat(engine, o, |e| {
            last = Some(kernels::rollout(e, d, p, agents, &self.params, &self.envs)?);
            Ok(())
        })?;
        let last = last.ok_or_else(|| Error::input("bench needs at least one repetition"))?;
        Ok((runs, last))
    }
}

/// env_step and rollout kernel rates at N = `n`.
fn kernel_rates(
    engine: &mut dyn Engine,
    o: &BenchOptions,
    n: u32,
) -> Result<(Option<Spread>, Option<Spread>)> {
    let inputs = EnvInputs::new(engine, o, &[format!("train.num_envs={n}")])?;
    let env_runs = inputs.env_runs(engine, o)?;
    let (rollout_runs, _) = inputs.rollout_runs(engine, o)?;
    Ok((
        kernel_rate(&env_runs, &[Kernel::EnvStep], inputs.work),
        kernel_rate(&rollout_runs, &[Kernel::Rollout], inputs.work),
    ))
}

/// Runs `f` warm-up + reps times; returns the measured (profile, wall seconds).
fn repeat(
    engine: &mut dyn Engine,
    o: &BenchOptions,
    mut f: impl FnMut(&mut dyn Engine) -> Result<()>,
) -> Result<Vec<(Profile, f64)>> {
    let mut out = Vec::new();
    for rep in 0..o.warmup + o.reps {
        engine.set_profiling(true);
        let start = Instant::now();
        f(engine).map_err(device)?;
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
/// updates take in turn and give back, as does a failure.
pub fn measure(
    mut engine: Box<dyn Engine>,
    o: &BenchOptions,
    n: u32,
) -> Result<(Point, Box<dyn Engine>), EngineBack> {
    let (cfg, mut point) = match measure_kernels(&mut *engine, o, n) {
        Ok(measured) => measured,
        Err(error) => return Err(EngineBack { error, engine }),
    };
    if n > o.max_train_envs || check_fits(&cfg, &*engine).is_err() {
        return Ok((point, engine));
    }
    // Whole updates, each loss on a fresh trainer, at the config's epochs
    // and minibatches: what `train` runs with the same config.
    let losses = ["train.algo=\"ppo\"", "train.algo=\"a2c\""]
        .map(|set| cfg.with_overrides(&[set.to_string()]));
    let [ppo, a2c] = match losses {
        [Ok(ppo), Ok(a2c)] => [ppo, a2c],
        [Err(error), _] | [_, Err(error)] => return Err(EngineBack { error, engine }),
    };
    let trainer = Trainer::new(ppo.clone(), engine)?;
    let (ppo_figures, engine) = on_trainer(trainer, |t| ppo_updates(t, o, &ppo))?;
    point.bytes_per_env = Some(ppo_figures.buffer_bytes as f64 / n as f64);
    point.ppo_sps = Spread::of(ppo_figures.sps);
    point.grad_samples_per_s = Spread::of(ppo_figures.grad);
    point.ppo_split = median_split(ppo_figures.splits);
    let trainer = Trainer::new(a2c, engine)?;
    let (sps, engine) = on_trainer(trainer, |t| Ok(update_rates(t, o, false)?.0))?;
    point.a2c_sps = Spread::of(sps);
    let flops = Flops::of(&cfg.shader_dims());
    point.rollout_gflops = point
        .rollout_steps_per_s
        .map(|s| s.median * flops.rollout_per_step / 1e9);
    point.grad_gflops = point
        .grad_samples_per_s
        .map(|s| s.median * flops.grad_per_sample / 1e9);
    Ok((point, engine))
}

/// The kernels' figures at N = `n` (env step, rollout, both GAE kernels)
/// and the config measured.
fn measure_kernels(engine: &mut dyn Engine, o: &BenchOptions, n: u32) -> Result<(Checked, Point)> {
    let sets = [
        format!("train.num_envs={n}"),
        "train.updates=1000000".into(),
    ];
    let inputs = EnvInputs::new(engine, o, &sets)?;
    let env_runs = inputs.env_runs(engine, o)?;
    let (rollout_runs, r) = inputs.rollout_runs(engine, o)?;
    let (d, agents) = (&inputs.d, &inputs.agents);
    let gp = crate::engine::layout::GaeParams {
        n_envs: n,
        envs_per_agent: n,
        ..inputs.cfg.gae_params()
    };
    let gae_runs = |engine: &mut dyn Engine, scan: bool| {
        repeat(engine, o, |e| {
            kernels::gae(e, d, scan, &gp, agents, &r.transitions, &r.last_value).map(|_| ())
        })
    };
    let loop_runs = gae_runs(engine, false)?;
    let scan_runs = gae_runs(engine, true)?;
    let work = inputs.work;
    let point = Point {
        num_envs: n,
        rollout_len: inputs.cfg.train.rollout_len,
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
    Ok((inputs.cfg, point))
}

/// Runs `f` on `trainer`, then hands its engine back (its buffers
/// released) with what `f` measured, or with `f`'s error.
fn on_trainer<T>(
    mut trainer: Trainer,
    f: impl FnOnce(&mut Trainer) -> Result<T>,
) -> Result<(T, Box<dyn Engine>), EngineBack> {
    let measured = f(&mut trainer);
    let engine = trainer.into_engine();
    match measured {
        Ok(v) => Ok((v, engine)),
        Err(error) => Err(EngineBack { error, engine }),
    }
}

/// What the `ppo` updates measured.
struct PpoFigures {
    sps: Vec<f64>,
    grad: Vec<f64>,
    splits: Vec<UpdateSplit>,
    buffer_bytes: u64,
}

/// The `ppo` updates' rates and where their time went, from the kernel
/// profiles (none without timestamps).
fn ppo_updates(trainer: &mut Trainer, o: &BenchOptions, ppo: &Checked) -> Result<PpoFigures> {
    let (sps, runs) = update_rates(trainer, o, true)?;
    let learn = [Kernel::AdvStats, Kernel::Grad, Kernel::GradReduce];
    let t = &ppo.train;
    let samples = t.epochs as f64 * t.num_envs as f64 * t.rollout_len as f64;
    let (mut grad, mut splits) = (Vec::new(), Vec::new());
    for (prof, timing) in runs.iter().filter(|(p, _)| !p.kernels.is_empty()) {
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
    Ok(PpoFigures {
        sps,
        grad,
        splits,
        buffer_bytes: trainer.buffer_bytes(),
    })
}

/// Warm-up + reps updates on `trainer`: the measured ones' SPS, timings
/// and, when `profile`, kernel profiles (profiling costs a little time).
#[allow(clippy::type_complexity)]
fn update_rates(
    trainer: &mut Trainer,
    o: &BenchOptions,
    profile: bool,
) -> Result<(Vec<f64>, Vec<(Profile, UpdateTiming)>)> {
    let (mut sps, mut runs) = (Vec::new(), Vec::new());
    for rep in 0..o.warmup + o.reps {
        trainer.engine_mut().set_profiling(profile);
        let m = trainer.update()?;
        let prof = match profile {
            true => trainer.engine_mut().take_profile(),
            false => Profile::default(),
        };
        trainer.engine_mut().set_profiling(false);
        if rep >= o.warmup {
            sps.push(m.sps);
            runs.push((prof, trainer.last_timing()));
        }
    }
    Ok((sps, runs))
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
/// envs each on `engine`, which the population's trainer takes and gives
/// back, as does a failure.
pub fn measure_population(
    engine: Box<dyn Engine>,
    o: &BenchOptions,
    agents: u32,
    envs_per_agent: u32,
) -> Result<(PopulationPoint, Box<dyn Engine>), EngineBack> {
    let cfg = o.cfg.with_overrides(&[
        "train.algo=\"ppo\"".into(),
        format!("train.num_envs={}", agents * envs_per_agent),
        format!("population.agents={agents}"),
        "train.updates=1000000".into(),
    ]);
    let cfg = match cfg {
        Ok(cfg) => cfg,
        Err(error) => return Err(EngineBack { error, engine }),
    };
    let trainer = Trainer::new(cfg, engine)?;
    let ((sps, runs), engine) = on_trainer(trainer, |t| update_rates(t, o, false))?;
    let point = PopulationPoint {
        agents,
        envs_per_agent,
        ppo_sps: Spread::of(sps),
        update_s: Spread::of(runs.iter().map(|r| r.1.total_s).collect()),
        gain_vs_single_runs: None,
    };
    Ok((point, engine))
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
