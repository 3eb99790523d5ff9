//! Twin of `shaders/act.wgsl`.

use super::{mlp, Shared};
use crate::engine::layout::ActParams;
use crate::engine::shaders::{ShaderDims, MAX_OBS_DIM};
use rayon::prelude::*;

#[allow(clippy::too_many_arguments)]
pub fn main(
    d: &ShaderDims,
    p: &ActParams,
    params: &[f32],
    b: usize,
    obs_in: &[f32],
    uniforms: &[f32],
    actions: &Shared<u32>,
    logps: &Shared<f32>,
) {
    let (od, na) = (d.obs_dim() as usize, d.n_actions as usize);
    let mut x = [0.0f32; MAX_OBS_DIM];
    for k in 0..od {
        x[k] = obs_in[b * od + k];
    }
    let (mut h1, mut h2) = ([0.0f32; 64], [0.0f32; 64]);
    let mut logp = [0.0f32; 4];
    mlp::trunk_forward(d, params, 0, &x, &mut h1, &mut h2);
    mlp::actor_head(d, params, 0, &h2, &mut logp[..na]);
    mlp::log_softmax(&mut logp[..na]);
    let mut action = mlp::sample_action(&logp[..na], uniforms[b]);
    if p.greedy == 1 {
        action = mlp::greedy_action(&logp[..na]);
    }
    actions.set(b, action);
    logps.set(b, logp[action as usize]);
}

/// The kernel over buffers in the order of [`crate::engine::bindings::ActBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [actp, params, obs_in, uniforms, actions, logps] = b else {
        unreachable!("act takes 6 bindings, as super::dispatch checked")
    };
    let p: ActParams = super::uniform(actp);
    let params: &[f32] = super::view(params);
    let obs_in: &[f32] = super::view(obs_in);
    let uniforms: &[f32] = super::view(uniforms);
    let actions = Shared::new(super::view_mut::<u32>(actions));
    let logps = Shared::new(super::view_mut::<f32>(logps));
    (0..p.n_obs as usize)
        .into_par_iter()
        .for_each(|i| main(d, &p, params, i, obs_in, uniforms, &actions, &logps));
}
