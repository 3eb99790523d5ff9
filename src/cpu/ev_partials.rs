//! Twin of `shaders/ev_partials.wgsl`.

use crate::engine::consts::{EV_GROUPS, EV_THREADS};
use crate::engine::layout::{agent_sample, GaeParams, Transition};
use rayon::prelude::*;

/// Workgroup `wg`: agent `wg / EV_GROUPS`, its group `wg % EV_GROUPS`.
pub fn workgroup(
    p: &GaeParams,
    transitions: &[Transition],
    adv_ret: &[[f32; 2]],
    wg: usize,
) -> [f32; 4] {
    let agent = wg / EV_GROUPS;
    let g = wg - agent * EV_GROUPS;
    let n = (p.envs_per_agent * p.rollout_len) as usize;
    let mut sums = [[0.0f32; 4]; EV_THREADS];
    for (j, s) in sums.iter_mut().enumerate() {
        let mut acc = [0.0f32; 4];
        for i in (g * EV_THREADS + j..n).step_by(EV_GROUPS * EV_THREADS) {
            let k = agent_sample(agent as u32, i as u32, p.n_envs, p.envs_per_agent) as usize;
            let y = adv_ret[k][1];
            let e = y - transitions[k].value;
            for (a, v) in acc.iter_mut().zip([y, y * y, e, e * e]) {
                *a += v;
            }
        }
        *s = acc;
    }
    let mut stride = EV_THREADS / 2;
    while stride > 0 {
        for j in 0..stride {
            for k in 0..4 {
                sums[j][k] += sums[j + stride][k];
            }
        }
        stride /= 2;
    }
    sums[0]
}

/// The kernel over buffers in the order of [`crate::engine::bindings::EvPartialsBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &crate::engine::shaders::ShaderDims, b: &mut [&mut [u32]]) {
    let [gaep, transitions, adv_ret, ev_out] = b else {
        unreachable!("ev_partials takes 4 bindings, as super::dispatch checked")
    };
    let p: GaeParams = super::uniform(gaep);
    let transitions: &[Transition] = super::view(transitions);
    let adv_ret: &[[f32; 2]] = super::view(adv_ret);
    let out: &mut [[f32; 4]] = super::view_mut(ev_out);
    // The GPU's workgroups past the last agent's groups return at once.
    out[..d.agents as usize * EV_GROUPS]
        .par_iter_mut()
        .enumerate()
        .for_each(|(g, o)| *o = workgroup(&p, transitions, adv_ret, g));
}
