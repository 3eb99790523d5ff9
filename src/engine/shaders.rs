//! WGSL sources: one kernel per file in `shaders/`, shared code in
//! `shaders/shared/`, assembled by `// #import NAME` lines behind a prelude of
//! the sizes that shape a network and a map ([`ShaderDims`]) and of the
//! constants the host shares with the kernels ([`crate::engine::consts`]).

use crate::engine::consts::{
    ADV_STATS_THREADS, ENV_THREADS, EV_THREADS, GRAD_THREADS, N_STATS, REDUCE_THREADS, SCAN_THREADS,
};
use crate::engine::layout::EnvParams;
use std::fmt::Write as _;

/// Every compute kernel; each has a CPU twin of the same name in `src/cpu/`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kernel {
    EnvReset,
    EnvStep,
    Rollout,
    GaeLoop,
    GaeScan,
    AdvStats,
    Grad,
    GradReduce,
    EvPartials,
    Act,
    GruForward,
    GruBackward,
}

impl Kernel {
    pub const ALL: [Kernel; 12] = [
        Kernel::EnvReset,
        Kernel::EnvStep,
        Kernel::Rollout,
        Kernel::GaeLoop,
        Kernel::GaeScan,
        Kernel::AdvStats,
        Kernel::Grad,
        Kernel::GradReduce,
        Kernel::EvPartials,
        Kernel::Act,
        Kernel::GruForward,
        Kernel::GruBackward,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Kernel::EnvReset => "env_reset",
            Kernel::EnvStep => "env_step",
            Kernel::Rollout => "rollout",
            Kernel::GaeLoop => "gae_loop",
            Kernel::GaeScan => "gae_scan",
            Kernel::AdvStats => "adv_stats",
            Kernel::Grad => "grad",
            Kernel::GradReduce => "grad_reduce",
            Kernel::EvPartials => "ev_partials",
            Kernel::Act => "act",
            Kernel::GruForward => "gru_forward",
            Kernel::GruBackward => "gru_backward",
        }
    }

    fn file(self) -> &'static str {
        match self {
            Kernel::EnvReset => include_str!("../../shaders/env_reset.wgsl"),
            Kernel::EnvStep => include_str!("../../shaders/env_step.wgsl"),
            Kernel::Rollout => include_str!("../../shaders/rollout.wgsl"),
            Kernel::GaeLoop => include_str!("../../shaders/gae_loop.wgsl"),
            Kernel::GaeScan => include_str!("../../shaders/gae_scan.wgsl"),
            Kernel::AdvStats => include_str!("../../shaders/adv_stats.wgsl"),
            Kernel::Grad => include_str!("../../shaders/grad.wgsl"),
            Kernel::GradReduce => include_str!("../../shaders/grad_reduce.wgsl"),
            Kernel::EvPartials => include_str!("../../shaders/ev_partials.wgsl"),
            Kernel::Act => include_str!("../../shaders/act.wgsl"),
            Kernel::GruForward => include_str!("../../shaders/gru_forward.wgsl"),
            Kernel::GruBackward => include_str!("../../shaders/gru_backward.wgsl"),
        }
    }

    /// Invocations per workgroup: the constant the kernel's `@workgroup_size` names.
    pub fn workgroup_size(self) -> u32 {
        match self {
            Kernel::EnvReset
            | Kernel::EnvStep
            | Kernel::Rollout
            | Kernel::GaeLoop
            | Kernel::Act
            | Kernel::GruForward
            | Kernel::GruBackward => ENV_THREADS,
            Kernel::GaeScan => SCAN_THREADS as u32,
            Kernel::AdvStats => ADV_STATS_THREADS as u32,
            Kernel::Grad => GRAD_THREADS,
            Kernel::GradReduce => REDUCE_THREADS as u32,
            Kernel::EvPartials => EV_THREADS as u32,
        }
    }

    /// The kernel's WGSL with its imports and the prelude for `dims` in place.
    pub fn source(self, dims: &ShaderDims) -> String {
        let mut out = dims.prelude();
        let mut seen = Vec::new();
        expand(self.file(), dims, &mut out, &mut seen);
        out
    }
}

