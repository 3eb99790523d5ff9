// Host<->GPU structs. Each is paired with a #[repr(C)] bytemuck::Pod twin in
// src/engine/layout.rs; tests/shaders.rs checks sizes and offsets against naga.

// Host twin: layout::EnvParams
struct EnvParams {
    n_envs: u32,
    envs_per_agent: u32,
    rollout_len: u32,
    generator: u32,
    max_steps: u32,
    density: f32,
    inv_w1: f32,
    inv_h1: f32,
    inv_ray: f32,
    ray_steps: u32,
    // turtlebot: the turn per action in 1/3600 turns, the step length in
    // 1/4096 cells, goal_radius^2 in (1/256 cell)^2, 1 / (65536 W) and 1 / (65536 H).
    turn_units: u32,
    speed_q: i32,
    goal_r2: i32,
    inv_wfx: f32,
    inv_hfx: f32,
    // map = "file": maps in the map bank.
    file_maps: u32,
    // env.min_reachable in 1/65536: the smallest start region, as a fraction of the free cells.
    min_reach: u32,
    // Index of this engine's first env in the whole run (a shard of an MPI
    // rank): env random streams are keyed by the run-wide index.
    env_offset: u32,
    _pad2: u32,
    _pad3: u32,
    // (dx, dy, 0, 0): direction of each ray as 16.16 fixed point, scaled to a half-cell step.
    ray_dir: array<vec4<i32>, 16>,
}

// Host twin: layout::AgentParams. What one agent of a population has of its
// own; the env and GAE kernels index it by env / envs_per_agent.
struct AgentParams {
    // Seed of the agent's env random stream.
    seed: u32,
    gamma: f32,
    lambda: f32,
    clip_coef: f32,
    vf_coef: f32,
    ent_coef: f32,
    // Reward coefficients.
    progress: f32,
    step_cost: f32,
    collision: f32,
    goal: f32,
    _pad0: u32,
    _pad1: u32,
}

// Host twin: layout::EnvState
struct EnvState {
    x: i32,
    y: i32,
    tx: i32,
    ty: i32,
    episode: u32,
    step: u32,
    counted: u32,
    targets: u32,
    collisions: u32,
    ret: f32,
    // turtlebot: position in 16.16 fixed-point cells (x, y above are its cell) and heading in 1/3600 turns.
    px: i32,
    py: i32,
    heading: u32,
    // Steps since the target was drawn, counted only when TARGET_SHOWN > 0
    // (else 0): the observation shows the target while it is below TARGET_SHOWN.
    target_age: u32,
}

// Host twin: layout::EpisodeStats
struct EpisodeStats {
    episodes: u32,
    targets: u32,
    collisions: u32,
    ret: f32,
    // Steps this env ran in the rollout: the host checks it equals T.
    steps: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// Host twin: layout::StepRange. The steps [t_begin, t_end) of one rollout
// dispatch: a rollout runs as several short dispatches because some drivers
// (Mesa's llvmpipe) cut a shader off after 65535 loop iterations in all.
struct StepRange {
    t_begin: u32,
    t_end: u32,
    // 1: take the most likely action instead of sampling (evaluation).
    greedy: u32,
    // env_step only. 0: each step's observation slot holds the observation
    // before the step (what a rollout stores); 1: the one after it (what a
    // vector env returns), saving an observing pass.
    obs_after: u32,
}

// Host twin: layout::ActParams. One batch of act.wgsl (batched inference).
struct ActParams {
    n_obs: u32,
    // 1: the most likely action instead of one drawn at the batch's uniforms.
    greedy: u32,
    _pad0: u32,
    _pad1: u32,
}

// Host twin: layout::GruParams. The steps [t_begin, t_end) of N sequences in
// one dispatch of gru_forward or gru_backward: a sequence runs as several
// dispatches, sized by the host, for llvmpipe's loop limit (see StepRange).
struct GruParams {
    n_envs: u32,
    t_begin: u32,
    t_end: u32,
    _pad0: u32,
}

// Host twin: layout::Transition
struct Transition {
    action: u32,
    logp: f32,
    value: f32,
    reward: f32,
    flags: u32,
    boot_value: f32,
}

// Host twin: layout::GaeParams
struct GaeParams {
    n_envs: u32,
    rollout_len: u32,
    // Agent env / envs_per_agent gives gamma and lambda.
    envs_per_agent: u32,
    bootstrap_truncation: u32,
}

// Host twin: layout::GradParams
struct GradParams {
    // Agents in this dispatch; each has n_blocks workgroups of its own.
    agents: u32,
    mb_start: u32,
    mb_size: u32,
    mb_index: u32,
    n_blocks: u32,
    loss: u32,
    norm_adv: u32,
    clip_vloss: u32,
    inv_mb: f32,
    // Samples per agent and epoch: agent k's order is the bijection of
    // [0, batch) keyed by shuffle_keys[k] (shared/shuffle.wgsl).
    batch: u32,
    // Minibatches per epoch: agent k's are adv_norm[k * minibatches ..].
    minibatches: u32,
    // Envs of the [T][N] buffers and of each agent's block of them: agent k's
    // batch index i is sample agent_sample(k, i, n_envs, envs_per_agent).
    n_envs: u32,
    envs_per_agent: u32,
    _pad0: u32,
    _pad1: u32,
}

// The sample of agent `agent` at its own batch index `i` (t * envs_per_agent + e)
// in a [T][N] buffer whose envs sit in per-agent blocks: t * N + agent * envs_per_agent + e.
fn agent_sample(agent: u32, i: u32, n_envs: u32, envs_per_agent: u32) -> u32 {
    let t = i / envs_per_agent;
    return t * n_envs + agent * envs_per_agent + (i - t * envs_per_agent);
}

// Dispatches wider than 65535 workgroups are split over y; this gives the linear workgroup index.
fn linear_workgroup(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + wid.y * nwg.x;
}
