//! `grad_reduce` for the lane engine: the twin's sums
//! (`super::super::grad_reduce`), read row by row.
//!
//! The twin, like the WGSL, gives each entry of the gradient row its own
//! workgroup, which walks one column of the blocks' partial rows: a cache
//! miss per block and entry. Here a task takes a run of consecutive entries
//! and walks the partial rows in block order, adding block b into the
//! entries' strided sum b % REDUCE_THREADS, then runs the same tree over the
//! strided sums. Each entry's sum sees the same operands in the same order,
//! so the bits are the twin's, and the loads are sequential and vectorise.

use crate::engine::consts::REDUCE_THREADS;
use crate::engine::layout::GradParams;
use crate::engine::shaders::ShaderDims;
use rayon::prelude::*;

/// Consecutive entries of a row one task sums.
const RUN: usize = 64;

/// The kernel over buffers in the order of [`crate::engine::bindings::GradReduceBindings`], checked.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [gradp, partials, grad_out] = b else {
        unreachable!("grad_reduce takes 3 bindings, as super::super::dispatch checked")
    };
    let p: GradParams = crate::cpu::uniform(gradp);
    let row = d.grad_row();
    let n_blocks = p.n_blocks as usize;
    let partials: &[f32] = crate::cpu::view(partials);
    let out: &mut [f32] = crate::cpu::view_mut(grad_out);
    out[..p.agents as usize * row]
        .par_chunks_mut(row)
        .enumerate()
        .for_each(|(agent, out_row)| {
            let rows = &partials[agent * n_blocks * row..(agent + 1) * n_blocks * row];
            out_row
                .par_chunks_mut(RUN)
                .enumerate()
                .for_each(|(c, out)| sum_run(rows, row, c * RUN, out));
        });
}

/// Entries `e0..e0 + out.len()` of one agent's gradient, from its blocks' `rows`.
fn sum_run(rows: &[f32], row: usize, e0: usize, out: &mut [f32]) {
    let n = out.len();
    let mut sums = [[0.0f32; RUN]; REDUCE_THREADS];
    for (b, partial) in rows.chunks_exact(row).enumerate() {
        let s = &mut sums[b % REDUCE_THREADS][..n];
        for (acc, &x) in s.iter_mut().zip(&partial[e0..e0 + n]) {
            *acc += x;
        }
    }
    let mut stride = REDUCE_THREADS / 2;
    while stride > 0 {
        let (low, high) = sums.split_at_mut(stride);
        for (a, b) in low.iter_mut().zip(high.iter()) {
            for (x, y) in a[..n].iter_mut().zip(&b[..n]) {
                *x += y;
            }
        }
        stride /= 2;
    }
    out.copy_from_slice(&sums[0][..n]);
}
