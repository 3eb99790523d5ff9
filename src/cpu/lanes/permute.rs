//! The minibatch order: a counter-based permutation of the batch, computed
//! index by index from (seed, update, epoch), so that it is drawn on threads
//! and in lanes instead of by a serial Fisher-Yates pass on the host.

use super::width::{self, LaneFn, Width};
use crate::cpu::rng::{pcg_hash, rng_key};
use rayon::prelude::*;

/// Feistel rounds: four make a pseudo-random permutation of a good round
/// function (Luby-Rackoff); the PCG hash is one.
const ROUNDS: usize = 4;
/// Indices per rayon task.
const TASK: usize = 16384;

/// The round keys and domain of one epoch's permutation.
#[derive(Clone, Copy, Debug)]
pub struct PermutationKey {
    batch: u32,
    /// Bits of each half of the Feistel domain, 4^half >= batch.
    half: u32,
    rounds: [u32; ROUNDS],
}

impl PermutationKey {
    pub fn new(batch: u32, seed: u32, update: u32, epoch: u32) -> Self {
        let bits = 32 - batch.saturating_sub(1).leading_zeros();
        let base = rng_key(seed ^ 0x5EED_0000, update, epoch, 0x5E_1F);
        PermutationKey {
            batch,
            half: bits.div_ceil(2).max(1),
            rounds: std::array::from_fn(|r| pcg_hash(base ^ r as u32)),
        }
    }

    /// One pass of the Feistel network, a bijection of `0..4^half`.
    #[inline(always)]
    fn feistel(&self, v: u32) -> u32 {
        let mask = (1u32 << self.half) - 1;
        let (mut l, mut r) = (v >> self.half, v & mask);
        for k in self.rounds {
            (l, r) = (r, l ^ (pcg_hash(r ^ k) & mask));
        }
        (l << self.half) | r
    }

    /// Where sample `i` (< batch) goes: the Feistel network walked along its
    /// cycle until it lands inside `0..batch`, which keeps it a bijection of
    /// `0..batch`; the domain is under 4 batch, so the walk takes under 4
    /// passes on average (2 at a power of two with an odd bit count).
    pub fn index(&self, i: u32) -> u32 {
        let mut v = self.feistel(i);
        while v >= self.batch {
            v = self.feistel(v);
        }
        v
    }

    /// Every index, on threads and in lanes (the same values as [`Self::index`]).
    pub fn permutation(&self) -> Vec<u32> {
        let mut out = vec![0u32; self.batch as usize];
        let w = Width::detected();
        out.par_chunks_mut(TASK).enumerate().for_each(|(t, chunk)| {
            width::run(
                w,
                Fill {
                    key: self,
                    start: (t * TASK) as u32,
                    out: chunk,
                },
            )
        });
        out
    }
}

struct Fill<'a> {
    key: &'a PermutationKey,
    start: u32,
    out: &'a mut [u32],
}

impl LaneFn for Fill<'_> {
    type Out = ();
    #[inline(always)]
    fn call<const W: usize>(self) {
        let n = self.out.len();
        let mut at = 0;
        while at < n {
            let len = W.min(n - at);
            // Lanes past the end repeat the last index and are not stored.
            let mut v: [u32; W] =
                std::array::from_fn(|l| self.start + (at + l.min(len - 1)) as u32);
            let mut got = [0u32; W];
            let mut done = [false; W];
            loop {
                for x in v.iter_mut() {
                    *x = self.key.feistel(*x);
                }
                let mut all = true;
                for l in 0..W {
                    let now = !done[l] & (v[l] < self.key.batch);
                    got[l] = if now { v[l] } else { got[l] };
                    done[l] |= now;
                    all &= done[l];
                }
                if all {
                    break;
                }
            }
            self.out[at..at + len].copy_from_slice(&got[..len]);
            at += len;
        }
    }
}
