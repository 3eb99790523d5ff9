//! A run of positions of an epoch's sample order, W positions at a time
//! ([`Shuffle::index_lanes`]), as indices into the `[T][N]` buffers: the
//! twins' `Shuffle::index` and `agent_sample`, value for value.

use super::width::LaneFn;
use crate::cpu::shuffle::Shuffle;
use crate::engine::layout::{agent_sample, GradParams};

/// Fills `out` with the samples at positions `first..first + out.len()` of
/// `agent`'s order.
pub(crate) struct Samples<'a> {
    pub p: &'a GradParams,
    pub order: Shuffle,
    pub agent: u32,
    pub first: u32,
    pub out: &'a mut [u32],
}

impl LaneFn for Samples<'_> {
    type Out = ();
    #[inline(always)]
    fn call<const W: usize>(self) {
        let (p, agent) = (self.p, self.agent);
        // One agent's envs filling the buffers: agent_sample is the identity,
        // and skipping its division per lane is most of the cost here.
        let identity = agent == 0 && p.n_envs == p.envs_per_agent;
        for (c, chunk) in self.out.chunks_mut(W).enumerate() {
            let at = self.first + (c * W) as u32;
            let idx = self.order.index_lanes::<W>(at, chunk.len());
            for (o, i) in chunk.iter_mut().zip(idx) {
                *o = if identity {
                    i
                } else {
                    agent_sample(agent, i, p.n_envs, p.envs_per_agent)
                };
            }
        }
    }
}
