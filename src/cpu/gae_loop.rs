//! Twin of `shaders/gae_loop.wgsl`: the per-env reverse loop.

use super::gae::{gae_coefficients, GaeBindings};
use super::Shared;
use crate::engine::layout::{AgentParams, GaeParams, Transition};
use rayon::prelude::*;

pub fn main(
    p: &GaeParams,
    agents: &[AgentParams],
    transitions: &[Transition],
    last_value: &[f32],
    adv_ret: &Shared<[f32; 2]>,
    env: usize,
) {
    let (n, t_len) = (p.n_envs as usize, p.rollout_len as usize);
    let mut adv = 0.0f32;
    for k in 0..t_len {
        let t = t_len - 1 - k;
        let (a, b) = gae_coefficients(p, agents, transitions, last_value, env, t);
        adv = b + a * adv;
        let i = t * n + env;
        adv_ret.set(i, [adv, adv + transitions[i].value]);
    }
}

/// The kernel over buffers in the order of [`crate::engine::bindings::GaeBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(b: &mut [&mut [u32]]) {
    let g = GaeBindings::new(b);
    (0..g.p.n_envs as usize)
        .into_par_iter()
        .for_each(|env| main(&g.p, g.agents, g.transitions, g.last_value, &g.out, env));
}
