//! `adv_stats` on the lane engine: each minibatch's sample indices drawn W
//! positions at a time ([`super::order::Samples`]) once, where the twin
//! draws each twice (once a pass), then the twin's sums over them in the
//! twin's order, so the bits are the twin's.

use super::order::Samples;
use super::width::{self, Width};
use crate::cpu::adv_stats::{minibatch_norm, minibatch_of};
use crate::cpu::shuffle::Shuffle;
use crate::engine::layout::GradParams;
use rayon::prelude::*;

/// The kernel over its bindings ([`crate::engine::bindings::AdvStatsBindings`], checked) at `width`.
pub(crate) fn run(w: Width, b: &mut [&mut [u32]]) {
    let [gradp, keys, adv_ret, adv_norm] = b else {
        unreachable!("adv_stats takes 4 bindings, as the dispatch checked")
    };
    let p: GradParams = crate::cpu::uniform(gradp);
    let keys: &[u32] = keys;
    let adv_ret: &[[f32; 2]] = crate::cpu::view(adv_ret);
    let out: &mut [[f32; 2]] = crate::cpu::view_mut(adv_norm);
    out[..(p.agents * p.minibatches) as usize]
        .par_iter_mut()
        .enumerate()
        .for_each(|(wg, o)| {
            SAMPLES.with_borrow_mut(|samples| {
                let (agent, start) = minibatch_of(&p, wg);
                samples.resize(p.mb_size as usize, 0u32);
                width::run(
                    w,
                    Samples {
                        p: &p,
                        order: Shuffle::new(keys[agent], p.batch),
                        agent: agent as u32,
                        first: start as u32,
                        out: samples,
                    },
                );
                *o = minibatch_norm(&p, adv_ret, |i| samples[i] as usize);
            })
        });
}

thread_local! {
    /// A minibatch's sample indices, kept by each thread from one call to the
    /// next: a fresh vector of a minibatch's indices each call costs as much
    /// in first-touch page faults as drawing them.
    static SAMPLES: std::cell::RefCell<Vec<u32>> = const { std::cell::RefCell::new(Vec::new()) };
}
