//! The constants the kernels and the host share, defined here and nowhere
//! else: the WGSL prelude ([`crate::engine::shaders::ShaderDims::prelude`]) emits
//! every one of them as a `const NAME: u32`, so no shader defines its own
//! copy (tests/shaders.rs keeps it that way) and the CPU twins, the config
//! and the trainer import them from here.

/// Defines each constant and lists them all in [`WGSL`], so a constant added
/// here reaches the shaders without a second list to keep in step.
macro_rules! shared_consts {
    ($($(#[$doc:meta])* $name:ident: $ty:ty = $value:expr;)*) => {
        $(
            $(#[$doc])*
            pub const $name: $ty = $value;
            // WGSL declares them all as u32.
            const _: () = assert!($name as u64 <= u32::MAX as u64);
        )*

        /// Every constant of this module by name, as the WGSL prelude emits it.
        pub const WGSL: &[(&str, u32)] = &[$((stringify!($name), $name as u32)),*];
    };
}

shared_consts! {
    // `Transition::flags` bits.
    /// The step ended the episode in a terminal state: GAE does not bootstrap.
    FLAG_TERMINATED: u32 = 1;
    /// The step hit `max_steps`: GAE bootstraps from `boot_value`.
    FLAG_TRUNCATED: u32 = 2;

    // `GradParams::loss` values.
    /// The paper's loss: `-mean(logp A)` plus `mean((R - V)^2)`, minus
    /// `ent_coef` times the mean entropy.
    LOSS_A2C: u32 = 0;
    /// The clipped surrogate with value and entropy terms.
    LOSS_PPO: u32 = 1;

    // Slots of the loss statistics that follow the gradient in a partial row.
    /// Actor loss.
    STAT_ACTOR_LOSS: usize = 0;
    /// Critic loss.
    STAT_CRITIC_LOSS: usize = 1;
    /// Policy entropy.
    STAT_ENTROPY: usize = 2;
    /// Approximate KL divergence from the rollout's policy.
    STAT_APPROX_KL: usize = 3;
    /// Fraction of samples whose ratio was clipped.
    STAT_CLIP_FRAC: usize = 4;
    /// Loss statistics per row, after the agent's gradient.
    N_STATS: usize = 5;

    // `EnvParams::generator` values.
    /// No obstacles.
    GEN_OPEN: u32 = 0;
    /// Each cell blocked with probability `density`.
    GEN_RANDOM: u32 = 1;
    /// Four rooms, one doorway per wall.
    GEN_ROOMS: u32 = 2;
    /// A random depth-first maze.
    GEN_MAZE: u32 = 3;
    /// Maps drawn from a map file's bank.
    GEN_FILE: u32 = 4;
    /// Maps drawn without a reachable target before the generator gives an open map.
    MAX_MAP_ATTEMPTS: u32 = 16;
    /// With `env.min_reachable` > 0: maps drawn at most (kept only with a
    /// target and the start region) before the generator gives an open map,
    /// the bound that keeps a reset within the loop budget
    /// ([`crate::engine::shaders::ShaderDims::reset_iterations`]).
    REACH_ATTEMPTS: u32 = 8;

    // Draw numbers of the env random stream: the high byte names what a draw is for.
    /// The map generator's draws.
    DRAW_MAP: u32 = 0x0100_0000;
    /// The target's cell.
    DRAW_TARGET: u32 = 0x0200_0000;
    /// The sampled action.
    DRAW_ACTION: u32 = 0x0300_0000;
    /// The first episode's random step offset.
    DRAW_OFFSET: u32 = 0x0400_0000;
    /// turtlebot: the random turn after a collision.
    DRAW_TURN: u32 = 0x0500_0000;

    /// turtlebot headings are whole 1/3600 turns, so turns of 30 degrees are exact.
    HEADINGS: u32 = 3600;

    // Invocations per workgroup (each kernel's `@workgroup_size`).
    /// The kernels with one invocation per env: env_reset, env_step, rollout, gae_loop.
    ENV_THREADS: u32 = 64;
    /// grad: also the samples a workgroup takes and sums into one partial row (`GRAD_BLOCK`).
    GRAD_THREADS: u32 = 64;
    /// grad_reduce: one workgroup per agent and row entry.
    REDUCE_THREADS: usize = 64;
    /// gae_scan: one workgroup per env, a chunk of steps per invocation.
    SCAN_THREADS: usize = 256;
    /// adv_stats: one workgroup per agent and minibatch.
    ADV_STATS_THREADS: usize = 256;
    /// ev_partials.
    EV_THREADS: usize = 256;
    /// ev_partials: workgroups per agent, so `[K][EV_GROUPS]` partial sums.
    EV_GROUPS: usize = 64;
}
