//! Host twins of the WGSL structs in `shaders/shared/types.wgsl`. Field for
//! field the same; `tests/layout.rs` checks sizes and offsets against naga.

use bytemuck::{Pod, Zeroable};

/// WGSL twin: `EnvParams` (shaders/shared/types.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct EnvParams {
    pub n_envs: u32,
    pub envs_per_agent: u32,
    pub rollout_len: u32,
    pub generator: u32,
    pub max_steps: u32,
    pub density: f32,
    pub inv_w1: f32,
    pub inv_h1: f32,
    pub inv_ray: f32,
    pub ray_steps: u32,
    pub turn_units: u32,
    pub speed_q: i32,
    pub goal_r2: i32,
    pub inv_wfx: f32,
    pub inv_hfx: f32,
    /// map = "file": maps in the map bank.
    pub file_maps: u32,
    /// `env.min_reachable` in 1/65536 ([`crate::config::EnvConfig::min_reach_units`]).
    pub min_reach: u32,
    /// Index of this engine's first env in the whole run (a shard's first
    /// env): env random streams are keyed by the run-wide index.
    pub env_offset: u32,
    pub _pad2: u32,
    pub _pad3: u32,
    pub ray_dir: [[i32; 4]; 16],
}

/// WGSL twin: `AgentParams`: the settings one agent of a population may have
/// of its own (a sweep varies them), indexed by `env / envs_per_agent` in the
/// env and GAE kernels and by the minibatch block in the gradient.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct AgentParams {
    /// Seed of the agent's env random stream (maps, targets, actions).
    pub seed: u32,
    pub gamma: f32,
    pub lambda: f32,
    pub clip_coef: f32,
    pub vf_coef: f32,
    pub ent_coef: f32,
    /// Reward coefficients.
    pub progress: f32,
    pub step_cost: f32,
    pub collision: f32,
    pub goal: f32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// WGSL twin: `EnvState`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct EnvState {
    pub x: i32,
    pub y: i32,
    pub tx: i32,
    pub ty: i32,
    pub episode: u32,
    pub step: u32,
    pub counted: u32,
    pub targets: u32,
    pub collisions: u32,
    pub ret: f32,
    /// turtlebot: position in 16.16 fixed-point cells (x, y are its cell).
    pub px: i32,
    pub py: i32,
    /// turtlebot: heading in 1/3600 turns, counter-clockwise from +x.
    pub heading: u32,
    /// Steps taken since the target was drawn, counted only when
    /// `env.target_shown` is k steps (else always 0, as the struct's old
    /// padding was): the observation shows the target while it is below k.
    pub target_age: u32,
}

/// WGSL twin: `EpisodeStats`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct EpisodeStats {
    pub episodes: u32,
    pub targets: u32,
    pub collisions: u32,
    pub ret: f32,
    pub steps: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// WGSL twin: `StepRange`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct StepRange {
    pub t_begin: u32,
    pub t_end: u32,
    /// 1: take the most likely action instead of sampling (evaluation).
    pub greedy: u32,
    /// `env_step` only. 0: each step's observation slot holds the
    /// observation *before* the step (what a rollout stores); 1: the one
    /// *after* it (what a vector env returns), saving an observing pass.
    pub obs_after: u32,
}

/// WGSL twin: `ActParams`: one batch of `act.wgsl` (batched inference).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct ActParams {
    /// Observations in the batch.
    pub n_obs: u32,
    /// 1: the most likely action instead of one drawn at the batch's uniforms.
    pub greedy: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// WGSL twin: `GruParams`: one dispatch of `gru_forward.wgsl` or
/// `gru_backward.wgsl`, the steps `t_begin..t_end` of N sequences.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GruParams {
    /// Envs (sequences) of the `[T][N]` buffers.
    pub n_envs: u32,
    pub t_begin: u32,
    pub t_end: u32,
    pub _pad0: u32,
}

/// WGSL twin: `Transition`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct Transition {
    pub action: u32,
    pub logp: f32,
    pub value: f32,
    pub reward: f32,
    pub flags: u32,
    pub boot_value: f32,
}

/// WGSL twin: `GaeParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GaeParams {
    pub n_envs: u32,
    pub rollout_len: u32,
    /// Envs per agent: agent `env / envs_per_agent` gives gamma and lambda.
    pub envs_per_agent: u32,
    pub bootstrap_truncation: u32,
}

/// WGSL twin: `GradParams`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
pub struct GradParams {
    /// Agents in this dispatch; each has `n_blocks` workgroups of its own.
    pub agents: u32,
    pub mb_start: u32,
    pub mb_size: u32,
    pub mb_index: u32,
    pub n_blocks: u32,
    pub loss: u32,
    pub norm_adv: u32,
    pub clip_vloss: u32,
    pub inv_mb: f32,
    /// Samples per agent and epoch: agent k's order is the bijection of
    /// `[0, batch)` keyed by `shuffle_keys[k]` (`cpu::shuffle::Shuffle`).
    pub batch: u32,
    /// Minibatches per epoch: agent k's are `adv_norm[k * minibatches..]`.
    pub minibatches: u32,
    /// Envs of the `[T][N]` buffers and of each agent's block of them: agent
    /// k's batch index i is sample `agent_sample(k, i, n_envs, envs_per_agent)`.
    pub n_envs: u32,
    pub envs_per_agent: u32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// Twin of `agent_sample` (types.wgsl): the sample of `agent` at its own
/// batch index `i` (t * envs_per_agent + e) in a `[T][N]` buffer whose envs sit
/// in per-agent blocks.
pub fn agent_sample(agent: u32, i: u32, n_envs: u32, envs_per_agent: u32) -> u32 {
    let t = i / envs_per_agent;
    t * n_envs + agent * envs_per_agent + (i - t * envs_per_agent)
}
