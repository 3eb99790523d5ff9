//! Twin of `shaders/gru_backward.wgsl`: each env's steps `t_begin..t_end`,
//! newest first, through [`super::gru::sequence_backward_chunk`], the
//! gradient carried in `dh` and added into the env's row of `grad`.

use super::gru::{sequence_backward_chunk, GruLayout};
use crate::engine::layout::GruParams;
use crate::engine::shaders::ShaderDims;
use rayon::prelude::*;

/// The `[T][N]` buffers the kernel reads.
pub struct Sequences<'a> {
    pub h0: &'a [f32],
    pub obs: &'a [f32],
    pub starts: &'a [u32],
    pub hs: &'a [f32],
    pub d_outputs: &'a [f32],
}

/// Env `env`'s steps of the dispatch, run as a sequence of their own that
/// enters from the state the kernel reads (h0 at the sequence's first step,
/// else the state after step `t_begin - 1`): the chunk computes every step
/// as the whole sequence would, so its terms and carry are the same bits.
/// `dh [h2]` and `grad [n_params]` are the env's own.
pub fn main(
    l: &GruLayout,
    p: &GruParams,
    params: &[f32],
    b: &Sequences,
    dh: &mut [f32],
    grad: &mut [f32],
    env: usize,
) {
    let (n, steps) = (p.n_envs as usize, p.t_begin as usize..p.t_end as usize);
    let len = steps.len();
    let h_in = if steps.start == 0 {
        &b.h0[env * l.h2..(env + 1) * l.h2]
    } else {
        let at = ((steps.start - 1) * n + env) * l.h2;
        &b.hs[at..at + l.h2]
    };
    let (mut o, mut s) = (Vec::with_capacity(len * l.obs), Vec::with_capacity(len));
    let (mut h, mut dy) = (
        Vec::with_capacity(len * l.h2),
        Vec::with_capacity(len * l.out),
    );
    for t in steps {
        let i = t * n + env;
        o.extend_from_slice(&b.obs[i * l.obs..(i + 1) * l.obs]);
        s.push(b.starts[i]);
        h.extend_from_slice(&b.hs[i * l.h2..(i + 1) * l.h2]);
        dy.extend_from_slice(&b.d_outputs[i * l.out..(i + 1) * l.out]);
    }
    let mut scratch = vec![0.0f32; l.backward_scratch_len()];
    sequence_backward_chunk(
        l,
        params,
        h_in,
        &o,
        &s,
        &h,
        &dy,
        0..len,
        dh,
        &mut scratch,
        grad,
    )
    .expect("the contract checked the shapes");
}

/// The kernel over buffers in the order of [`crate::engine::bindings::GruBackwardBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [grup, params, h0, obs, starts, hs, d_outputs, dh, grad] = b else {
        unreachable!("gru_backward takes 9 bindings, as super::dispatch checked")
    };
    let p: GruParams = super::uniform(grup);
    let l = GruLayout::of_dims(d);
    let (n, np) = (p.n_envs as usize, l.n_params());
    let params = &super::view::<f32>(params)[..np];
    let seq = Sequences {
        h0: super::view(h0),
        obs: super::view(obs),
        starts: super::view(starts),
        hs: super::view(hs),
        d_outputs: super::view(d_outputs),
    };
    // Each env owns its rows of the carry and of the gradient.
    let dh = &mut super::view_mut::<f32>(dh)[..n * l.h2];
    let grad = &mut super::view_mut::<f32>(grad)[..n * np];
    dh.par_chunks_mut(l.h2)
        .zip(grad.par_chunks_mut(np))
        .enumerate()
        .for_each(|(env, (dh, grad))| main(&l, &p, params, &seq, dh, grad, env));
}
