//! Each kernel's bindings, written once: one table per kernel of every
//! buffer's name and how it is bound, in `@binding` order, from which come
//! the struct of buffers a caller fills ([`EnvStepBindings`], ...), the
//! binding layout the wgpu engine builds ([`table`]), the indices the
//! dispatch contracts read buffers at ([`EnvStepBindings::AT`], ...) and the
//! names tests/bindings.rs and tests/shaders.rs hold to naga's parse of each
//! kernel's WGSL (names, order, address space and access).
//! [`KernelCall::buffers`] is the one place a struct turns into the
//! positional list an engine binds. Shapes: K agents, N envs, T steps.

use super::buffer::BufferId;
use crate::engine::shaders::Kernel;

/// How a kernel binds one buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Binding {
    Uniform,
    ReadOnly,
    ReadWrite,
    /// The agents' parameters: a uniform when they fit one
    /// ([`crate::engine::shaders::ShaderDims::params_in_uniform`]), else
    /// read-only storage.
    Params,
}

/// One binding of a kernel: the WGSL variable's name and how it is bound.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Slot {
    pub name: &'static str,
    pub binding: Binding,
}

/// The index of `name` in `table`; a name not in it fails to compile.
const fn slot(table: &[Slot], name: &str) -> usize {
    let mut i = 0;
    while i < table.len() {
        let (a, b) = (table[i].name.as_bytes(), name.as_bytes());
        if a.len() == b.len() {
            let mut j = 0;
            while j < a.len() && a[j] == b[j] {
                j += 1;
            }
            if j == a.len() {
                return i;
            }
        }
        i += 1;
    }
    panic!("no binding of that name")
}

