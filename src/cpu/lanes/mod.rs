//! The lane engine: the CPU backend's `rollout` and `env_step`, W envs at a
//! time in SIMD lanes ([`width`] picks W at run time), `grad` as blocked
//! matrix products with W units in lanes (`lanes::grad`), `grad_reduce` read row by row
//! (`lanes::grad_reduce`), and the epoch's sample order W positions at a
//! time for `grad` and `adv_stats` (`lanes::order`, `lanes::adv_stats`).
//!
//! A chunk of W envs of one agent is loaded from the shared buffer layout into
//! lanes (structure of arrays) at the start of a step range and stored back at
//! its end. Every step runs in lanes: observe with the ray march, the actor and
//! critic MLPs, log-softmax with [`super::math`]'s exp and ln, sampling with
//! the counter-based RNG, the env step and its reward. The rare events go one
//! lane at a time through the scalar twin itself: a target reached draws the
//! next one ([`Env::draw_target`]), and a truncation observes, bootstraps and
//! resets ([`Env::env_finish_episode`], a map generator and a flood fill).
//!
//! The scalar twins stay the readable reference, and the lanes equal them bit
//! for bit (tests/lanes.rs, at every width this CPU runs): each lane does the
//! twin's f32 operations in the twin's order, most of them by calling the
//! twin's own pure functions per lane.

pub(crate) mod adv_stats;
pub(crate) mod grad;
pub(crate) mod grad_reduce;
mod mlp;
pub(crate) mod order;
mod probe;
pub mod width;

pub use probe::preferred;

use mlp::Trunk;

use super::env::{direction, distance, distance2_fx, Env};
use super::math::exp;
use super::mlp::critic_value;
use super::rng::{rng_u32, unit_f32};
use super::Shared;
use crate::engine::consts::{DRAW_ACTION, DRAW_TURN, FLAG_TRUNCATED, HEADINGS};
use crate::engine::layout::{
    AgentParams, EnvParams, EnvState, EpisodeStats, StepRange, Transition,
};
use crate::engine::shaders::ShaderDims;
use rayon::prelude::*;
use width::{LaneFn, Width};

/// Words of the chunk's copy of its envs' free maps: W (<= 16) lanes of at
/// most 128 words (64 x 64 cells), each at a power-of-two stride, so that a
/// masked index is in bounds without a check in the vectorised loop.
const LOCAL: usize = 16 * 128;
/// The largest obs_dim.
const MAX_OBS: usize = crate::engine::shaders::MAX_OBS_DIM;

/// What drives the actions.
#[derive(Clone, Copy)]
enum Policy<'a> {
    /// The fused rollout: the agents' parameters.
    Params(&'a [f32]),
    /// `env_step`: `[T][N]` given actions.
    Given(&'a [u32]),
}

/// What every chunk of one dispatch shares.
struct Ctx<'a> {
    d: &'a ShaderDims,
    p: &'a EnvParams,
    agents: &'a [AgentParams],
    range: StepRange,
    policy: Policy<'a>,
    obs: &'a Shared<'a, f32>,
    transitions: &'a Shared<'a, Transition>,
    bank: &'a [u32],
}

/// Up to W consecutive envs of one agent, starting at `env0`.
struct Chunk<'a> {
    env0: u32,
    states: &'a mut [EnvState],
    maps: &'a mut [u32],
    stats: &'a mut [EpisodeStats],
    last: Option<&'a mut [f32]>,
}

/// Runs `rollout` (with `params`) or `env_step` (with `actions`) over its
/// bindings, at `width`. Bindings as in [`crate::engine::bindings::RolloutBindings`]
/// or [`crate::engine::bindings::EnvStepBindings`], already checked.
pub(crate) fn run_rollout(width: Width, d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [envp, params, env_state, maps, ep_stats, obs, transitions, last_value, range, bank, agents] =
        b
    else {
        unreachable!("rollout takes 11 bindings, as the contract checked")
    };
    let last: &mut [f32] = super::view_mut(last_value);
    run(
        width,
        d,
        super::uniform(envp),
        super::uniform(range),
        Policy::Params(super::view(params)),
        super::view_mut(env_state),
        maps,
        super::view_mut(ep_stats),
        Some(last),
        obs,
        transitions,
        bank,
        super::view(agents),
    )
}

