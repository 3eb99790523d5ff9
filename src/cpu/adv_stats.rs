//! Twin of `shaders/adv_stats.wgsl`: per-minibatch advantage mean and
//! 1/(std + 1e-8), summed in the kernel's order (strided partials, then a tree).

use super::shuffle::Shuffle;
use crate::engine::consts::ADV_STATS_THREADS;
use crate::engine::layout::GradParams;
use rayon::prelude::*;

fn tree_sum(sums: &mut [f32; ADV_STATS_THREADS]) -> f32 {
    let mut stride = ADV_STATS_THREADS / 2;
    while stride > 0 {
        for j in 0..stride {
            sums[j] += sums[j + stride];
        }
        stride /= 2;
    }
    sums[0]
}

/// Workgroup `wg`: agent `wg / minibatches`, its minibatch `wg % minibatches`.
pub fn workgroup(p: &GradParams, keys: &[u32], adv_ret: &[[f32; 2]], wg: usize) -> [f32; 2] {
    let (agent, start) = minibatch_of(p, wg);
    let order = Shuffle::new(keys[agent], p.batch);
    minibatch_norm(p, adv_ret, |i| {
        order.sample_at(p, agent as u32, (start + i) as u32) as usize
    })
}

/// Workgroup `wg`'s agent and the first position of its minibatch.
pub(crate) fn minibatch_of(p: &GradParams, wg: usize) -> (usize, usize) {
    let agent = wg / p.minibatches as usize;
    let m = wg - agent * p.minibatches as usize;
    (agent, m * p.mb_size as usize)
}

/// The workgroup's sums over its minibatch, whose i-th sample is `sample(i)`.
pub(crate) fn minibatch_norm(
    p: &GradParams,
    adv_ret: &[[f32; 2]],
    sample: impl Fn(usize) -> usize,
) -> [f32; 2] {
    let mb = p.mb_size as usize;
    let mut sums = [0.0f32; ADV_STATS_THREADS];
    for (j, s) in sums.iter_mut().enumerate() {
        let mut acc = 0.0f32;
        for i in (j..mb).step_by(ADV_STATS_THREADS) {
            acc += adv_ret[sample(i)][0];
        }
        *s = acc;
    }
    let mean = tree_sum(&mut sums) * p.inv_mb;
    for (j, s) in sums.iter_mut().enumerate() {
        let mut acc = 0.0f32;
        for i in (j..mb).step_by(ADV_STATS_THREADS) {
            let d = adv_ret[sample(i)][0] - mean;
            acc += d * d;
        }
        *s = acc;
    }
    let sq = tree_sum(&mut sums);
    let var_unbiased = sq / (p.mb_size.max(2) - 1) as f32;
    [mean, 1.0 / (var_unbiased.sqrt() + 1e-8)]
}

/// The kernel over buffers in the order of [`crate::engine::bindings::AdvStatsBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(b: &mut [&mut [u32]]) {
    let [gradp, keys, adv_ret, adv_norm] = b else {
        unreachable!("adv_stats takes 4 bindings, as super::dispatch checked")
    };
    let p: GradParams = super::uniform(gradp);
    let keys: &[u32] = keys;
    let adv_ret: &[[f32; 2]] = super::view(adv_ret);
    let out: &mut [[f32; 2]] = super::view_mut(adv_norm);
    // The GPU's workgroups past the last agent's minibatches return at once.
    out[..(p.agents * p.minibatches) as usize]
        .par_iter_mut()
        .enumerate()
        .for_each(|(m, o)| *o = workgroup(&p, keys, adv_ret, m));
}