macro_rules! kernel_bindings {
    ($(#[$meta:meta])* $name:ident / $slots:ident { $($(#[$fmeta:meta])* $field:ident: $kind:ident,)+ }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq)]
        pub struct $name {
            $($(#[$fmeta])* pub $field: BufferId,)+
        }

        /// Where each buffer of the struct beside it binds: its `@binding` index.
        #[derive(Clone, Copy, Debug)]
        pub struct $slots {
            $(pub $field: usize,)+
        }

        impl $name {
            /// The kernel's bindings in `@binding` order: the one table.
            pub const TABLE: &'static [Slot] = &[$(Slot { name: stringify!($field), binding: Binding::$kind }),+];

            /// Each buffer's `@binding` index, by name.
            pub const AT: $slots = $slots { $($field: slot(Self::TABLE, stringify!($field)),)+ };

            fn ids(&self) -> Vec<BufferId> {
                vec![$(self.$field),+]
            }
        }
    };
}

kernel_bindings! {
    /// `env_reset.wgsl`: starts every env.
    EnvResetBindings / EnvResetSlots {
        /// `envp`: uniform `EnvParams`.
        envp: Uniform,
        /// `env_state`: `[N]` `EnvState`, written.
        env_state: ReadWrite,
        /// `maps`: `[N][2][map_words]` free and reachable cells, written.
        maps: ReadWrite,
        /// `map_bank`: `[file_maps][map_words]` the map file's maps (one word when unused).
        map_bank: ReadOnly,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents: Uniform,
    }
}

kernel_bindings! {
    /// `env_step.wgsl`: the environment alone, with given actions.
    EnvStepBindings / EnvStepSlots {
        /// `envp`: uniform `EnvParams`.
        envp: Uniform,
        /// `env_state`: `[N]` `EnvState`, carried across dispatches.
        env_state: ReadWrite,
        /// `maps`: `[N][2][map_words]` free and reachable cells.
        maps: ReadWrite,
        /// `ep_stats`: `[N]` `EpisodeStats` of the episodes that ended.
        ep_stats: ReadWrite,
        /// `actions`: `[T][N]` u32 actions to take.
        actions: ReadOnly,
        /// `obs_buf`: `[T][N][obs_dim]` f32 observations, written.
        obs_buf: ReadWrite,
        /// `transitions`: `[T][N]` `Transition`, written.
        transitions: ReadWrite,
        /// `range`: uniform `StepRange`, the steps of this dispatch.
        range: Uniform,
        /// `map_bank`: `[file_maps][map_words]` the map file's maps (one word when unused).
        map_bank: ReadOnly,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents: Uniform,
    }
}

kernel_bindings! {
    /// `rollout.wgsl`: the fused rollout.
    RolloutBindings / RolloutSlots {
        /// `envp`: uniform `EnvParams`.
        envp: Uniform,
        /// `params`: `[K][agent_params]` f32, actor then critic of each agent.
        params: Params,
        /// `env_state`: `[N]` `EnvState`, carried across updates.
        env_state: ReadWrite,
        /// `maps`: `[N][2][map_words]` free and reachable cells.
        maps: ReadWrite,
        /// `ep_stats`: `[N]` `EpisodeStats` of the episodes that ended.
        ep_stats: ReadWrite,
        /// `obs_buf`: `[T][N][obs_dim]` f32 observations, written.
        obs_buf: ReadWrite,
        /// `transitions`: `[T][N]` `Transition`, written.
        transitions: ReadWrite,
        /// `last_value`: `[N]` f32 value after the last step, written.
        last_value: ReadWrite,
        /// `range`: uniform `StepRange`, the steps of this dispatch.
        range: Uniform,
        /// `map_bank`: `[file_maps][map_words]` the map file's maps (one word when unused).
        map_bank: ReadOnly,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents: Uniform,
    }
}

kernel_bindings! {
    /// `gae_loop.wgsl` and `gae_scan.wgsl`: GAE.
    GaeBindings / GaeSlots {
        /// `gaep`: uniform `GaeParams`.
        gaep: Uniform,
        /// `transitions`: `[T][N]` `Transition`.
        transitions: ReadOnly,
        /// `last_value`: `[N]` f32 value after the last step.
        last_value: ReadOnly,
        /// `adv_ret`: `[T][N]` (advantage, return), written.
        adv_ret: ReadWrite,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents: Uniform,
    }
}

kernel_bindings! {
    /// `ev_partials.wgsl`: the explained variance's partial sums.
    EvPartialsBindings / EvPartialsSlots {
        /// `gaep`: uniform `GaeParams`.
        gaep: Uniform,
        /// `transitions`: `[T][N]` `Transition` (their values).
        transitions: ReadOnly,
        /// `adv_ret`: `[T][N]` (advantage, return).
        adv_ret: ReadOnly,
        /// `ev_out`: `[K][EV_GROUPS]` vec4 partial sums, written.
        ev_out: ReadWrite,
    }
}

kernel_bindings! {
    /// `adv_stats.wgsl`: per-minibatch advantage mean and scale.
    AdvStatsBindings / AdvStatsSlots {
        /// `gradp`: uniform `GradParams`.
        gradp: Uniform,
        /// `shuffle_keys`: `[K]` u32 key of each agent's sample order this epoch.
        shuffle_keys: ReadOnly,
        /// `adv_ret`: `[T][N]` (advantage, return).
        adv_ret: ReadOnly,
        /// `adv_norm`: `[K][minibatches]` (mean, 1 / (std + 1e-8)), written.
        adv_norm: ReadWrite,
    }
}

kernel_bindings! {
    /// `grad.wgsl`: the minibatch gradient, in per-block partial rows.
    GradBindings / GradSlots {
        /// `gradp`: uniform `GradParams`.
        gradp: Uniform,
        /// `params`: `[K][agent_params]` f32.
        params: Params,
        /// `obs_buf`: `[T][N][obs_dim]` f32 observations.
        obs_buf: ReadOnly,
        /// `transitions`: `[T][N]` `Transition`.
        transitions: ReadOnly,
        /// `adv_ret`: `[T][N]` (advantage, return).
        adv_ret: ReadOnly,
        /// `shuffle_keys`: `[K]` u32 key of each agent's sample order this epoch.
        shuffle_keys: ReadOnly,
        /// `adv_norm`: `[K][minibatches]` (mean, 1 / (std + 1e-8)).
        adv_norm: ReadOnly,
        /// `partials`: `[K][n_blocks][grad_row]` f32 per-block sums, written.
        partials: ReadWrite,
        /// `agents`: uniform `[K]` `AgentParams`.
        agents: Uniform,
    }
}

kernel_bindings! {
    /// `grad_reduce.wgsl`: sums the partial rows.
    GradReduceBindings / GradReduceSlots {
        /// `gradp`: uniform `GradParams`.
        gradp: Uniform,
        /// `partials`: `[K][n_blocks][grad_row]` f32 per-block sums.
        partials: ReadOnly,
        /// `grad_out`: `[K][grad_row]` f32 gradient, then loss statistics, written.
        grad_out: ReadWrite,
    }
}

kernel_bindings! {
    /// `act.wgsl`: batched inference, the actor's actions for given observations.
    ActBindings / ActSlots {
        /// `actp`: uniform `ActParams`.
        actp: Uniform,
        /// `params`: `[agent_params]` f32, one agent's actor then critic (uniform or storage).
        params: Params,
        /// `obs_in`: `[B][obs_dim]` f32 observations.
        obs_in: ReadOnly,
        /// `uniforms`: `[B]` f32 in [0, 1), where the sampled actions are drawn.
        uniforms: ReadOnly,
        /// `actions`: `[B]` u32 actions, written.
        actions: ReadWrite,
        /// `logps`: `[B]` f32 their log-probabilities, written.
        logps: ReadWrite,
    }
}

kernel_bindings! {
    /// `gru_forward.wgsl`: the recurrent network over steps `t_begin..t_end` of N sequences.
    GruForwardBindings / GruForwardSlots {
        /// `grup`: uniform `GruParams`, the envs and this dispatch's steps.
        grup: Uniform,
        /// `params`: `[gru_params]` f32, one network for every env.
        params: ReadOnly,
        /// `h0`: `[N][h2]` f32 hidden state entering step 0.
        h0: ReadOnly,
        /// `obs`: `[T][N][obs_dim]` f32 observations.
        obs: ReadOnly,
        /// `starts`: `[T][N]` u32, nonzero where an episode starts (the state entering it is zero).
        starts: ReadOnly,
        /// `outputs`: `[T][N][n_actions]` f32 head outputs, written.
        outputs: ReadWrite,
        /// `hs`: `[T][N][h2]` f32 hidden state after each step, written (and read at `t_begin - 1`).
        hs: ReadWrite,
    }
}

kernel_bindings! {
    /// `gru_backward.wgsl`: backpropagation through steps `t_begin..t_end` of N sequences.
    GruBackwardBindings / GruBackwardSlots {
        /// `grup`: uniform `GruParams`, the envs and this dispatch's steps.
        grup: Uniform,
        /// `params`: `[gru_params]` f32, one network for every env.
        params: ReadOnly,
        /// `h0`: `[N][h2]` f32 hidden state entering step 0.
        h0: ReadOnly,
        /// `obs`: `[T][N][obs_dim]` f32 observations.
        obs: ReadOnly,
        /// `starts`: `[T][N]` u32, nonzero where an episode starts.
        starts: ReadOnly,
        /// `hs`: `[T][N][h2]` f32 hidden states, as `gru_forward` wrote them.
        hs: ReadOnly,
        /// `d_outputs`: `[T][N][n_actions]` f32 cotangents of the outputs.
        d_outputs: ReadOnly,
        /// `dh`: `[N][h2]` f32 dL/dh carried from the range after this one (zeros before the last).
        dh: ReadWrite,
        /// `grad`: `[N][gru_params]` f32 each env's gradient, added to (zeros before the last range).
        grad: ReadWrite,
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
    GruForward(GruForwardBindings),
    GruBackward(GruBackwardBindings),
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
            KernelCall::GruForward(_) => Kernel::GruForward,
            KernelCall::GruBackward(_) => Kernel::GruBackward,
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
            KernelCall::GruForward(b) => b.ids(),
            KernelCall::GruBackward(b) => b.ids(),
        }
    }
}

/// `kernel`'s bindings (its struct's table), in `@binding` order.
pub fn table(kernel: Kernel) -> &'static [Slot] {
    match kernel {
        Kernel::EnvReset => EnvResetBindings::TABLE,
        Kernel::EnvStep => EnvStepBindings::TABLE,
        Kernel::Rollout => RolloutBindings::TABLE,
        Kernel::GaeLoop | Kernel::GaeScan => GaeBindings::TABLE,
        Kernel::AdvStats => AdvStatsBindings::TABLE,
        Kernel::Grad => GradBindings::TABLE,
        Kernel::GradReduce => GradReduceBindings::TABLE,
        Kernel::EvPartials => EvPartialsBindings::TABLE,
        Kernel::Act => ActBindings::TABLE,
        Kernel::GruForward => GruForwardBindings::TABLE,
        Kernel::GruBackward => GruBackwardBindings::TABLE,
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
    ActBindings => Act,
    GruForwardBindings => GruForward,
    GruBackwardBindings => GruBackward
);
