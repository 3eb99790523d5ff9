//! Twin of `shaders/rollout.wgsl`: the fused rollout, one env per invocation.

use super::env::Env;
use super::mlp::{
    actor_head, critic_value, greedy_action, log_softmax, sample_action, trunk_forward,
};
use super::rng::unit_f32;
use super::Shared;
use crate::engine::consts::{DRAW_ACTION, FLAG_TRUNCATED};
use crate::engine::layout::{
    AgentParams, EnvParams, EnvState, EpisodeStats, StepRange, Transition,
};
use crate::engine::shaders::{ShaderDims, MAX_OBS_DIM};
use rayon::prelude::*;

/// `rollout.wgsl`'s `main`, line for line (hence its length).
#[allow(clippy::too_many_arguments)]
pub fn main(
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    range: &StepRange,
    params: &[f32],
    env: u32,
    state: &mut EnvState,
    map: &mut [u32],
    ep_stats: &mut EpisodeStats,
    obs_buf: &Shared<f32>,
    transitions: &Shared<Transition>,
    last_value: &mut f32,
    bank: &[u32],
) {
    let actor = (env / p.envs_per_agent * d.agent_params()) as usize;
    let critic = actor + d.actor_params() as usize;
    let (od, na) = (d.obs_dim() as usize, d.n_actions as usize);
    let mut e = Env {
        p,
        agents,
        d,
        env,
        map,
        bank,
    };
    let mut s = *state;
    let mut stats = if range.t_begin == 0 {
        EpisodeStats::default()
    } else {
        *ep_stats
    };
    let mut obs = [0.0f32; MAX_OBS_DIM];
    let mut h1 = [0.0f32; 64];
    let mut h2 = [0.0f32; 64];
    let mut logp = [0.0f32; 4];
    for t in range.t_begin as usize..range.t_end as usize {
        let i = t * p.n_envs as usize + env as usize;
        e.observe(&s, &mut obs);
        for k in 0..od {
            obs_buf.set(i * od + k, obs[k]);
        }
        trunk_forward(d, params, actor, &obs, &mut h1, &mut h2);
        actor_head(d, params, actor, &h2, &mut logp);
        log_softmax(&mut logp[..na]);
        let u = unit_f32(e.env_rand(s.episode, s.step, DRAW_ACTION));
        let action = if range.greedy == 1 {
            greedy_action(&logp[..na])
        } else {
            sample_action(&logp[..na], u)
        };
        let value = critic_value(d, params, critic, &obs);
        let r = e.env_step(&mut s, action);
        let mut flags = 0;
        let mut boot_value = 0.0;
        if r.truncated {
            flags = FLAG_TRUNCATED;
            e.observe(&s, &mut obs);
            boot_value = critic_value(d, params, critic, &obs);
            e.env_finish_episode(&mut s, &mut stats);
        }
        let logp_a = logp[action as usize];
        stats.steps += 1;
        transitions.set(
            i,
            Transition {
                action,
                logp: logp_a,
                value,
                reward: r.reward,
                flags,
                boot_value,
            },
        );
    }
    if range.t_end == p.rollout_len {
        e.observe(&s, &mut obs);
        *last_value = critic_value(d, params, critic, &obs);
    }
    *state = s;
    *ep_stats = stats;
}

/// The kernel over buffers in the order of [`crate::engine::bindings::RolloutBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    let [envp, params, env_state, maps, ep_stats, obs, transitions, last_value, range, bank, agents] =
        b
    else {
        unreachable!("rollout takes 11 bindings, as super::dispatch checked")
    };
    let bank: &[u32] = bank;
    let agents: &[AgentParams] = super::view(agents);
    let range: StepRange = super::uniform(range);
    let p: EnvParams = super::uniform(envp);
    let n = p.n_envs as usize;
    let params: &[f32] = super::view(params);
    let states: &mut [EnvState] = super::view_mut(env_state);
    let stats: &mut [EpisodeStats] = super::view_mut(ep_stats);
    let last: &mut [f32] = super::view_mut(last_value);
    let obs = Shared::new(super::view_mut::<f32>(obs));
    let transitions = Shared::new(super::view_mut::<Transition>(transitions));
    let mw = 2 * d.map_words() as usize;
    states[..n]
        .par_iter_mut()
        .zip(maps.par_chunks_mut(mw))
        .zip(stats.par_iter_mut())
        .zip(last.par_iter_mut())
        .enumerate()
        .for_each(|(env, (((s, map), st), lv))| {
            main(
                d,
                &p,
                agents,
                &range,
                params,
                env as u32,
                s,
                map,
                st,
                &obs,
                &transitions,
                lv,
                bank,
            )
        });
}
