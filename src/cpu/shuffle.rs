//! Twin of `shaders/shared/shuffle.wgsl`: an epoch's sample order as a keyed
//! bijection of `[0, n)`, four Feistel rounds of `pcg_hash` over the smallest
//! domain of 2^2h indices that holds n, cycle-walked back into `[0, n)`.

use super::rng::{pcg_hash, rng_key};

/// One epoch's order of `n` samples, drawn by [`Shuffle::index`].
#[derive(Clone, Copy, Debug)]
pub struct Shuffle {
    n: u32,
    half_bits: u32,
    mask: u32,
    keys: [u32; 4],
}

impl Shuffle {
    /// WGSL: `shuffle_new`.
    pub fn new(key: u32, n: u32) -> Self {
        let bits = 32 - (n.max(2) - 1).leading_zeros();
        let h = (bits + 1) / 2;
        let k0 = pcg_hash(key);
        let k1 = pcg_hash(k0);
        let k2 = pcg_hash(k1);
        let k3 = pcg_hash(k2);
        Shuffle {
            n,
            half_bits: h,
            mask: (1 << h) - 1,
            keys: [k0, k1, k2, k3],
        }
    }

    /// WGSL: `shuffle_index`, position `i` (below n) of the order.
    #[inline]
    pub fn index(&self, i: u32) -> u32 {
        debug_assert!(i < self.n, "position {i} of an order of {}", self.n);
        let [k0, k1, k2, k3] = self.keys;
        let mut x = i;
        loop {
            let mut l = x >> self.half_bits;
            let mut r = x & self.mask;
            l ^= pcg_hash(r ^ k0) & self.mask;
            r ^= pcg_hash(l ^ k1) & self.mask;
            l ^= pcg_hash(r ^ k2) & self.mask;
            r ^= pcg_hash(l ^ k3) & self.mask;
            x = (l << self.half_bits) | r;
            if x < self.n {
                return x;
            }
        }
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