fn shared_file(name: &str) -> &'static str {
    match name {
        "shared/types" => include_str!("../../shaders/shared/types.wgsl"),
        "shared/layout" => include_str!("../../shaders/shared/layout.wgsl"),
        "shared/rng" => include_str!("../../shaders/shared/rng.wgsl"),
        "shared/env" => include_str!("../../shaders/shared/env.wgsl"),
        "shared/mlp" => include_str!("../../shaders/shared/mlp.wgsl"),
        "shared/gae" => include_str!("../../shaders/shared/gae.wgsl"),
        "shared/shuffle" => include_str!("../../shaders/shared/shuffle.wgsl"),
        "shared/gru" => include_str!("../../shaders/shared/gru.wgsl"),
        "shared/gru_grad" => include_str!("../../shaders/shared/gru_grad.wgsl"),
        other => panic!("unknown WGSL import {other}: add it to shaders::shared_file"),
    }
}

fn expand(src: &str, dims: &ShaderDims, out: &mut String, seen: &mut Vec<String>) {
    for line in src.lines() {
        if let Some(name) = line.trim().strip_prefix("// #import ") {
            let name = name.trim();
            if !seen.iter().any(|s| s == name) {
                seen.push(name.to_string());
                expand(shared_file(name), dims, out, seen);
            }
        } else if let Some(binding) = line.trim().strip_prefix("// #params ") {
            // WGSL has no conditional declarations, so the generator writes
            // the one that fits ([`crate::engine::bindings::Binding::Params`]).
            let space = if dims.params_in_uniform() {
                "uniform"
            } else {
                "storage, read"
            };
            let _ = writeln!(
                out,
                "@group(0) @binding({}) var<{space}> params: array<vec4<f32>, PARAM_VEC4S>;",
                binding.trim()
            );
            out.push_str("fn param(i: u32) -> f32 {\n    return params[i >> 2u][i & 3u];\n}\n");
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
}

/// Sizes compiled into the kernels: they fix buffer shapes and let the
/// compiler unroll the small matrix products.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ShaderDims {
    /// Range sensors; the observation has 4 + rays features, and one more
    /// when [`Self::target_shown`] is set.
    pub rays: u32,
    /// Units of the first hidden layer.
    pub h1: u32,
    /// Units of the second hidden layer.
    pub h2: u32,
    /// Actions of the categorical policy.
    pub n_actions: u32,
    /// Map width in cells.
    pub map_w: u32,
    /// Map height in cells.
    pub map_h: u32,
    /// Build the maze generator in (its stack, one word per lattice cell, is
    /// private memory every env kernel would otherwise carry).
    pub maze: bool,
    /// Build the turtlebot dynamics in instead of the grid's.
    pub turtlebot: bool,
    /// `env.target_shown` in steps ([`crate::config::TargetShown::steps`]),
    /// 0 for always. With k > 0 an observation shows the target while fewer
    /// than k steps were taken since it was drawn, hides its coordinates
    /// (-1) after, and ends with the flag of which (1 shown, 0 hidden).
    pub target_shown: u32,
    /// Agents trained side by side (a population), each with its own
    /// parameters, envs and settings (1..=[`MAX_AGENTS`]).
    pub agents: u32,
}

/// Features of an observation at most: 4, 16 rays and the target-shown flag.
pub const MAX_OBS_DIM: usize = 4 + 16 + 1;

/// Agents per run at most: their settings (48 bytes each) sit in one
/// uniform buffer, which every adapter binds up to 64 KiB.
pub const MAX_AGENTS: u32 = 1024;
/// Bytes of parameters kept in a uniform buffer at most (WebGPU's guaranteed
/// uniform binding size); more go to a storage buffer.
pub const PARAMS_UNIFORM_BYTES: u32 = 65536;

/// Workgroup memory the grad kernel may use: WebGPU's guaranteed minimum, so
/// every backend sums a minibatch in the same blocks.
pub const GRAD_WORKGROUP_BYTES: u32 = 16384;
/// Steps per rollout (or env_step) dispatch at most; see `StepRange` in types.wgsl.
pub const ROLLOUT_CHUNK: u32 = 16;

/// Loop iterations a rollout dispatch may spend per invocation on its steps,
/// as before env resets were counted: dispatches never grew when they were.
const STEP_BUDGET: u32 = 20_000;
/// Loop iterations one invocation may run in all, steps and env resets:
/// under llvmpipe's 65535, which the counts below overestimate (they assume
/// the compiler unrolls no loop).
pub const LOOP_LIMIT: u32 = 60_000;
/// Sweeps the reset's cost model allows a flood fill: random maps settle in at
/// most 11 (200,000 maps at each density from 0.05 to 0.9, on 16x16, 64x64,
/// 64x4 and 4x64), rooms in 3; a sweep is a pass down the rows and back up.
pub const FLOOD_SWEEPS: u32 = 16;

impl ShaderDims {
    /// Steps per rollout dispatch: up to [`ROLLOUT_CHUNK`], fewer when one
    /// step's loops (three MLP passes and the rays, counted as if the
    /// compiler unrolled nothing) would spend `STEP_BUDGET` (20,000), or when the
    /// steps and the env resets they may hold (one per `max_steps` steps)
    /// would spend [`LOOP_LIMIT`].
    pub fn rollout_chunk(&self, p: &EnvParams) -> u32 {
        let (step, reset) = (self.step_iterations(p), self.reset_iterations(p));
        let fits = |c: u32| {
            c * step <= STEP_BUDGET && c * step + self.resets_in(c, p) * reset <= LOOP_LIMIT
        };
        (1..=ROLLOUT_CHUNK).rev().find(|&c| fits(c)).unwrap_or(1)
    }

    /// Env resets `steps` consecutive steps may hold at most: one per truncation.
    pub fn resets_in(&self, steps: u32, p: &EnvParams) -> u32 {
        steps.div_ceil(p.max_steps.max(1))
    }

    /// Loop iterations of one rollout step but its env reset: three MLP
    /// passes (actor, critic, the bootstrap value), the rays, the
    /// observation, and the turtlebot's CORDIC rotations.
    pub fn step_iterations(&self, p: &EnvParams) -> u32 {
        let trunk = self.h1 * (self.obs_dim() + 1) + self.h2 * (self.h1 + 1);
        3 * (trunk + self.n_actions * (self.h2 + 1))
            + self.rays * p.ray_steps
            + 2 * self.obs_dim()
            + if self.turtlebot {
                16 * (self.rays + 2)
            } else {
                0
            }
    }

    /// Loop iterations of one env reset at most, counted from the loops of
    /// `env_reset` in shaders/shared/env.wgsl as if none were unrolled.
    /// Open maps, rooms and mazes are connected, so their first map is kept;
    /// a map file's maps passed `env.min_reachable` at load. A random map may
    /// be redrawn: with `min_reach` > 0 up to `REACH_ATTEMPTS` maps (each
    /// flood-filled in at most [`FLOOD_SWEEPS`] sweeps), then the open map;
    /// with 0, 16 maps without a target (whose fill stops after one sweep)
    /// and then a kept map or the open one.
    pub fn reset_iterations(&self, p: &EnvParams) -> u32 {
        use crate::engine::consts::{
            GEN_FILE, GEN_MAZE, GEN_OPEN, GEN_RANDOM, GEN_ROOMS, MAX_MAP_ATTEMPTS, REACH_ATTEMPTS,
        };
        let (h, words) = (self.map_h, self.map_words());
        // The y and word loops that write a mask row by row.
        let rows = h + words;
        let flood = |sweeps: u32| h + sweeps * (1 + 2 * h) + words;
        let open = 1 + rows + flood(2);
        let random = 1 + rows + 4 * words;
        let target = 2 * words + 32;
        let maps = match p.generator {
            GEN_RANDOM if p.min_reach > 0 => REACH_ATTEMPTS * (random + flood(FLOOD_SWEEPS)) + open,
            GEN_RANDOM => {
                MAX_MAP_ATTEMPTS * (random + flood(1)) + random + flood(FLOOD_SWEEPS) + open
            }
            GEN_ROOMS => 1 + rows + flood(FLOOD_SWEEPS),
            GEN_MAZE if self.maze => {
                let lattice = self.map_w.div_ceil(2) * self.map_h.div_ceil(2);
                1 + words + 2 * lattice * 5 + words
            }
            GEN_FILE => 1 + words + flood(FLOOD_SWEEPS),
            GEN_OPEN => open,
            // An unknown generator or a maze not built in: the open map.
            _ => open,
        };
        maps + target
    }
}

/// The recurrent network of `gru_forward` and `gru_backward`
/// (`crate::cpu::gru::GruLayout` at obs_dim, h1, h2, n_actions: an encoder
/// obs_dim -> h1, a GRU cell of h2 units, a head h2 -> n_actions), and the
/// loop iterations its kernels spend, counted from their loops and those of
/// shaders/shared/gru.wgsl and gru_grad.wgsl as if the compiler unrolled
/// none: a loop over units in groups of four counts a pass per group, its
/// inner chain a pass per input, and the loop that stores a group's lanes a
/// pass per unit.
impl ShaderDims {
    /// Parameters of the recurrent network, torch's tensors in order.
    pub fn gru_params(&self) -> u32 {
        let (o, h1, h2, a) = (self.obs_dim(), self.h1, self.h2, self.n_actions);
        h1 * o + h1 + 3 * h2 * h1 + 3 * h2 * h2 + 6 * h2 + a * h2 + a
    }

    /// `gru_encode`: the encoder's groups, each a chain over the observation.
    fn gru_encode_iterations(&self) -> u32 {
        self.h1.div_ceil(4) * (1 + self.obs_dim()) + self.h1
    }

    /// `gru_gates` over every unit: each group's six chains, over x and h.
    fn gru_gates_iterations(&self) -> u32 {
        self.h2.div_ceil(4) * (1 + self.h1 + self.h2) + self.h2
    }

    /// One step of `gru_forward`: the observation's load, the encoder, the
    /// gates and new state, the head, and the writes of the state and outputs.
    pub fn gru_forward_iterations(&self) -> u32 {
        let (o, h2, a) = (self.obs_dim(), self.h2, self.n_actions);
        let head = a.div_ceil(4) * (1 + h2) + a;
        1 + o + self.gru_encode_iterations() + self.gru_gates_iterations() + head + h2 + a
    }

    /// One step of `gru_backward`: the loads of the step's state, observation,
    /// state after and output cotangents, the encoder and gates recomputed,
    /// then `gru_backward_step`'s loops in order (dh, the head's gradient,
    /// the gate deltas, the GRU's weights, the encoder's input gradient and
    /// weights, the carry).
    pub fn gru_backward_iterations(&self) -> u32 {
        let (o, h1, h2, a) = (self.obs_dim(), self.h1, self.h2, self.n_actions);
        let (q1, q2, rows) = (h1.div_ceil(4), h2.div_ceil(4), 3 * h2);
        let loads = 1 + h2 + o + h2 + a;
        let dh = q2 * (1 + a) + h2;
        let head = a * (1 + q2);
        let deltas = h2;
        let weights = rows * (1 + q1 + q2);
        let dx = q1 * (1 + rows) + h1;
        let encoder = h1 * (1 + o.div_ceil(4));
        let carry = q2 * (1 + rows) + h2;
        loads
            + self.gru_encode_iterations()
            + self.gru_gates_iterations()
            + dh
            + head
            + deltas
            + weights
            + dx
            + encoder
            + carry
    }

    /// Steps per `gru_forward` dispatch: as many as keep an invocation,
    /// with its load of the state entering the range, within [`LOOP_LIMIT`].
    pub fn gru_forward_chunk(&self) -> u32 {
        LOOP_LIMIT.saturating_sub(self.h2) / self.gru_forward_iterations()
    }

    /// Steps per `gru_backward` dispatch: as many as keep an invocation,
    /// with its load and store of the carried gradient, within [`LOOP_LIMIT`].
    pub fn gru_backward_chunk(&self) -> u32 {
        LOOP_LIMIT.saturating_sub(2 * self.h2) / self.gru_backward_iterations()
    }
}

/// The step ranges a rollout of `t` steps is dispatched in, `chunk` steps each.
pub fn step_ranges(t: u32, chunk: u32) -> Vec<crate::engine::layout::StepRange> {
    (0..t.div_ceil(chunk))
        .map(|c| crate::engine::layout::StepRange {
            t_begin: c * chunk,
            t_end: ((c + 1) * chunk).min(t),
            greedy: 0,
            obs_after: 0,
        })
        .collect()
}

impl ShaderDims {
    /// Features of an observation: 4, the rays, then the target-shown flag
    /// when the target is not always shown (last, so that every other
    /// feature keeps its index).
    pub fn obs_dim(&self) -> u32 {
        4 + self.rays + self.target_flag() as u32
    }
    /// Whether the observation may hide the target and carries its shown flag.
    pub fn target_flag(&self) -> bool {
        self.target_shown > 0
    }
    /// The network's sizes as indices: (obs_dim, h1, h2, n_actions).
    pub fn net_sizes(&self) -> (usize, usize, usize, usize) {
        (
            self.obs_dim() as usize,
            self.h1 as usize,
            self.h2 as usize,
            self.n_actions as usize,
        )
    }
    pub fn row_words(&self) -> u32 {
        self.map_w.div_ceil(32)
    }
    /// u32 words of one map mask (free or reachable cells).
    pub fn map_words(&self) -> u32 {
        self.map_h * self.row_words()
    }
    fn trunk_params(&self) -> u32 {
        self.h1 * self.obs_dim() + self.h1 + self.h2 * self.h1 + self.h2
    }
    pub fn actor_params(&self) -> u32 {
        self.trunk_params() + self.n_actions * self.h2 + self.n_actions
    }
    pub fn critic_params(&self) -> u32 {
        self.trunk_params() + self.h2 + 1
    }
    /// Parameters of one agent: actor, then critic.
    pub fn agent_params(&self) -> u32 {
        self.actor_params() + self.critic_params()
    }
    /// Whether the kernels read the agents' parameters from a uniform buffer.
    pub fn params_in_uniform(&self) -> bool {
        self.agents * self.agent_params() * 4 <= PARAMS_UNIFORM_BYTES
    }
    /// Floats in a row of gradient partials: the agent's gradient, then its loss statistics.
    pub fn grad_row(&self) -> usize {
        self.agent_params() as usize + N_STATS
    }
    /// Samples per grad workgroup and partial row: [`GRAD_THREADS`], for
    /// every network. The order of each gradient sum is a chain over these
    /// samples, so it does not depend on [`Self::grad_stage`].
    pub fn grad_block(&self) -> u32 {
        GRAD_THREADS
    }

    /// Samples whose activations, output gradients and statistics a grad
    /// workgroup holds in its workgroup memory at once: the largest power of
    /// two up to [`Self::grad_block`] that fits. The workgroup runs its block
    /// in `grad_block / grad_stage` stages, each entry's chain carried from
    /// one stage to the next in its partial row.
    pub fn grad_stage(&self) -> u32 {
        let act = self.obs_dim() + 2 * (self.h1 + self.h2);
        let del = 2 * (self.h1 + self.h2) + self.n_actions + 1;
        let per_sample = 4 * (act + del + N_STATS as u32);
        let mut b = self.grad_block();
        while b > 1 && b * per_sample > GRAD_WORKGROUP_BYTES {
            b /= 2;
        }
        b
    }

    /// The WGSL every kernel starts with: a `const` for each size of this
    /// network and map, and for each constant shared with the host ([`crate::engine::consts`]).
    pub fn prelude(&self) -> String {
        let mut s =
            String::from("// Generated by src/engine/shaders.rs for this network and map.\n");
        let sizes = [
            ("OBS_DIM", self.obs_dim()),
            ("RAYS", self.rays),
            ("H1", self.h1),
            ("H2", self.h2),
            ("N_ACT", self.n_actions),
            ("MAP_W", self.map_w),
            ("MAP_H", self.map_h),
            ("GRAD_BLOCK", self.grad_block()),
            ("GRAD_STAGE", self.grad_stage()),
            ("N_AGENTS", self.agents),
            (
                "PARAM_VEC4S",
                (self.agents * self.agent_params()).div_ceil(4),
            ),
            ("TURTLEBOT", self.turtlebot as u32),
            ("TARGET_SHOWN", self.target_shown),
            (
                "MAZE_STACK",
                if self.maze {
                    self.map_w.div_ceil(2) * self.map_h.div_ceil(2)
                } else {
                    1
                },
            ),
            ("ROW_WORDS", self.row_words()),
            ("MAP_WORDS", self.map_words()),
            ("ACTOR_P", self.actor_params()),
            ("CRITIC_P", self.critic_params()),
            ("AGENT_P", self.agent_params()),
            ("GRAD_ROW", self.grad_row() as u32),
            ("GRU_P", self.gru_params()),
        ];
        for (name, v) in sizes.iter().chain(crate::engine::consts::WGSL) {
            let _ = writeln!(s, "const {name}: u32 = {v}u;");
        }
        s
    }
}
