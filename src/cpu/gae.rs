//! Twin of `shaders/shared/gae.wgsl`: one GAE step as an affine map
//! A_t = b_t + a_t * A_{t+1}; returns (a_t, b_t).

use super::Shared;
use crate::engine::consts::{FLAG_TERMINATED, FLAG_TRUNCATED};
use crate::engine::layout::{AgentParams, GaeParams, Transition};

pub fn gae_coefficients(
    p: &GaeParams,
    agents: &[AgentParams],
    transitions: &[Transition],
    last_value: &[f32],
    env: usize,
    t: usize,
) -> (f32, f32) {
    let n = p.n_envs as usize;
    let tr = transitions[t * n + env];
    let terminated = tr.flags & FLAG_TERMINATED != 0;
    let truncated = tr.flags & FLAG_TRUNCATED != 0;
    let mut next_value = if truncated {
        if p.bootstrap_truncation == 1 {
            tr.boot_value
        } else {
            0.0
        }
    } else if t + 1 == p.rollout_len as usize {
        last_value[env]
    } else {
        transitions[(t + 1) * n + env].value
    };
    if terminated {
        next_value = 0.0;
    }
    let agent = &agents[env / p.envs_per_agent as usize];
    let delta = tr.reward + agent.gamma * next_value - tr.value;
    let a = if terminated || truncated {
        0.0
    } else {
        agent.gamma * agent.lambda
    };
    (a, delta)
}

/// The bindings both GAE kernels declare: gaep, transitions, last_value, adv_ret, agents.
pub struct GaeBindings<'a> {
    pub p: GaeParams,
    pub agents: &'a [AgentParams],
    pub transitions: &'a [Transition],
    pub last_value: &'a [f32],
    pub out: Shared<'a, [f32; 2]>,
}

impl<'a> GaeBindings<'a> {
    pub(crate) fn new(b: &'a mut [&mut [u32]]) -> Self {
        let [gaep, transitions, last_value, adv_ret, agents] = b else {
            unreachable!("the GAE kernels take 5 bindings, as super::dispatch checked")
        };
        GaeBindings {
            p: super::uniform(gaep),
            agents: super::view(agents),
            transitions: super::view(transitions),
            last_value: super::view(last_value),
            out: Shared::new(super::view_mut::<[f32; 2]>(adv_ret)),
        }
    }
}
