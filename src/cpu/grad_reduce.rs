//! Twin of `shaders/grad_reduce.wgsl`: each entry summed over the blocks'
//! partial rows in the kernel's order (strided partials, then a tree).

use crate::engine::consts::REDUCE_THREADS;
use crate::engine::layout::GradParams;
use crate::engine::shaders::ShaderDims;
use rayon::prelude::*;

/// Workgroup `wg`: agent `wg / row`, its entry `wg % row`.
pub fn workgroup(p: &GradParams, partials: &[f32], row: usize, wg: usize) -> f32 {
    let agent = wg / row;
    let e = wg - agent * row;
    let first = agent * p.n_blocks as usize;
    let mut sums = [0.0f32; REDUCE_THREADS];
    for (j, s) in sums.iter_mut().enumerate() {
        let mut acc = 0.0f32;
        for b in (j..p.n_blocks as usize).step_by(REDUCE_THREADS) {
            acc += partials[(first + b) * row + e];
        }
        *s = acc;
    }
    let mut stride = REDUCE_THREADS / 2;
    while stride > 0 {
        for j in 0..stride {
            sums[j] += sums[j + stride];
        }
        stride /= 2;
    }
    sums[0]
}

/// The kernel over buffers in the order of [`crate::engine::bindings::GradReduceBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [gradp, partials, grad_out] = b else {
        unreachable!("grad_reduce takes 3 bindings, as super::dispatch checked")
    };
    let p: GradParams = super::uniform(gradp);
    let row = d.grad_row();
    let partials: &[f32] = super::view(partials);
    let out: &mut [f32] = super::view_mut(grad_out);
    out[..p.agents as usize * row]
        .par_iter_mut()
        .enumerate()
        .for_each(|(e, o)| *o = workgroup(&p, partials, row, e));
}
