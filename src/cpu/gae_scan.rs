//! Twin of `shaders/gae_scan.wgsl`: the time-parallel reverse scan, one
//! workgroup per env, its SCAN_THREADS invocations run one after another
//! between barriers.

use super::gae::{gae_coefficients, GaeBindings};
use super::Shared;
use crate::engine::consts::SCAN_THREADS;
use crate::engine::layout::{AgentParams, GaeParams, Transition};
use rayon::prelude::*;

pub fn workgroup(
    p: &GaeParams,
    agents: &[AgentParams],
    transitions: &[Transition],
    last_value: &[f32],
    adv_ret: &Shared<[f32; 2]>,
    env: usize,
) {
    let (n, t_len) = (p.n_envs as usize, p.rollout_len as usize);
    let chunk = t_len.div_ceil(SCAN_THREADS);
    let range = |j: usize| {
        let begin = (j * chunk).min(t_len);
        (begin, (begin + chunk).min(t_len))
    };
    let mut folds = [(1.0f32, 0.0f32); SCAN_THREADS];
    for (j, fold) in folds.iter_mut().enumerate() {
        let (begin, end) = range(j);
        for t in (begin..end).rev() {
            let (a, b) = gae_coefficients(p, agents, transitions, last_value, env, t);
            *fold = (a * fold.0, a * fold.1 + b);
        }
    }
    let mut d = 1;
    while d < SCAN_THREADS {
        let before = folds;
        for j in 0..SCAN_THREADS {
            if j + d < SCAN_THREADS {
                let (c, later) = (before[j], before[j + d]);
                folds[j] = (c.0 * later.0, c.0 * later.1 + c.1);
            }
        }
        d *= 2;
    }
    for j in 0..SCAN_THREADS {
        let mut adv = if j + 1 < SCAN_THREADS {
            folds[j + 1].1
        } else {
            0.0
        };
        let (begin, end) = range(j);
        for t in (begin..end).rev() {
            let (a, b) = gae_coefficients(p, agents, transitions, last_value, env, t);
            adv = b + a * adv;
            let i = t * n + env;
            adv_ret.set(i, [adv, adv + transitions[i].value]);
        }
    }
}

/// The kernel over buffers in the order of [`crate::engine::bindings::GaeBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(b: &mut [&mut [u32]]) {
    let g = GaeBindings::new(b);
    (0..g.p.n_envs as usize)
        .into_par_iter()
        .for_each(|env| workgroup(&g.p, g.agents, g.transitions, g.last_value, &g.out, env));
}
