//! One struct of buffers per kernel, fields named and ordered as the WGSL's
//! `@binding` declarations (tests/bindings.rs holds them to naga's parse of
//! each kernel). [`KernelCall::buffers`] is the one place a struct turns into
//! the positional list an engine binds. Shapes: K agents, N envs, T steps.

use super::buffer::BufferId;
use crate::engine::shaders::Kernel;

macro_rules! kernel_bindings {
    ($(#[$meta:meta])* $name:ident { $($(#[$fmeta:meta])* $field:ident,)+ }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: BufferId,)+
        }

        impl $name {
            /// The WGSL variable names, in `@binding` order.
            pub const NAMES: &'static [&'static str] = &[$(stringify!($field)),+];

            fn ids(&self) -> Vec<BufferId> {
                vec![$(self.$field),+]
            }
        }
    };
}

kernel_bindings! {
    /// `env_reset.wgsl`: starts every env.
    EnvResetBindings {
        /// `envp`: uniform `EnvParams`.
        envp,
        /// `env_state`: `[N]` `EnvState`, written.
        env_state,
        /// `maps`: `[N][2][map_words]` free and reachable cells, written.
        maps,
        /// `map_bank`: `[file_maps][map_words]` the map file's maps (one word when unused).
        map_bank,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents,
    }
}

kernel_bindings! {
    /// `env_step.wgsl`: the environment alone, with given actions.
    EnvStepBindings {
        /// `envp`: uniform `EnvParams`.
        envp,
        /// `env_state`: `[N]` `EnvState`, carried across dispatches.
        env_state,
        /// `maps`: `[N][2][map_words]` free and reachable cells.
        maps,
        /// `ep_stats`: `[N]` `EpisodeStats` of the episodes that ended.
        ep_stats,
        /// `actions`: `[T][N]` u32 actions to take.
        actions,
        /// `obs_buf`: `[T][N][obs_dim]` f32 observations, written.
        obs_buf,
        /// `transitions`: `[T][N]` `Transition`, written.
        transitions,
        /// `range`: uniform `StepRange`, the steps of this dispatch.
        range,
        /// `map_bank`: `[file_maps][map_words]` the map file's maps (one word when unused).
        map_bank,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents,
    }
}

kernel_bindings! {
    /// `rollout.wgsl`: the fused rollout.
    RolloutBindings {
        /// `envp`: uniform `EnvParams`.
        envp,
        /// `params`: `[K][agent_params]` f32, actor then critic of each agent.
        params,
        /// `env_state`: `[N]` `EnvState`, carried across updates.
        env_state,
        /// `maps`: `[N][2][map_words]` free and reachable cells.
        maps,
        /// `ep_stats`: `[N]` `EpisodeStats` of the episodes that ended.
        ep_stats,
        /// `obs_buf`: `[T][N][obs_dim]` f32 observations, written.
        obs_buf,
        /// `transitions`: `[T][N]` `Transition`, written.
        transitions,
        /// `last_value`: `[N]` f32 value after the last step, written.
        last_value,
        /// `range`: uniform `StepRange`, the steps of this dispatch.
        range,
        /// `map_bank`: `[file_maps][map_words]` the map file's maps (one word when unused).
        map_bank,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents,
    }
}

kernel_bindings! {
    /// `gae_loop.wgsl` and `gae_scan.wgsl`: GAE.
    GaeBindings {
        /// `gaep`: uniform `GaeParams`.
        gaep,
        /// `transitions`: `[T][N]` `Transition`.
        transitions,
        /// `last_value`: `[N]` f32 value after the last step.
        last_value,
        /// `adv_ret`: `[T][N]` (advantage, return), written.
        adv_ret,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents,
    }
}

kernel_bindings! {
    /// `ev_partials.wgsl`: the explained variance's partial sums.
    EvPartialsBindings {
        /// `gaep`: uniform `GaeParams`.
        gaep,
        /// `transitions`: `[T][N]` `Transition` (their values).
        transitions,
        /// `adv_ret`: `[T][N]` (advantage, return).
        adv_ret,
        /// `ev_out`: `[K][EV_GROUPS]` vec4 partial sums, written.
        ev_out,
    }
}

kernel_bindings! {
    /// `adv_stats.wgsl`: per-minibatch advantage mean and scale.
    AdvStatsBindings {
        /// `gradp`: uniform `GradParams`.
        gradp,
        /// `shuffle_keys`: `[K]` u32 key of each agent's sample order this epoch.
        shuffle_keys,
        /// `adv_ret`: `[T][N]` (advantage, return).
        adv_ret,
        /// `adv_norm`: `[K][minibatches]` (mean, 1 / (std + 1e-8)), written.
        adv_norm,
    }
}