/// [`run_rollout`] for `env_step`.
pub(crate) fn run_env_step(width: Width, d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [envp, env_state, maps, ep_stats, actions, obs, transitions, range, bank, agents] = b
    else {
        unreachable!("env_step takes 10 bindings, as the contract checked")
    };
    run(
        width,
        d,
        super::uniform(envp),
        super::uniform(range),
        Policy::Given(actions),
        super::view_mut(env_state),
        maps,
        super::view_mut(ep_stats),
        None,
        obs,
        transitions,
        bank,
        super::view(agents),
    )
}

#[allow(clippy::too_many_arguments)]
fn run(
    width: Width,
    d: &ShaderDims,
    p: EnvParams,
    range: StepRange,
    policy: Policy,
    states: &mut [EnvState],
    maps: &mut [u32],
    stats: &mut [EpisodeStats],
    mut last: Option<&mut [f32]>,
    obs: &mut [u32],
    transitions: &mut [u32],
    bank: &[u32],
    agents: &[AgentParams],
) {
    let n = p.n_envs as usize;
    let epa = p.envs_per_agent as usize;
    let mw = 2 * d.map_words() as usize;
    let w = width.lanes();
    let obs = Shared::new(super::view_mut::<f32>(obs));
    let transitions = Shared::new(super::view_mut::<Transition>(transitions));
    let ctx = Ctx {
        d,
        p: &p,
        agents,
        range,
        policy,
        obs: &obs,
        transitions: &transitions,
        bank,
    };
    // Chunks of W envs that never straddle two agents (each has its own
    // parameters), cut in env order so each owns disjoint buffer slices.
    let mut chunks = Vec::with_capacity(n.div_ceil(w) + n.div_ceil(epa.max(1)));
    let (mut states, mut maps, mut stats) =
        (&mut states[..n], &mut maps[..n * mw], &mut stats[..n]);
    let mut env0 = 0;
    while env0 < n {
        let agent_end = (env0 / epa + 1) * epa;
        let len = w.min(agent_end.min(n) - env0);
        let (s, rest_s) = std::mem::take(&mut states).split_at_mut(len);
        let (m, rest_m) = std::mem::take(&mut maps).split_at_mut(len * mw);
        let (st, rest_st) = std::mem::take(&mut stats).split_at_mut(len);
        let l = last.take().map(|l| {
            let (a, b) = l.split_at_mut(len);
            last = Some(b);
            a
        });
        (states, maps, stats) = (rest_s, rest_m, rest_st);
        chunks.push(Chunk {
            env0: env0 as u32,
            states: s,
            maps: m,
            stats: st,
            last: l,
        });
        env0 += len;
    }
    chunks
        .into_par_iter()
        .for_each(|chunk| width::run(width, RunChunk { ctx: &ctx, chunk }));
}

struct RunChunk<'a, 'b> {
    ctx: &'b Ctx<'a>,
    chunk: Chunk<'b>,
}

impl LaneFn for RunChunk<'_, '_> {
    type Out = ();
    #[inline(always)]
    fn call<const W: usize>(self) {
        chunk_main::<W>(self.ctx, self.chunk)
    }
}

/// The env state in lanes; lanes past the chunk's envs repeat its last env
/// and are never stored.
struct Lanes<const W: usize> {
    x: [i32; W],
    y: [i32; W],
    tx: [i32; W],
    ty: [i32; W],
    episode: [u32; W],
    step: [u32; W],
    targets: [u32; W],
    collisions: [u32; W],
    ret: [f32; W],
    px: [i32; W],
    py: [i32; W],
    heading: [u32; W],
    target_age: [u32; W],
}

