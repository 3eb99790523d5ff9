//! Full episodes of a trained agent on fresh seeds, for `gridnav eval` and
//! `gridnav render`: every env starts a whole episode at step 0 (no random
//! offset), runs `max_steps` steps through the same rollout kernel as
//! training, and reports that one episode.

use crate::config::Checked;
use crate::engine::bindings::{EnvResetBindings, RolloutBindings};
use crate::engine::consts::ENV_THREADS;
use crate::engine::kernels::Scratch;
use crate::engine::layout::*;
use crate::engine::recording::{BufferId, BufferKind, Engine};
use crate::engine::shaders::{step_ranges, ShaderDims};
use anyhow::{bail, Context};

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

/// Runs `opts.episodes` episodes of the agent `params` under `cfg`'s env;
/// `progress(done, total)` is called after each batch.
pub fn run_episodes(
    cfg: &Checked,
    params: &[f32],
    engine: &mut dyn Engine,
    opts: &EvalOptions,
    mut progress: impl FnMut(u32, u32),
) -> anyhow::Result<(Vec<Episode>, Vec<Trace>)> {
    // Evaluation runs one agent, whatever population the config came from.
    let dims = ShaderDims {
        agents: 1,
        ..cfg.shader_dims()
    };
    crate::engine::contract::check_dims(&dims)?;
    if params.len() != dims.agent_params() as usize {
        bail!(
            "{} parameters for the network of the config, which has {}",
            params.len(),
            dims.agent_params()
        );
    }
    if opts.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let batch = opts.episodes.min(EVAL_BATCH);
    let max_steps = cfg.env.max_steps;
    if max_steps == 0 {
        bail!("env.max_steps must be at least 1");
    }
    let chunk = max_steps.min(TIME_CHUNK);
    let (nb, tc) = (batch as u64, chunk as u64);
    let obs_bytes = tc * nb * dims.obs_dim() as u64 * 4;
    if obs_bytes > engine.max_storage_bytes() {
        bail!(
            "{} cannot bind the {obs_bytes}-byte observation buffer of {batch} episodes",
            engine.describe()
        );
    }
    let bank = match &opts.bank {
        Some(b) => b.clone(),
        None => crate::env::map_file::load(cfg)?,
    };
    if bank.len() % dims.map_words() as usize != 0 {
        bail!(
            "a map bank of {} words does not hold whole maps of {} words",
            bank.len(),
            dims.map_words()
        );
    }
    let mw = 2 * dims.map_words() as usize;
    // Every buffer goes back to the engine when `bufs` drops, failures included.
    let mut bufs = Scratch::new(engine);
    let uniform = |bufs: &mut Scratch, label: &str, bytes: usize| {
        bufs.made(label, bytes as u64, BufferKind::Uniform)
    };
    let storage =
        |bufs: &mut Scratch, label: &str, bytes: u64| bufs.made(label, bytes, BufferKind::Storage);
    let envp = uniform(&mut bufs, "envp", std::mem::size_of::<EnvParams>())?;
    let pbuf = bufs.buffer("params", BufferKind::Storage, params)?;
    let agents = uniform(&mut bufs, "agents", std::mem::size_of::<AgentParams>())?;
    let state = storage(
        &mut bufs,
        "env_state",
        nb * std::mem::size_of::<EnvState>() as u64,
    )?;
    let maps = storage(&mut bufs, "maps", nb * mw as u64 * 4)?;
    let stats = storage(
        &mut bufs,
        "ep_stats",
        nb * std::mem::size_of::<EpisodeStats>() as u64,
    )?;
    let obs = storage(&mut bufs, "obs", obs_bytes)?;
    let trans = storage(
        &mut bufs,
        "transitions",
        tc * nb * std::mem::size_of::<Transition>() as u64,
    )?;
    let last_value = storage(&mut bufs, "last_value", nb * 4)?;
    let step_chunk = dims.rollout_chunk(&cfg.env_params(1, 1));
    let mut ranges: Vec<BufferId> = Vec::new();
    for _ in 0..chunk.div_ceil(step_chunk) {
        ranges.push(uniform(
            &mut bufs,
            "range",
            std::mem::size_of::<StepRange>(),
        )?);
    }
    let bank_buf = bufs.buffer(
        "map_bank",
        BufferKind::Storage,
        crate::engine::kernels::bank_words(&bank),
    )?;
    let mut episodes = Vec::with_capacity(opts.episodes as usize);
    let mut traces = Vec::new();
    let mut b = 0u32;
    while (episodes.len() as u32) < opts.episodes {
        let n = (opts.episodes - episodes.len() as u32).min(batch);
        let mut p = cfg.env_params(n, n);
        // Each batch its own seed, as each agent of a population has.
        let agent = AgentParams {
            seed: opts.seed.wrapping_add(b.wrapping_mul(0x9E37_79B9)),
            ..cfg.agent_params()
        };
        bufs.rec.upload(agents, &[agent]);
        p.file_maps = bank.len() as u32 / dims.map_words();
        p.rollout_len = chunk;
        bufs.rec.upload(envp, &[p]);
        bufs.rec.dispatch(
            &dims,
            n.div_ceil(ENV_THREADS),
            EnvResetBindings {
                envp,
                env_state: state,
                maps,
                map_bank: bank_buf,
                agents,
            },
        );
        let (state_id, maps_id) = (bufs.rec.download(state), bufs.rec.download(maps));
        let mut out = bufs.flush().context("starting the evaluation episodes")?;
        let mut states: Vec<EnvState> = out.take(state_id, n as usize)?;
        // Whole episodes from step 0, each one counted.
        for s in &mut states {
            s.step = 0;
            s.counted = 1;
        }
        bufs.rec.upload(state, &states);
        let map_words: Vec<u32> = out.take(maps_id, n as usize * mw)?;
        let tracing = if b == 0 {
            opts.traced.min(n) as usize
        } else {
            0
        };
        // Each traced path starts at the episode's first state.
        let mut paths: Vec<(Vec<Cell>, Vec<Cell>)> = states[..tracing]
            .iter()
            .map(|s| (vec![(s.x, s.y)], vec![(s.tx, s.ty)]))
            .collect();
        let mut sums = vec![EpisodeStats::default(); n as usize];
        let mut done = 0;
        while done < max_steps {
            let len = (max_steps - done).min(chunk);
            p.rollout_len = len;
            bufs.rec.upload(envp, &[p]);
            // Traced episodes run a step per dispatch and read the env state
            // back after each: the robot's cell and target, whatever the
            // dynamics make of the observation.
            let per_dispatch = if tracing > 0 { 1 } else { step_chunk };
            let all = step_ranges(len, per_dispatch);
            for (i, mut r) in all.into_iter().enumerate() {
                let id = ranges[i % ranges.len()];
                r.greedy = opts.greedy as u32;
                bufs.rec.upload(id, &[r]);
                bufs.rec.dispatch(
                    &dims,
                    n.div_ceil(ENV_THREADS),
                    RolloutBindings {
                        envp,
                        params: pbuf,
                        env_state: state,
                        maps,
                        ep_stats: stats,
                        obs_buf: obs,
                        transitions: trans,
                        last_value,
                        range: id,
                        map_bank: bank_buf,
                        agents,
                    },
                );
                if tracing > 0 {
                    let after_id = bufs.rec.download(state);
                    let mut o = bufs.flush().context("running the evaluation episodes")?;
                    let after: Vec<EnvState> = o.take(after_id, tracing)?;
                    // The state after the episode's last step is the next episode's start.
                    if done + r.t_end < max_steps {
                        for ((path, targets), s) in paths.iter_mut().zip(&after) {
                            path.push((s.x, s.y));
                            targets.push((s.tx, s.ty));
                        }
                    }
                }
            }
            let stats_id = bufs.rec.download(stats);
            let mut out = bufs.flush().context("running the evaluation episodes")?;
            let st: Vec<EpisodeStats> = out.take(stats_id, n as usize)?;
            for (sum, s) in sums.iter_mut().zip(&st) {
                if s.steps != len {
                    bail!(
                        "{} stopped the rollout after {} of {len} steps (a driver loop limit?)",
                        bufs.engine.describe(),
                        s.steps
                    );
                }
                sum.episodes += s.episodes;
                sum.ret += s.ret;
                sum.targets += s.targets;
                sum.collisions += s.collisions;
            }
            done += len;
        }
        for (env, s) in sums.iter().enumerate() {
            if s.episodes != 1 {
                bail!(
                    "evaluation env {env} finished {} episodes in {max_steps} steps, expected 1",
                    s.episodes
                );
            }
            episodes.push(Episode {
                ret: s.ret as f64,
                targets: s.targets,
                collisions: s.collisions,
            });
        }
        for (env, (path, targets)) in paths.into_iter().enumerate() {
            let words = &map_words[env * mw..env * mw + mw / 2];
            traces.push(Trace {
                width: cfg.env.width,
                height: cfg.env.height,
                free: free_cells(words, cfg.env.width, cfg.env.height, dims.row_words()),
                path,
                targets,
                episode: episodes[env],
            });
        }
        b += 1;
        progress(episodes.len() as u32, opts.episodes);
    }
    Ok((episodes, traces))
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