kernel_bindings! {
    /// `grad.wgsl`: the minibatch gradient, in per-block partial rows.
    GradBindings {
        /// `gradp`: uniform `GradParams`.
        gradp,
        /// `params`: `[K][agent_params]` f32.
        params,
        /// `obs_buf`: `[T][N][obs_dim]` f32 observations.
        obs_buf,
        /// `transitions`: `[T][N]` `Transition`.
        transitions,
        /// `adv_ret`: `[T][N]` (advantage, return).
        adv_ret,
        /// `shuffle_keys`: `[K]` u32 key of each agent's sample order this epoch.
        shuffle_keys,
        /// `adv_norm`: `[K][minibatches]` (mean, 1 / (std + 1e-8)).
        adv_norm,
        /// `partials`: `[K][n_blocks][grad_row]` f32 per-block sums, written.
        partials,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents,
    }
}

kernel_bindings! {
    /// `grad_reduce.wgsl`: sums the partial rows.
    GradReduceBindings {
        /// `gradp`: uniform `GradParams`.
        gradp,
        /// `partials`: `[K][n_blocks][grad_row]` f32 per-block sums.
        partials,
        /// `grad_out`: `[K][grad_row]` f32 gradient, then loss statistics, written.
        grad_out,
    }
}

kernel_bindings! {
    /// `act.wgsl`: batched inference, the actor's actions for given observations.
    ActBindings {
        /// `actp`: uniform `ActParams`.
        actp,
        /// `params`: `[agent_params]` f32, one agent's actor then critic (uniform or storage).
        params,
        /// `obs_in`: `[B][obs_dim]` f32 observations.
        obs_in,
        /// `uniforms`: `[B]` f32 in [0, 1), where the sampled actions are drawn.
        uniforms,
        /// `actions`: `[B]` u32 actions, written.
        actions,
        /// `logps`: `[B]` f32 their log-probabilities, written.
        logps,
    }
}

/// A kernel and the buffers it binds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelCall {
    EnvReset(EnvResetBindings),
    EnvStep(EnvStepBindings),
    Rollout(RolloutBindings),
    GaeLoop(GaeBindings),
    GaeScan(GaeBindings),
    AdvStats(AdvStatsBindings),
    Grad(GradBindings),
    GradReduce(GradReduceBindings),
    EvPartials(EvPartialsBindings),
    Act(ActBindings),
}

impl KernelCall {
    pub fn kernel(&self) -> Kernel {
        match self {
            KernelCall::EnvReset(_) => Kernel::EnvReset,
            KernelCall::EnvStep(_) => Kernel::EnvStep,
            KernelCall::Rollout(_) => Kernel::Rollout,
            KernelCall::GaeLoop(_) => Kernel::GaeLoop,
            KernelCall::GaeScan(_) => Kernel::GaeScan,
            KernelCall::AdvStats(_) => Kernel::AdvStats,
            KernelCall::Grad(_) => Kernel::Grad,
            KernelCall::GradReduce(_) => Kernel::GradReduce,
            KernelCall::EvPartials(_) => Kernel::EvPartials,
            KernelCall::Act(_) => Kernel::Act,
        }
    }

    /// The buffers in `@binding` order, as the engines bind them.
    pub fn buffers(&self) -> Vec<BufferId> {
        match self {
            KernelCall::EnvReset(b) => b.ids(),
            KernelCall::EnvStep(b) => b.ids(),
            KernelCall::Rollout(b) => b.ids(),
            KernelCall::GaeLoop(b) | KernelCall::GaeScan(b) => b.ids(),
            KernelCall::AdvStats(b) => b.ids(),
            KernelCall::Grad(b) => b.ids(),
            KernelCall::GradReduce(b) => b.ids(),
            KernelCall::EvPartials(b) => b.ids(),
            KernelCall::Act(b) => b.ids(),
        }
    }
}

/// `kernel`'s binding names (its struct's fields), in `@binding` order.
pub fn names(kernel: Kernel) -> &'static [&'static str] {
    match kernel {
        Kernel::EnvReset => EnvResetBindings::NAMES,
        Kernel::EnvStep => EnvStepBindings::NAMES,
        Kernel::Rollout => RolloutBindings::NAMES,
        Kernel::GaeLoop | Kernel::GaeScan => GaeBindings::NAMES,
        Kernel::AdvStats => AdvStatsBindings::NAMES,
        Kernel::Grad => GradBindings::NAMES,
        Kernel::GradReduce => GradReduceBindings::NAMES,
        Kernel::EvPartials => EvPartialsBindings::NAMES,
        Kernel::Act => ActBindings::NAMES,
    }
}

macro_rules! into_call {
    ($($t:ident => $v:ident),+) => {
        $(impl From<$t> for KernelCall {
            fn from(b: $t) -> Self {
                KernelCall::$v(b)
            }
        })+
    };
}

into_call!(
    EnvResetBindings => EnvReset,
    EnvStepBindings => EnvStep,
    RolloutBindings => Rollout,
    AdvStatsBindings => AdvStats,
    GradBindings => Grad,
    GradReduceBindings => GradReduce,
    EvPartialsBindings => EvPartials,
    ActBindings => Act
);
