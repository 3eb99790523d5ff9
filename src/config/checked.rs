//! [`Checked`]: a config that passed its one validation ([`Config::check`]),
//! read-only, with what validation derived and what the kernels and buffers
//! are built from. Only a [`Checked`] reaches an engine.

use crate::config::{Config, Dynamics, MapKind};
use crate::engine::consts::{
    EV_GROUPS, GEN_FILE, GEN_MAZE, GEN_OPEN, GEN_RANDOM, GEN_ROOMS, HEADINGS, N_STATS,
};
use crate::engine::layout::{AgentParams, EnvParams, GaeParams, GradParams, StepRange, Transition};
use crate::engine::shaders::ShaderDims;
use serde::Serialize;
use std::mem::size_of;

/// Batch and minibatch sizes, derived by validation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Sizes {
    /// Samples per update, N * T.
    pub batch: u32,
    /// Samples per minibatch.
    pub minibatch: u32,
    /// Minibatches per epoch.
    pub minibatches: u32,
}

/// A validated config. It derefs to the [`Config`] for reading; a changed
/// config is a new one (`checked.config().clone()`, edited, then
/// [`Config::check`] or [`Config::with_overrides`]), validated again.
#[derive(Clone, Debug)]
pub struct Checked {
    cfg: Config,
    /// This config's own sizes (a population's: all its envs').
    sizes: Sizes,
    /// A population's agents, each its own single-agent run; empty for a
    /// config that is its own one agent.
    agents: Vec<Checked>,
}

impl Checked {
    /// Only [`Config::check`] makes one.
    pub(super) fn new(cfg: Config, sizes: Sizes, agents: Vec<Checked>) -> Checked {
        Checked { cfg, sizes, agents }
    }

