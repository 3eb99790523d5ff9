//! Full episodes of a trained agent on fresh seeds, for `gridnav eval` and
//! `gridnav render`: every env starts a whole episode at step 0 (no random
//! offset), runs `max_steps` steps through the same rollout kernel as
//! training, and reports that one episode.

use crate::config::Checked;
use crate::engine::bindings::{EnvResetBindings, RolloutBindings};
use crate::engine::consts::ENV_THREADS;
use crate::engine::env_buffers::{bank_words, EnvBuffers};
use crate::engine::kernels::Scratch;
use crate::engine::layout::*;
use crate::engine::recording::{BufferId, BufferKind, Engine};
use crate::engine::shaders::{step_ranges, ShaderDims};
use crate::ensure;
use crate::error::{Context, DeviceFault, Error, Result};

/// Episodes run side by side. Fixed, so that episode i gets the same seed
/// (and the same result) on every adapter whatever its memory.
pub const EVAL_BATCH: u32 = 256;
/// Steps per rollout call; an episode longer than this runs in several.
const TIME_CHUNK: u32 = 1024;

/// A cell (x, y).
type Cell = (i32, i32);

/// What to run.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Episodes to run.
    pub episodes: u32,
    /// Take the most likely action instead of sampling.
    pub greedy: bool,
    /// Seed of the maps, targets and sampled actions.
    pub seed: u32,
    /// Record the path of the first this many episodes.
    pub traced: u32,
    /// The map file's maps to use instead of reading `env.map_file` (a checkpoint's own).
    pub bank: Option<Vec<u32>>,
}

/// One finished episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Episode {
    pub ret: f64,
    pub targets: u32,
    pub collisions: u32,
}

/// The map and the robot's path in one traced episode (cell coordinates).
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    pub width: u32,
    pub height: u32,
    /// free[y * width + x]
    pub free: Vec<bool>,
    /// Robot cell before each step.
    pub path: Vec<(i32, i32)>,
    /// Target cell before each step.
    pub targets: Vec<(i32, i32)>,
    pub episode: Episode,
}

/// Summary statistics of a set of episodes.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    pub episodes: u32,
    pub mean_return: f64,
    /// Half-width of the 95% confidence interval of the mean return (normal approximation).
    pub return_ci95: f64,
    pub std_return: f64,
    pub targets_per_episode: f64,
    pub collisions_per_episode: f64,
}

