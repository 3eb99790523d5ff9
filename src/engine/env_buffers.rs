//! The buffers every env kernel binds (`env_reset`, `env_step`, `rollout`),
//! made in one place: the trainer, the vector env, the evaluator and the
//! kernels on host slices all take their env set from [`EnvBuffers::create`],
//! so a buffer added to the env kernels is added once.

use super::buffer::{BufferId, BufferKind};
use super::layout::{AgentParams, EnvParams, EnvState, EpisodeStats};
use super::shaders::ShaderDims;
use crate::error::Result;
use std::mem::size_of;

/// Makes one zeroed buffer: `(label, bytes, kind)`. Each caller passes its
/// own (an engine's `create_buffer`, a scratch set that frees on drop, a
/// counter of the bytes a trainer holds).
pub type Make<'a> = dyn FnMut(&str, u64, BufferKind) -> Result<BufferId> + 'a;

/// One env set: `N` envs of `K` agents.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EnvBuffers {
    /// Uniform `EnvParams`.
    pub envp: BufferId,
    /// Uniform `[K]` `AgentParams`.
    pub agents: BufferId,
    /// `[N]` `EnvState`.
    pub env_state: BufferId,
    /// `[N][2][map_words]` free and reachable cells.
    pub maps: BufferId,
    /// `[N]` `EpisodeStats`.
    pub ep_stats: BufferId,
    /// `[file_maps][map_words]` the map file's maps (one word when there are none).
    pub map_bank: BufferId,
}

/// Bytes of each per-env buffer of `n` envs built for `d`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct EnvBytes {
    pub env_state: u64,
    pub maps: u64,
    pub ep_stats: u64,
}

impl EnvBytes {
    pub fn of(d: &ShaderDims, n: u32) -> Self {
        let n = n as u64;
        EnvBytes {
            env_state: n * size_of::<EnvState>() as u64,
            maps: n * 2 * d.map_words() as u64 * 4,
            ep_stats: n * size_of::<EpisodeStats>() as u64,
        }
    }
}

impl EnvBuffers {
    /// `n` envs of `agents` agents for kernels built for `d`, with a bank of
    /// `bank_words` words (see [`bank_words`]).
    pub fn create(
        make: &mut Make,
        d: &ShaderDims,
        n: u32,
        agents: u32,
        bank_words: usize,
    ) -> Result<Self> {
        let bytes = EnvBytes::of(d, n);
        Ok(EnvBuffers {
            envp: make("envp", size_of::<EnvParams>() as u64, BufferKind::Uniform)?,
            agents: make(
                "agents",
                agents as u64 * size_of::<AgentParams>() as u64,
                BufferKind::Uniform,
            )?,
            env_state: make("env_state", bytes.env_state, BufferKind::Storage)?,
            maps: make("maps", bytes.maps, BufferKind::Storage)?,
            ep_stats: make("ep_stats", bytes.ep_stats, BufferKind::Storage)?,
            map_bank: make(
                "map_bank",
                bank_words.max(1) as u64 * 4,
                BufferKind::Storage,
            )?,
        })
    }

    /// Every buffer of the set.
    pub fn ids(&self) -> [BufferId; 6] {
        [
            self.envp,
            self.agents,
            self.env_state,
            self.maps,
            self.ep_stats,
            self.map_bank,
        ]
    }
}

/// A bank buffer's contents: the maps, or one word when there are none
/// (a binding cannot be empty).
pub fn bank_words(bank: &[u32]) -> &[u32] {
    if bank.is_empty() {
        &[0]
    } else {
        bank
    }
}
