//! Twin of `shaders/gae_loop.wgsl`: the per-env reverse loop.

use super::gae::gae_coefficients;
use super::Shared;
use crate::layout::{GaeParams, Transition};
use rayon::prelude::*;

pub fn main(
    p: &GaeParams,
    transitions: &[Transition],
    last_value: &[f32],
    adv_ret: &Shared<[f32; 2]>,
    env: usize,
) {
    let (n, t_len) = (p.n_envs as usize, p.rollout_len as usize);
    let mut adv = 0.0f32;
    for k in 0..t_len {
        let t = t_len - 1 - k;
        let (a, b) = gae_coefficients(p, transitions, last_value, env, t);
        adv = b + a * adv;
        let i = t * n + env;
        adv_ret.set(i, [adv, adv + transitions[i].value]);
    }
}

/// Bindings as in the WGSL: gaep, transitions, last_value, adv_ret.
pub fn run(b: &mut [&mut [u32]]) {
    let [gaep, transitions, last_value, adv_ret] = b else {
        panic!("gae_loop takes 4 bindings")
    };
    let p: GaeParams = super::uniform(gaep);
    let transitions: &[Transition] = super::view(transitions);
    let last_value: &[f32] = super::view(last_value);
    let out = Shared::new(super::view_mut::<[f32; 2]>(adv_ret));
    (0..p.n_envs as usize)
        .into_par_iter()
        .for_each(|env| main(&p, transitions, last_value, &out, env));
}