impl<const W: usize> Lanes<W> {
    #[inline(always)]
    fn load(states: &[EnvState]) -> Self {
        let s = |l: usize| &states[l.min(states.len() - 1)];
        Lanes {
            x: std::array::from_fn(|l| s(l).x),
            y: std::array::from_fn(|l| s(l).y),
            tx: std::array::from_fn(|l| s(l).tx),
            ty: std::array::from_fn(|l| s(l).ty),
            episode: std::array::from_fn(|l| s(l).episode),
            step: std::array::from_fn(|l| s(l).step),
            targets: std::array::from_fn(|l| s(l).targets),
            collisions: std::array::from_fn(|l| s(l).collisions),
            ret: std::array::from_fn(|l| s(l).ret),
            px: std::array::from_fn(|l| s(l).px),
            py: std::array::from_fn(|l| s(l).py),
            heading: std::array::from_fn(|l| s(l).heading),
            target_age: std::array::from_fn(|l| s(l).target_age),
        }
    }

    /// Lane `l` into `s` (its `counted` is not in lanes: the hot path never
    /// changes it).
    #[inline(always)]
    fn store(&self, l: usize, s: &mut EnvState) {
        s.x = self.x[l];
        s.y = self.y[l];
        s.tx = self.tx[l];
        s.ty = self.ty[l];
        s.episode = self.episode[l];
        s.step = self.step[l];
        s.targets = self.targets[l];
        s.collisions = self.collisions[l];
        s.ret = self.ret[l];
        s.px = self.px[l];
        s.py = self.py[l];
        s.heading = self.heading[l];
        s.target_age = self.target_age[l];
    }

    #[inline(always)]
    fn reload(&mut self, l: usize, s: &EnvState) {
        self.x[l] = s.x;
        self.y[l] = s.y;
        self.tx[l] = s.tx;
        self.ty[l] = s.ty;
        self.episode[l] = s.episode;
        self.step[l] = s.step;
        self.targets[l] = s.targets;
        self.collisions[l] = s.collisions;
        self.ret[l] = s.ret;
        self.px[l] = s.px;
        self.py[l] = s.py;
        self.heading[l] = s.heading;
        self.target_age[l] = s.target_age;
    }
}

/// The chunk's free maps, lane l's at `l * stride`.
struct LocalMaps {
    words: [u32; LOCAL],
    stride: usize,
    map_words: usize,
    row_words: i32,
    map_w: i32,
    map_h: i32,
}

impl LocalMaps {
    /// Copies lane `l`'s free map (the first half of its `[2][MAP_WORDS]`).
    #[inline(always)]
    fn copy(&mut self, l: usize, map: &[u32]) {
        let at = l * self.stride;
        self.words[at..at + self.map_words].copy_from_slice(&map[..self.map_words]);
    }

    /// `Env::cell_free` in lanes.
    #[inline(always)]
    fn cell_free<const W: usize>(&self, x: [i32; W], y: [i32; W]) -> [bool; W] {
        let mut out = [false; W];
        for l in 0..W {
            let (xl, yl) = (x[l], y[l]);
            let inside = (xl >= 0) & (yl >= 0) & (xl < self.map_w) & (yl < self.map_h);
            let at = l * self.stride + (yl * self.row_words + (xl >> 5)) as usize;
            let word = self.words[if inside { at } else { 0 } & (LOCAL - 1)];
            out[l] = inside & ((word >> (xl as u32 & 31)) & 1 == 1);
        }
        out
    }
}

