//! Twin of `shaders/gru_forward.wgsl`: each env's steps `t_begin..t_end`
//! through [`super::gru`], from the state the kernel enters the range with.

use super::gru::{sequence_forward, GruLayout};
use super::Shared;
use crate::engine::layout::GruParams;
use crate::engine::shaders::ShaderDims;
use rayon::prelude::*;

/// Env `env`'s steps of the dispatch, run as a sequence of their own that
/// enters from `h_in`, the state the kernel reads (h0 at the sequence's
/// first step, else the state after step `t_begin - 1`):
/// [`sequence_forward`] zeroes it where the range's first step starts an
/// episode, as the kernel does, and computes every step as the whole
/// sequence would.
pub fn main(
    l: &GruLayout,
    p: &GruParams,
    params: &[f32],
    h_in: &[f32],
    obs: &[f32],
    starts: &[u32],
    outputs: &Shared<f32>,
    hs: &Shared<f32>,
    env: usize,
) {
    let (n, steps) = (p.n_envs as usize, p.t_begin as usize..p.t_end as usize);
    let len = steps.len();
    let mut o = Vec::with_capacity(len * l.obs);
    let mut s = Vec::with_capacity(len);
    for t in steps.clone() {
        let i = t * n + env;
        o.extend_from_slice(&obs[i * l.obs..(i + 1) * l.obs]);
        s.push(starts[i]);
    }
    let mut out = vec![0.0f32; len * l.out];
    let mut h = vec![0.0f32; len * l.h2];
    sequence_forward(l, params, h_in, &o, &s, &mut out, &mut h)
        .expect("the contract checked the shapes");
    for (k, t) in steps.enumerate() {
        let i = t * n + env;
        outputs.write(i * l.out, &out[k * l.out..(k + 1) * l.out]);
        hs.write(i * l.h2, &h[k * l.h2..(k + 1) * l.h2]);
    }
}

/// The kernel over buffers in the order of [`crate::engine::bindings::GruForwardBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [grup, params, h0, obs, starts, outputs, hs] = b else {
        unreachable!("gru_forward takes 7 bindings, as super::dispatch checked")
    };
    let p: GruParams = super::uniform(grup);
    let l = GruLayout::of_dims(d);
    let (n, h2) = (p.n_envs as usize, l.h2);
    let params = &super::view::<f32>(params)[..l.n_params()];
    let obs: &[f32] = super::view(obs);
    let starts: &[u32] = super::view(starts);
    // The states entering the range, read before any env writes its steps.
    let h_in: Vec<f32> = if p.t_begin == 0 {
        super::view::<f32>(h0)[..n * h2].to_vec()
    } else {
        let at = (p.t_begin as usize - 1) * n * h2;
        super::view::<f32>(hs)[at..at + n * h2].to_vec()
    };
    let outputs = Shared::new(super::view_mut::<f32>(outputs));
    let hs = Shared::new(super::view_mut::<f32>(hs));
    (0..n).into_par_iter().for_each(|env| {
        let h = &h_in[env * h2..(env + 1) * h2];
        main(&l, &p, params, h, obs, starts, &outputs, &hs, env)
    });
}
