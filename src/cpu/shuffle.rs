//! Twin of `shaders/shared/shuffle.wgsl`: an epoch's sample order as a keyed
//! bijection of `[0, n)`, four Feistel rounds of `pcg_hash` over the 2^bits
//! indices that hold n (at least 2^8), cycle-walked back into `[0, n)`.

use super::rng::{pcg_hash, rng_key};
use crate::engine::layout::{agent_sample, GradParams};

/// One epoch's order of `n` samples, drawn by [`Shuffle::index`].
#[derive(Clone, Copy, Debug)]
pub struct Shuffle {
    n: u32,
    low_bits: u32,
    low_mask: u32,
    high_mask: u32,
    keys: [u32; 4],
}

impl Shuffle {
    /// WGSL: `shuffle_new`.
    pub fn new(key: u32, n: u32) -> Self {
        let bits = (32 - (n.max(1) - 1).leading_zeros()).max(8);
        let low = bits / 2;
        let k0 = pcg_hash(key);
        let k1 = pcg_hash(k0);
        let k2 = pcg_hash(k1);
        let k3 = pcg_hash(k2);
        Shuffle {
            n,
            low_bits: low,
            low_mask: (1 << low) - 1,
            high_mask: (1 << (bits - low)) - 1,
            keys: [k0, k1, k2, k3],
        }
    }

    /// The four rounds over the whole domain, one pass of the walk.
    #[inline(always)]
    fn rounds(&self, x: u32) -> u32 {
        let [k0, k1, k2, k3] = self.keys;
        let mut hi = x >> self.low_bits;
        let mut lo = x & self.low_mask;
        hi ^= pcg_hash(lo ^ k0) & self.high_mask;
        lo ^= pcg_hash(hi ^ k1) & self.low_mask;
        hi ^= pcg_hash(lo ^ k2) & self.high_mask;
        lo ^= pcg_hash(hi ^ k3) & self.low_mask;
        (hi << self.low_bits) | lo
    }

    /// WGSL: `shuffle_index`, position `i` (below n) of the order.
    #[inline]
    pub fn index(&self, i: u32) -> u32 {
        debug_assert!(i < self.n, "position {i} of an order of {}", self.n);
        let mut x = i;
        loop {
            x = self.rounds(x);
            if x < self.n {
                return x;
            }
        }
    }

    /// Positions `first..first + count` (count at most W, all below n) at
    /// once, in lanes `0..count`; the lanes past `count` repeat position
    /// `first`. Every lane walks until its own index lands in `[0, n)`, the
    /// lanes that have landed keeping theirs, so each lane gets
    /// [`Shuffle::index`]'s value. Inlined into a lane-engine trampoline
    /// (`lanes::width`), the rounds run in SIMD lanes.
    #[inline(always)]
    pub fn index_lanes<const W: usize>(&self, first: u32, count: usize) -> [u32; W] {
        debug_assert!(count <= W && first as u64 + count as u64 <= self.n as u64);
        let mut x: [u32; W] = std::array::from_fn(|l| first + if l < count { l as u32 } else { 0 });
        let mut walking = [true; W];
        while walking.contains(&true) {
            let next = x.map(|v| self.rounds(v));
            for l in 0..W {
                if walking[l] {
                    x[l] = next[l];
                    walking[l] = next[l] >= self.n;
                }
            }
        }
        x
    }

    /// WGSL: `minibatch_sample` (adv_stats.wgsl; grad.wgsl spells it out):
    /// the `[T][N]` index of the sample at position `i` of `agent`'s order,
    /// the buffers laid out as `p` (`n_envs`, `envs_per_agent`) says.
    #[inline]
    pub fn sample_at(&self, p: &GradParams, agent: u32, i: u32) -> u32 {
        agent_sample(agent, self.index(i), p.n_envs, p.envs_per_agent)
    }

    /// The whole order, position by position (for the host and the tests).
    pub fn order(&self) -> Vec<u32> {
        (0..self.n).map(|i| self.index(i)).collect()
    }
}

/// The key of one epoch's order of one stream's samples: stream 0 is an
/// agent's own run, stream s + 1 shard s of a sharded run. Host code; the
/// kernels read the keys from a buffer.
pub fn epoch_key(seed: u32, stream: u32, update: u32, epoch: u32) -> u32 {
    rng_key(seed ^ 0x5EED_0DE5, stream, update, epoch)
}