/// The first lane `k` in `1..=steps` whose march is blocked (`steps` if none),
/// as the twin's early-exit loop finds it.
#[inline(always)]
fn march<const W: usize>(
    maps: &LocalMaps,
    steps: u32,
    origin: ([i32; W], [i32; W]),
    dir: ([i32; W], [i32; W]),
) -> [u32; W] {
    let mut hit = [steps; W];
    let mut blocked = [false; W];
    for k in 1..=steps {
        let px: [i32; W] = std::array::from_fn(|l| origin.0[l] + k as i32 * dir.0[l]);
        let py: [i32; W] = std::array::from_fn(|l| origin.1[l] + k as i32 * dir.1[l]);
        let free = maps.cell_free(px.map(|v| v >> 16), py.map(|v| v >> 16));
        for l in 0..W {
            let now = !free[l] & !blocked[l];
            hit[l] = if now { k } else { hit[l] };
            blocked[l] |= !free[l];
        }
    }
    hit
}

/// `Env::observe` in lanes: `obs[k][lane]`.
#[inline(always)]
fn observe<const W: usize>(
    d: &ShaderDims,
    p: &EnvParams,
    maps: &LocalMaps,
    s: &Lanes<W>,
    obs: &mut [[f32; W]; MAX_OBS],
) {
    observe_sensed(d, p, maps, s, obs);
    if d.target_flag() {
        hide_target(d, s, obs);
    }
}

/// `hide_target` in lanes.
#[inline(always)]
fn hide_target<const W: usize>(d: &ShaderDims, s: &Lanes<W>, obs: &mut [[f32; W]; MAX_OBS]) {
    let at = if d.turtlebot { 0 } else { 2 };
    let flag = d.obs_dim() as usize - 1;
    for l in 0..W {
        let shown = s.target_age[l] < d.target_shown;
        if !shown {
            obs[at][l] = -1.0;
            obs[at + 1][l] = -1.0;
        }
        obs[flag][l] = if shown { 1.0 } else { 0.0 };
    }
}

/// `observe_turtlebot` or `observe_grid` in lanes.
#[inline(always)]
fn observe_sensed<const W: usize>(
    d: &ShaderDims,
    p: &EnvParams,
    maps: &LocalMaps,
    s: &Lanes<W>,
    obs: &mut [[f32; W]; MAX_OBS],
) {
    if d.turtlebot {
        for l in 0..W {
            obs[0][l] = (s.tx[l] * 65536 + 32768 - s.px[l]) as f32 * p.inv_wfx;
            obs[1][l] = (s.ty[l] * 65536 + 32768 - s.py[l]) as f32 * p.inv_hfx;
            let dir = direction(s.heading[l]);
            obs[2][l] = dir.0 as f32 * (1.0 / 65536.0);
            obs[3][l] = dir.1 as f32 * (1.0 / 65536.0);
        }
        for r in 0..d.rays {
            let mut half = ([0i32; W], [0i32; W]);
            for l in 0..W {
                let dir = direction(s.heading[l] + r * HEADINGS / d.rays);
                half.0[l] = dir.0 / 2;
                half.1[l] = dir.1 / 2;
            }
            let hit = march(maps, p.ray_steps, (s.px, s.py), half);
            for l in 0..W {
                obs[4 + r as usize][l] = hit[l] as f32 * p.inv_ray;
            }
        }
        return;
    }
    for l in 0..W {
        obs[0][l] = s.x[l] as f32 * p.inv_w1;
        obs[1][l] = s.y[l] as f32 * p.inv_h1;
        obs[2][l] = s.tx[l] as f32 * p.inv_w1;
        obs[3][l] = s.ty[l] as f32 * p.inv_h1;
    }
    let cx = s.x.map(|x| x * 65536 + 32768);
    let cy = s.y.map(|y| y * 65536 + 32768);
    for r in 0..d.rays as usize {
        let dir = p.ray_dir[r];
        let hit = march(maps, p.ray_steps, (cx, cy), ([dir[0]; W], [dir[1]; W]));
        for l in 0..W {
            obs[4 + r][l] = hit[l] as f32 * p.inv_ray;
        }
    }
}

