//! Twin of `shaders/env_reset.wgsl`.

use super::env::Env;
use crate::engine::consts::DRAW_OFFSET;
use crate::engine::layout::{AgentParams, EnvParams, EnvState};
use crate::engine::shaders::ShaderDims;
use rayon::prelude::*;

pub fn main(
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    env: u32,
    state: &mut EnvState,
    map: &mut [u32],
    bank: &[u32],
) {
    let mut e = Env {
        p,
        agents,
        d,
        env,
        map,
        bank,
    };
    let mut s = EnvState::default();
    e.env_reset(&mut s, 0);
    s.step = e.env_rand(0xFFFF_FFFF, 0, DRAW_OFFSET) % p.max_steps;
    s.counted = 0;
    *state = s;
}

/// The kernel over buffers in the order of [`crate::engine::bindings::EnvResetBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [envp, env_state, maps, bank, agents] = b else {
        unreachable!("env_reset takes 5 bindings, as super::dispatch checked")
    };
    let bank: &[u32] = bank;
    let agents: &[AgentParams] = super::view(agents);
    let p: EnvParams = super::uniform(envp);
    let n = p.n_envs as usize;
    let states: &mut [EnvState] = super::view_mut(env_state);
    let mw = 2 * d.map_words() as usize;
    states[..n]
        .par_iter_mut()
        .zip(maps.par_chunks_mut(mw))
        .enumerate()
        .for_each(|(env, (s, map))| {
            main(d, &p, agents, env as u32, s, map, bank);
        });
}
