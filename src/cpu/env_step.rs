//! Twin of `shaders/env_step.wgsl`.

use super::env::Env;
use super::Shared;
use crate::engine::consts::FLAG_TRUNCATED;
use crate::engine::layout::{
    AgentParams, EnvParams, EnvState, EpisodeStats, StepRange, Transition,
};
use crate::engine::shaders::{ShaderDims, MAX_OBS_DIM};
use rayon::prelude::*;

#[allow(clippy::too_many_arguments)]
pub fn main(
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    range: &StepRange,
    env: u32,
    state: &mut EnvState,
    map: &mut [u32],
    ep_stats: &mut EpisodeStats,
    actions: &[u32],
    obs_buf: &Shared<f32>,
    transitions: &Shared<Transition>,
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
    let od = d.obs_dim() as usize;
    let mut s = *state;
    let mut stats = if range.t_begin == 0 {
        EpisodeStats::default()
    } else {
        *ep_stats
    };
    let write_obs = |e: &Env, s: &EnvState, i: usize| {
        let mut obs = [0.0f32; MAX_OBS_DIM];
        e.observe(s, &mut obs);
        for k in 0..od {
            obs_buf.set(i * od + k, obs[k]);
        }
    };
    for t in range.t_begin as usize..range.t_end as usize {
        let i = t * p.n_envs as usize + env as usize;
        if range.obs_after == 0 {
            write_obs(&e, &s, i);
        }
        let action = actions[i];
        let r = e.env_step(&mut s, action);
        let mut flags = 0;
        if r.truncated {
            flags = FLAG_TRUNCATED;
            e.env_finish_episode(&mut s, &mut stats);
        }
        // After the auto-reset: the first observation of the next episode.
        if range.obs_after == 1 {
            write_obs(&e, &s, i);
        }
        stats.steps += 1;
        transitions.set(
            i,
            Transition {
                action,
                logp: 0.0,
                value: 0.0,
                reward: r.reward,
                flags,
                boot_value: 0.0,
            },
        );
    }
    *state = s;
    *ep_stats = stats;
}

/// The kernel over buffers in the order of [`crate::engine::bindings::EnvStepBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [envp, env_state, maps, ep_stats, actions, obs, transitions, range, bank, agents] = b
    else {
        unreachable!("env_step takes 10 bindings, as super::dispatch checked")
    };
    let range: StepRange = super::uniform(range);
    let p: EnvParams = super::uniform(envp);
    let n = p.n_envs as usize;
    let states: &mut [EnvState] = super::view_mut(env_state);
    let stats: &mut [EpisodeStats] = super::view_mut(ep_stats);
    let actions: &[u32] = actions;
    let bank: &[u32] = bank;
    let agents: &[AgentParams] = super::view(agents);
    let obs = Shared::new(super::view_mut::<f32>(obs));
    let transitions = Shared::new(super::view_mut::<Transition>(transitions));
    let mw = 2 * d.map_words() as usize;
    states[..n]
        .par_iter_mut()
        .zip(maps.par_chunks_mut(mw))
        .zip(stats.par_iter_mut())
        .enumerate()
        .for_each(|(env, ((s, map), st))| {
            main(
                d,
                &p,
                agents,
                &range,
                env as u32,
                s,
                map,
                st,
                actions,
                &obs,
                &transitions,
                bank,
            )
        });
}