/// `sample_action` (or `greedy_action`) in lanes.
#[inline(always)]
fn choose<const W: usize>(logp: &[[f32; W]; 4], na: usize, u: [f32; W], greedy: bool) -> [u32; W] {
    let mut action = [0u32; W];
    if greedy {
        for j in 1..na {
            for l in 0..W {
                if logp[j][l] > logp[action[l] as usize][l] {
                    action[l] = j as u32;
                }
            }
        }
        return action;
    }
    action = [na as u32 - 1; W];
    let mut cdf = [0.0f32; W];
    let mut found = [false; W];
    for (j, z) in logp[..na - 1].iter().enumerate() {
        for l in 0..W {
            let c = cdf[l] + exp(z[l]);
            cdf[l] = if found[l] { cdf[l] } else { c };
            let now = !found[l] & (u[l] < cdf[l]);
            action[l] = if now { j as u32 } else { action[l] };
            found[l] |= now;
        }
    }
    action
}

/// What a step in lanes leaves for the scalar rare events.
struct Stepped<const W: usize> {
    reward: [f32; W],
    reached: [bool; W],
    truncated: [bool; W],
}

/// `Env::env_step` in lanes, up to `finish_step`'s reward and counters; the
/// caller draws the next target of the lanes that reached theirs. A twin:
/// it follows `shaders/shared/env.wgsl`'s `env_step` statement for statement,
/// W envs at a time, so its length is the kernel's.
#[inline(always)]
fn env_step<const W: usize>(
    d: &ShaderDims,
    p: &EnvParams,
    a: &AgentParams,
    seeds: (u32, [u32; W]),
    maps: &LocalMaps,
    s: &mut Lanes<W>,
    action: [u32; W],
) -> Stepped<W> {
    let mut moved = [false; W];
    let mut reached = [false; W];
    let mut d_before = [0.0f32; W];
    let mut d_after = [0.0f32; W];
    if d.turtlebot {
        let mut h = [0u32; W];
        let mut p1 = ([0i32; W], [0i32; W]);
        for l in 0..W {
            h[l] = if action[l] == 0 {
                s.heading[l] + p.turn_units
            } else {
                s.heading[l] + HEADINGS - p.turn_units % HEADINGS
            } % HEADINGS;
            let dir = direction(h[l]);
            p1.0[l] = s.px[l] + ((dir.0 * p.speed_q) >> 12);
            p1.1[l] = s.py[l] + ((dir.1 * p.speed_q) >> 12);
        }
        let c0 = (s.px.map(|v| v >> 16), s.py.map(|v| v >> 16));
        let c1 = (p1.0.map(|v| v >> 16), p1.1.map(|v| v >> 16));
        let f11 = maps.cell_free(c1.0, c1.1);
        let f10 = maps.cell_free(c1.0, c0.1);
        let f01 = maps.cell_free(c0.0, c1.1);
        for l in 0..W {
            moved[l] = f11[l] & f10[l] & f01[l];
            let u = rng_u32(seeds.0, seeds.1[l], s.episode[l], s.step[l], DRAW_TURN);
            d_before[l] =
                (distance2_fx(s.px[l], s.py[l], s.tx[l], s.ty[l]) as f32).sqrt() * (1.0 / 256.0);
            if moved[l] {
                s.px[l] = p1.0[l];
                s.py[l] = p1.1[l];
                s.heading[l] = h[l];
            } else {
                s.heading[l] = u % HEADINGS;
            }
            s.x[l] = s.px[l] >> 16;
            s.y[l] = s.py[l] >> 16;
            let r2 = distance2_fx(s.px[l], s.py[l], s.tx[l], s.ty[l]);
            d_after[l] = (r2 as f32).sqrt() * (1.0 / 256.0);
            reached[l] = r2 <= p.goal_r2;
        }
    } else {
        let mut nx = [0i32; W];
        let mut ny = [0i32; W];
        for l in 0..W {
            let act = action[l];
            let dx = if act >= 2 {
                if act == 3 {
                    1
                } else {
                    -1
                }
            } else {
                0
            };
            let dy = if act < 2 {
                if act == 0 {
                    1
                } else {
                    -1
                }
            } else {
                0
            };
            nx[l] = s.x[l] + dx;
            ny[l] = s.y[l] + dy;
        }
        let free = maps.cell_free(nx, ny);
        for l in 0..W {
            let (x0, y0) = (s.x[l], s.y[l]);
            moved[l] = free[l];
            if moved[l] {
                s.x[l] = nx[l];
                s.y[l] = ny[l];
            }
            reached[l] = (s.x[l] == s.tx[l]) & (s.y[l] == s.ty[l]);
            d_before[l] = distance(x0, y0, s.tx[l], s.ty[l]);
            d_after[l] = distance(s.x[l], s.y[l], s.tx[l], s.ty[l]);
        }
    }
    // finish_step, but for the target draw.
    let mut out = Stepped {
        reward: [0.0; W],
        reached,
        truncated: [false; W],
    };
    for l in 0..W {
        let mut reward = a.progress * (d_before[l] - d_after[l]) - a.step_cost;
        reward -= if moved[l] { 0.0 } else { a.collision };
        reward += if reached[l] { a.goal } else { 0.0 };
        s.ret[l] += reward;
        s.targets[l] += reached[l] as u32;
        s.collisions[l] += !moved[l] as u32;
        s.step[l] += 1;
        if d.target_flag() {
            s.target_age[l] += 1;
        }
        out.reward[l] = reward;
        out.truncated[l] = s.step[l] >= p.max_steps;
    }
    out
}