    /// An agent's seed, which the population derives after the agent's
    /// config was validated: validation reads no seed, so it still holds.
    pub(super) fn set_seed(&mut self, seed: u32) {
        self.cfg.train.seed = seed;
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    pub fn into_config(self) -> Config {
        self.cfg
    }

    /// Batch and minibatch sizes of this config (a population's: of all its
    /// envs; each agent's are [`Checked::agent_sizes`]).
    pub fn sizes(&self) -> Sizes {
        self.sizes
    }

    /// Each agent's own config: the single-agent run that agent k
    /// reproduces bit for bit ([`Config::check`] derives them). A config of
    /// one agent without sweeps is its own.
    pub fn agents(&self) -> &[Checked] {
        match self.agents.is_empty() {
            true => std::slice::from_ref(self),
            false => &self.agents,
        }
    }

    /// The sizes of one agent's run, which every agent shares.
    pub fn agent_sizes(&self) -> Sizes {
        self.agents()[0].sizes
    }

    /// Bytes of every buffer of a training run of this config, for `n_envs`
    /// envs on one engine in `blocks` agent blocks with minibatches of `sizes`.
    pub fn buffer_sizes(&self, n_envs: u32, blocks: u32, sizes: Sizes) -> BufferSizes {
        let dims = self.shader_dims();
        let (n, k) = (n_envs as u64, blocks as u64);
        let steps = self.cfg.train.rollout_len as u64 * n;
        let p = dims.agent_params() as u64;
        let row = p + N_STATS as u64;
        let n_blocks = sizes.minibatch.div_ceil(dims.grad_block()) as u64;
        let bytes = |count: u64, of: usize| count * of as u64;
        // The env set's sizes are the engine's, as every env set is made there.
        let env = crate::engine::env_buffers::EnvBytes::of(&dims, n_envs);
        BufferSizes {
            envp: bytes(1, size_of::<EnvParams>()),
            agents: bytes(k, size_of::<AgentParams>()),
            params: k * p * 4,
            env_state: env.env_state,
            maps: env.maps,
            ep_stats: env.ep_stats,
            obs: steps * dims.obs_dim() as u64 * 4,
            transitions: bytes(steps, size_of::<Transition>()),
            last_value: n * 4,
            gaep: bytes(1, size_of::<GaeParams>()),
            adv_ret: steps * 8,
            ev_out: k * EV_GROUPS as u64 * 16,
            shuffle_keys: k * 4,
            adv_norm: k * sizes.minibatches as u64 * 8,
            gradp: bytes(1, size_of::<GradParams>()),
            partials: k * n_blocks * row * 4,
            grad: k * row * 4,
            range: bytes(1, size_of::<StepRange>()),
        }
    }

    /// The sizes compiled into the kernels for this config.
    pub fn shader_dims(&self) -> ShaderDims {
        ShaderDims {
            rays: self.cfg.env.rays,
            h1: self.cfg.agent.hidden[0],
            h2: self.cfg.agent.hidden[1],
            n_actions: match self.cfg.env.dynamics {
                Dynamics::Grid => 4,
                Dynamics::Turtlebot => 2,
            },
            map_w: self.cfg.env.width,
            map_h: self.cfg.env.height,
            maze: self.cfg.env.map == MapKind::Maze,
            turtlebot: self.cfg.env.dynamics == Dynamics::Turtlebot,
            target_shown: self.cfg.env.target_shown.steps(),
            agents: self.cfg.population.agents,
        }
    }

    /// The env kernels' uniform for `n_envs` envs in blocks of `envs_per_agent`.
    pub fn env_params(&self, n_envs: u32, envs_per_agent: u32) -> EnvParams {
        let e = &self.cfg.env;
        let mut ray_dir = [[0i32; 4]; 16];
        for (r, d) in ray_dir.iter_mut().enumerate().take(e.rays as usize) {
            let theta = std::f64::consts::TAU * r as f64 / e.rays as f64;
            // A half-cell step in 16.16 fixed point.
            *d = [
                (theta.cos() * 32768.0).round() as i32,
                (theta.sin() * 32768.0).round() as i32,
                0,
                0,
            ];
        }
        EnvParams {
            n_envs,
            envs_per_agent,
            rollout_len: self.cfg.train.rollout_len,
            generator: match e.map {
                MapKind::Open => GEN_OPEN,
                MapKind::Random => GEN_RANDOM,
                MapKind::Rooms => GEN_ROOMS,
                MapKind::Maze => GEN_MAZE,
                MapKind::File => GEN_FILE,
            },
            max_steps: e.max_steps,
            density: e.density,
            inv_w1: 1.0 / (e.width - 1) as f32,
            inv_h1: 1.0 / (e.height - 1) as f32,
            inv_ray: 1.0 / (2 * e.ray_range) as f32,
            ray_steps: 2 * e.ray_range,
            turn_units: ((e.turn as f64 / std::f64::consts::TAU * HEADINGS as f64).round() as u32)
                .max(1),
            speed_q: (e.speed as f64 * 4096.0).round() as i32,
            goal_r2: (e.goal_radius as f64 * 256.0).powi(2).round() as i32,
            inv_wfx: (1.0 / (65536.0 * e.width as f64)) as f32,
            inv_hfx: (1.0 / (65536.0 * e.height as f64)) as f32,
            file_maps: 0,
            min_reach: e.min_reach_units(),
            env_offset: 0,
            _pad2: 0,
            _pad3: 0,
            ray_dir,
        }
    }

    /// The GAE kernels' uniform.
    pub fn gae_params(&self) -> GaeParams {
        GaeParams {
            n_envs: self.cfg.train.num_envs,
            rollout_len: self.cfg.train.rollout_len,
            envs_per_agent: self.cfg.train.num_envs / self.cfg.population.agents,
            bootstrap_truncation: self.cfg.env.bootstrap_truncation as u32,
        }
    }

    /// The values this config gives the kernels' per-agent settings.
    pub fn agent_params(&self) -> AgentParams {
        let (e, t) = (&self.cfg.env, &self.cfg.train);
        AgentParams {
            seed: t.seed,
            gamma: t.gamma,
            lambda: t.gae_lambda,
            clip_coef: t.clip_coef,
            vf_coef: t.vf_coef,
            ent_coef: t.ent_coef,
            progress: e.progress,
            step_cost: e.step_cost,
            collision: e.collision,
            goal: e.goal,
            _pad0: 0,
            _pad1: 0,
        }
    }
}

/// Bytes of each engine buffer of a training run ([`Checked::buffer_sizes`]):
/// the one place they are computed, for the trainer that creates them and
/// for the checks of what an engine can bind. Shapes: K agent blocks, N envs,
/// T steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BufferSizes {
    /// The env kernels' uniform.
    pub envp: u64,
    /// `[K]` AgentParams (uniform).
    pub agents: u64,
    /// `[K][agent_params]`
    pub params: u64,
    /// `[N]` env states.
    pub env_state: u64,
    /// `[N][2][map_words]`
    pub maps: u64,
    /// `[N]` episode statistics.
    pub ep_stats: u64,
    /// `[T][N][obs_dim]`
    pub obs: u64,
    /// `[T][N]`
    pub transitions: u64,
    /// `[N]`
    pub last_value: u64,
    /// The GAE kernels' uniform.
    pub gaep: u64,
    /// `[T][N]` (advantage, return)
    pub adv_ret: u64,
    /// `[K][EV_GROUPS]` explained-variance partial sums.
    pub ev_out: u64,
    /// `[K]`
    pub shuffle_keys: u64,
    /// `[K][minibatches]` (mean, 1/(std + eps))
    pub adv_norm: u64,
    /// The gradient kernels' uniform.
    pub gradp: u64,
    /// `[K][n_blocks][agent_params + N_STATS]`
    pub partials: u64,
    /// `[K][agent_params + N_STATS]`
    pub grad: u64,
    /// One rollout dispatch's StepRange uniform.
    pub range: u64,
}

impl std::ops::Deref for Checked {
    type Target = Config;
    fn deref(&self) -> &Config {
        &self.cfg
    }
}

/// Two checked configs are equal when their configs are: the rest derives from them.
impl PartialEq for Checked {
    fn eq(&self, other: &Checked) -> bool {
        self.cfg == other.cfg
    }
}

impl PartialEq<Config> for Checked {
    fn eq(&self, other: &Config) -> bool {
        &self.cfg == other
    }
}

impl Serialize for Checked {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.cfg.serialize(s)
    }
}