pub fn summarise(eps: &[Episode]) -> Summary {
    let n = eps.len().max(1) as f64;
    let mean = eps.iter().map(|e| e.ret).sum::<f64>() / n;
    let var = if eps.len() > 1 {
        eps.iter().map(|e| (e.ret - mean).powi(2)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    Summary {
        episodes: eps.len() as u32,
        mean_return: mean,
        return_ci95: 1.96 * var.sqrt() / n.sqrt(),
        std_return: var.sqrt(),
        targets_per_episode: eps.iter().map(|e| e.targets as f64).sum::<f64>() / n,
        collisions_per_episode: eps.iter().map(|e| e.collisions as f64).sum::<f64>() / n,
    }
}

/// Runs `opts.episodes` whole episodes of the actor in `params` (one
/// agent's parameters for `cfg`'s network) on `engine`, in batches of up to
/// [`EVAL_BATCH`] envs; the first batch traces `opts.traced` of them.
/// `progress(done, total)` is called after each batch.
pub fn run_episodes(
    cfg: &Checked,
    params: &[f32],
    engine: &mut dyn Engine,
    opts: &EvalOptions,
    mut progress: impl FnMut(u32, u32),
) -> Result<(Vec<Episode>, Vec<Trace>)> {
    let plan = EvalPlan::new(cfg, params, &*engine, opts)?;
    // Every buffer goes back to the engine when `scratch` drops, failures included.
    let mut scratch = Scratch::new(engine);
    let bufs = EvalBuffers::create(&mut scratch, &plan, params)?;
    let mut episodes = Vec::with_capacity(opts.episodes as usize);
    let mut traces = Vec::new();
    let mut b = 0u32;
    while (episodes.len() as u32) < opts.episodes {
        let n = (opts.episodes - episodes.len() as u32).min(plan.batch);
        let tracing = if b == 0 {
            opts.traced.min(n) as usize
        } else {
            0
        };
        let mut batch = Batch::start(&mut scratch, &plan, &bufs, cfg, opts, b, n, tracing)?;
        let sums = batch.run(&mut scratch, &plan, &bufs, opts.greedy)?;
        let first = episodes.len();
        episodes.extend(batch_episodes(&sums, plan.max_steps)?);
        for (env, (path, targets)) in batch.paths.into_iter().enumerate() {
            let mw = plan.map_words;
            let words = &batch.map_words[env * mw..env * mw + mw / 2];
            traces.push(Trace {
                width: cfg.env.width,
                height: cfg.env.height,
                free: free_cells(words, cfg.env.width, cfg.env.height, plan.dims.row_words()),
                path,
                targets,
                episode: episodes[first + env],
            });
        }
        b += 1;
        progress(episodes.len() as u32, opts.episodes);
    }
    Ok((episodes, traces))
}

/// What an evaluation runs, checked before any buffer is made.
struct EvalPlan {
    /// One agent's kernels, whatever population the config came from.
    dims: ShaderDims,
    /// Envs per batch.
    batch: u32,
    max_steps: u32,
    /// Steps per rollout dispatch group (the observation buffer's length).
    chunk: u32,
    /// Steps per dispatch, as training splits its rollout.
    step_chunk: u32,
    bank: Vec<u32>,
    /// Words of both masks of one env's map.
    map_words: usize,
    env: EnvParams,
    agent: AgentParams,
}

impl EvalPlan {
    fn new(cfg: &Checked, params: &[f32], engine: &dyn Engine, opts: &EvalOptions) -> Result<Self> {
        let dims = ShaderDims {
            agents: 1,
            ..cfg.shader_dims()
        };
        crate::engine::contract::check_dims(&dims)?;
        ensure!(
            params.len() == dims.agent_params() as usize,
            Input,
            "{} parameters for the network of the config, which has {}",
            params.len(),
            dims.agent_params()
        );
        ensure!(opts.episodes != 0, Input, "--episodes must be at least 1");
        let batch = opts.episodes.min(EVAL_BATCH);
        let max_steps = cfg.env.max_steps;
        ensure!(max_steps != 0, Input, "env.max_steps must be at least 1");
        let chunk = max_steps.min(TIME_CHUNK);
        let obs_bytes = chunk as u64 * batch as u64 * dims.obs_dim() as u64 * 4;
        if obs_bytes > engine.max_storage_bytes() {
            return Err(Error::device(
                DeviceFault::Limit,
                format!(
                    "{} cannot bind the {obs_bytes}-byte observation buffer of {batch} episodes",
                    engine.describe()
                ),
            ));
        }
        let bank = match &opts.bank {
            Some(b) => b.clone(),
            None => crate::env::map_file::load(cfg)?,
        };
        ensure!(
            bank.len() % dims.map_words() as usize == 0,
            Input,
            "a map bank of {} words does not hold whole maps of {} words",
            bank.len(),
            dims.map_words()
        );
        let mut env = cfg.env_params(1, 1);
        env.file_maps = bank.len() as u32 / dims.map_words();
        Ok(EvalPlan {
            step_chunk: dims.rollout_chunk(&cfg.env_params(1, 1)),
            map_words: 2 * dims.map_words() as usize,
            dims,
            batch,
            max_steps,
            chunk,
            bank,
            env,
            agent: cfg.agent_params(),
        })
    }
}

/// The env set and the rollout's buffers for one batch of envs.
struct EvalBuffers {
    env: EnvBuffers,
    params: BufferId,
    obs: BufferId,
    transitions: BufferId,
    last_value: BufferId,
    /// Step-range uniforms, one per dispatch of a chunk.
    ranges: Vec<BufferId>,
}

impl EvalBuffers {
    fn create(s: &mut Scratch, plan: &EvalPlan, params: &[f32]) -> Result<Self> {
        let (nb, tc) = (plan.batch as u64, plan.chunk as u64);
        let d = &plan.dims;
        let env = s.env_buffers(d, plan.batch, 1, bank_words(&plan.bank).len())?;
        s.rec.upload(env.map_bank, bank_words(&plan.bank));
        let obs = s.made("obs", tc * nb * d.obs_dim() as u64 * 4, BufferKind::Storage)?;
        let transitions = s.made(
            "transitions",
            tc * nb * std::mem::size_of::<Transition>() as u64,
            BufferKind::Storage,
        )?;
        let mut ranges = Vec::new();
        for _ in 0..plan.chunk.div_ceil(plan.step_chunk) {
            ranges.push(s.made(
                "range",
                std::mem::size_of::<StepRange>() as u64,
                BufferKind::Uniform,
            )?);
        }
        Ok(EvalBuffers {
            env,
            params: s.buffer("params", BufferKind::Storage, params)?,
            obs,
            transitions,
            last_value: s.made("last_value", nb * 4, BufferKind::Storage)?,
            ranges,
        })
    }

    fn rollout(&self, range: BufferId) -> RolloutBindings {
        RolloutBindings {
            envp: self.env.envp,
            params: self.params,
            env_state: self.env.env_state,
            maps: self.env.maps,
            ep_stats: self.env.ep_stats,
            obs_buf: self.obs,
            transitions: self.transitions,
            last_value: self.last_value,
            range,
            map_bank: self.env.map_bank,
            agents: self.env.agents,
        }
    }
}

/// One batch of `n` envs, started: their maps and the traced envs' paths.
struct Batch {
    n: u32,
    env: EnvParams,
    map_words: Vec<u32>,
    /// The traced envs' cells and targets, from the episode's first state.
    paths: Vec<(Vec<Cell>, Vec<Cell>)>,
}

impl Batch {
    /// Resets batch `b`'s `n` envs (its own seed, as each agent of a
    /// population has) and sets each at step 0 of a counted episode.
    #[allow(clippy::too_many_arguments)]
    fn start(
        s: &mut Scratch,
        plan: &EvalPlan,
        bufs: &EvalBuffers,
        cfg: &Checked,
        opts: &EvalOptions,
        b: u32,
        n: u32,
        tracing: usize,
    ) -> Result<Self> {
        let agent = AgentParams {
            seed: opts.seed.wrapping_add(b.wrapping_mul(0x9E37_79B9)),
            ..plan.agent
        };
        let mut env = cfg.env_params(n, n);
        env.file_maps = plan.env.file_maps;
        env.rollout_len = plan.chunk;
        let e = &bufs.env;
        s.rec.upload(e.agents, &[agent]);
        s.rec.upload(e.envp, &[env]);
        let reset = EnvResetBindings {
            envp: e.envp,
            env_state: e.env_state,
            maps: e.maps,
            map_bank: e.map_bank,
            agents: e.agents,
        };
        s.rec.dispatch(&plan.dims, n.div_ceil(ENV_THREADS), reset);
        let (state_id, maps_id) = (s.rec.download(e.env_state), s.rec.download(e.maps));
        let mut out = s.flush().context("starting the evaluation episodes")?;
        let mut states: Vec<EnvState> = out.take(state_id, n as usize)?;
        // Whole episodes from step 0, each one counted.
        for st in &mut states {
            st.step = 0;
            st.counted = 1;
        }
        s.rec.upload(e.env_state, &states);
        let paths = states[..tracing]
            .iter()
            .map(|st| (vec![(st.x, st.y)], vec![(st.tx, st.ty)]))
            .collect();
        Ok(Batch {
            n,
            env,
            map_words: out.take(maps_id, n as usize * plan.map_words)?,
            paths,
        })
    }

    /// Runs the batch's `max_steps` steps in chunks; returns each env's sums.
    fn run(
        &mut self,
        s: &mut Scratch,
        plan: &EvalPlan,
        bufs: &EvalBuffers,
        greedy: bool,
    ) -> Result<Vec<EpisodeStats>> {
        let mut sums = vec![EpisodeStats::default(); self.n as usize];
        let mut done = 0;
        while done < plan.max_steps {
            let len = (plan.max_steps - done).min(plan.chunk);
            self.env.rollout_len = len;
            s.rec.upload(bufs.env.envp, &[self.env]);
            self.run_chunk(s, plan, bufs, greedy, done, len)?;
            let stats_id = s.rec.download(bufs.env.ep_stats);
            let mut out = s.flush().context("running the evaluation episodes")?;
            let st: Vec<EpisodeStats> = out.take(stats_id, self.n as usize)?;
            for (sum, x) in sums.iter_mut().zip(&st) {
                if x.steps != len {
                    return Err(Error::device(
                        DeviceFault::Limit,
                        format!(
                            "{} stopped the rollout after {} of {len} steps (a driver loop limit?)",
                            s.engine.describe(),
                            x.steps
                        ),
                    ));
                }
                sum.episodes += x.episodes;
                sum.ret += x.ret;
                sum.targets += x.targets;
                sum.collisions += x.collisions;
            }
            done += len;
        }
        Ok(sums)
    }

    /// The dispatches of one chunk of `len` steps from step `done`.
    /// Traced episodes run a step per dispatch and read the env state back
    /// after each: the robot's cell and target, whatever the dynamics make
    /// of the observation.
    fn run_chunk(
        &mut self,
        s: &mut Scratch,
        plan: &EvalPlan,
        bufs: &EvalBuffers,
        greedy: bool,
        done: u32,
        len: u32,
    ) -> Result<()> {
        let tracing = self.paths.len();
        let per_dispatch = if tracing > 0 { 1 } else { plan.step_chunk };
        for (i, mut r) in step_ranges(len, per_dispatch).into_iter().enumerate() {
            let id = bufs.ranges[i % bufs.ranges.len()];
            r.greedy = greedy as u32;
            s.rec.upload(id, &[r]);
            s.rec
                .dispatch(&plan.dims, self.n.div_ceil(ENV_THREADS), bufs.rollout(id));
            if tracing > 0 {
                let after_id = s.rec.download(bufs.env.env_state);
                let mut o = s.flush().context("running the evaluation episodes")?;
                let after: Vec<EnvState> = o.take(after_id, tracing)?;
                // The state after the episode's last step is the next episode's start.
                if done + r.t_end < plan.max_steps {
                    for ((path, targets), st) in self.paths.iter_mut().zip(&after) {
                        path.push((st.x, st.y));
                        targets.push((st.tx, st.ty));
                    }
                }
            }
        }
        Ok(())
    }
}

/// One episode per env, or an error if an env ran more or fewer.
fn batch_episodes(sums: &[EpisodeStats], max_steps: u32) -> Result<Vec<Episode>> {
    sums.iter()
        .enumerate()
        .map(|(env, s)| {
            ensure!(
                s.episodes == 1,
                Failed,
                "evaluation env {env} finished {} episodes in {max_steps} steps, expected 1",
                s.episodes
            );
            Ok(Episode {
                ret: s.ret as f64,
                targets: s.targets,
                collisions: s.collisions,
            })
        })
        .collect()
}

/// Unpacks a map's free-cell bitmask (rows of `row_words` words, bit x & 31).
fn free_cells(words: &[u32], w: u32, h: u32, row_words: u32) -> Vec<bool> {
    let mut free = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            let word = words[(y * row_words + (x >> 5)) as usize];
            free.push((word >> (x & 31)) & 1 == 1);
        }
    }
    free
}