/// The scalar twin of one env, for the rare events.
fn twin<'a>(c: &'a Ctx, env: u32, map: &'a mut [u32]) -> Env<'a> {
    Env {
        p: c.p,
        agents: c.agents,
        d: c.d,
        env,
        map,
        bank: c.bank,
    }
}

/// `shaders/rollout.wgsl`'s `main` over W envs at a time: a twin that
/// follows the kernel's step loop (observe, act, step, record, bootstrap)
/// in the same order, so its length is the kernel's.
#[inline(always)]
fn chunk_main<const W: usize>(c: &Ctx, ch: Chunk) {
    let (d, p, range) = (c.d, c.p, &c.range);
    let len = ch.states.len();
    let Chunk {
        env0,
        states,
        maps,
        stats,
        last,
    } = ch;
    let agent = env0 / p.envs_per_agent;
    let a = &c.agents[agent as usize];
    // The run-wide env index keys the random streams, as `Env::env_rand` does
    // (env_offset is a shard's first env).
    let local: [u32; W] = std::array::from_fn(|l| {
        env0 + l.min(len - 1) as u32 - agent * p.envs_per_agent + p.env_offset
    });
    let seeds = (a.seed, local);
    let actor = (agent * d.agent_params()) as usize;
    let critic = actor + d.actor_params() as usize;
    let (od, na, n) = (
        d.obs_dim() as usize,
        d.n_actions as usize,
        p.n_envs as usize,
    );
    let mw = 2 * d.map_words() as usize;
    let mut lm = LocalMaps {
        words: [0; LOCAL],
        stride: (d.map_words() as usize).next_power_of_two(),
        map_words: d.map_words() as usize,
        row_words: d.row_words() as i32,
        map_w: d.map_w as i32,
        map_h: d.map_h as i32,
    };
    for l in 0..W {
        let e = l.min(len - 1);
        lm.copy(l, &maps[e * mw..(e + 1) * mw]);
    }
    let mut s = Lanes::<W>::load(states);
    if range.t_begin == 0 {
        stats.fill(EpisodeStats::default());
    }
    let mut obs = [[0.0f32; W]; MAX_OBS];
    let mut trunk = Trunk::<W>::new();
    let mut logp = [[0.0f32; W]; 4];
    let mut row = [0.0f32; 16 * MAX_OBS];
    let mut trans = [Transition::default(); 16];
    // env_step's obs_after: each slot holds the observation after its step
    // (after the auto-reset), instead of before it; the rollout ignores it.
    let after = matches!(c.policy, Policy::Given(_)) && range.obs_after == 1;
    let write_obs = |obs: &[[f32; W]; MAX_OBS], row: &mut [f32; 16 * MAX_OBS], i0: usize| {
        for l in 0..len {
            for k in 0..od {
                row[l * od + k] = obs[k][l];
            }
        }
        c.obs.write(i0 * od, &row[..len * od]);
    };
    for t in range.t_begin as usize..range.t_end as usize {
        let i0 = t * n + env0 as usize;
        if !after {
            observe(d, p, &lm, &s, &mut obs);
            write_obs(&obs, &mut row, i0);
        }
        let mut value = [0.0f32; W];
        let action = match c.policy {
            Policy::Params(params) => {
                trunk.forward(d, params, actor, &obs);
                trunk.actor_logp(d, params, actor, &mut logp);
                let u: [f32; W] = std::array::from_fn(|l| {
                    unit_f32(rng_u32(
                        seeds.0,
                        seeds.1[l],
                        s.episode[l],
                        s.step[l],
                        DRAW_ACTION,
                    ))
                });
                let action = choose(&logp, na, u, range.greedy == 1);
                trunk.forward(d, params, critic, &obs);
                value = trunk.critic(d, params, critic);
                action
            }
            Policy::Given(actions) => std::array::from_fn(|l| actions[i0 + l.min(len - 1)]),
        };
        let r = env_step(d, p, a, seeds, &lm, &mut s, action);
        for l in 0..len {
            if r.reached[l] {
                let st = &mut states[l];
                s.store(l, st);
                twin(c, env0 + l as u32, &mut maps[l * mw..(l + 1) * mw]).draw_target(st, st.step);
                s.reload(l, st);
            }
            let mut flags = 0;
            let mut boot_value = 0.0;
            if r.truncated[l] {
                flags = FLAG_TRUNCATED;
                let st = &mut states[l];
                s.store(l, st);
                let map = &mut maps[l * mw..(l + 1) * mw];
                let mut e = twin(c, env0 + l as u32, map);
                if let Policy::Params(params) = c.policy {
                    let mut o = [0.0f32; MAX_OBS];
                    e.observe(st, &mut o);
                    boot_value = critic_value(d, params, critic, &o);
                }
                e.env_finish_episode(st, &mut stats[l]);
                s.reload(l, st);
                lm.copy(l, map);
            }
            let (logp_a, value) = match c.policy {
                Policy::Params(_) => (logp[action[l] as usize][l], value[l]),
                Policy::Given(_) => (0.0, 0.0),
            };
            trans[l] = Transition {
                action: action[l],
                logp: logp_a,
                value,
                reward: r.reward[l],
                flags,
                boot_value,
            };
        }
        c.transitions.write(i0, &trans[..len]);
        if after {
            observe(d, p, &lm, &s, &mut obs);
            write_obs(&obs, &mut row, i0);
        }
    }
    let steps = range.t_end.saturating_sub(range.t_begin);
    for st in stats.iter_mut() {
        st.steps = st.steps.wrapping_add(steps);
    }
    if let (Some(last), Policy::Params(params), true) =
        (last, c.policy, range.t_end == p.rollout_len)
    {
        observe(d, p, &lm, &s, &mut obs);
        trunk.forward(d, params, critic, &obs);
        let v = trunk.critic(d, params, critic);
        last.copy_from_slice(&v[..len]);
    }
    for (l, st) in states.iter_mut().enumerate() {
        s.store(l, st);
    }
}
