// The fused rollout (ROLLOUT): one invocation per env runs
// T steps of observe -> actor -> sample -> critic -> env step -> auto-reset,
// with the env in registers; only episode statistics need to come back.
// CPU twin: src/cpu/rollout.rs.

// #import shared/types
// #import shared/layout
// #import shared/rng
// #import shared/env
// #import shared/mlp

@group(0) @binding(0) var<uniform> envp: EnvParams;
// [K][AGENT_P] actor then critic parameters of each agent, as vec4s: a
// uniform buffer when they fit one (every invocation's weight loads are then
// one broadcast), else storage; `param(i)` reads entry i.
// #params 1
// [N] env state, carried across updates.
@group(0) @binding(2) var<storage, read_write> env_state: array<EnvState>;
// [N][2][MAP_WORDS] free and reachable cells.
@group(0) @binding(3) var<storage, read_write> maps: array<u32>;
// [N] episodes that ended in this rollout.
@group(0) @binding(4) var<storage, read_write> ep_stats: array<EpisodeStats>;
// [T][N][OBS_DIM] observation at each step, written.
@group(0) @binding(5) var<storage, read_write> obs_buf: array<f32>;
// [T][N] action, log-prob, value, reward, flags and truncation bootstrap value, written.
@group(0) @binding(6) var<storage, read_write> transitions: array<Transition>;
// [N] value of the observation after the last step, written.
@group(0) @binding(7) var<storage, read_write> last_value: array<f32>;
// The steps of this dispatch.
@group(0) @binding(8) var<uniform> range: StepRange;
// [file_maps][MAP_WORDS] free cells of the map file's maps (one word when unused).
@group(0) @binding(9) var<storage, read> map_bank: array<u32>;
// [K] each agent's own seed, reward coefficients and learning settings.
@group(0) @binding(10) var<uniform> agents: array<AgentParams, N_AGENTS>;

@compute @workgroup_size(ENV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let env = linear_workgroup(wid, nwg) * 64u + lid.x;
    if env >= envp.n_envs {
        return;
    }
    let actor = (env / envp.envs_per_agent) * AGENT_P;
    let critic = actor + ACTOR_P;
    var s = env_state[env];
    var stats = ep_stats[env];
    if range.t_begin == 0u {
        stats = EpisodeStats(0u, 0u, 0u, 0.0, 0u, 0u, 0u, 0u);
    }
    var obs: array<f32, OBS_DIM>;
    var h1: array<f32, H1>;
    var h2: array<f32, H2>;
    var logp: array<f32, N_ACT>;
    for (var t = range.t_begin; t < range.t_end; t++) {
        let i = t * envp.n_envs + env;
        observe(s, env, &obs);
        for (var k = 0u; k < OBS_DIM; k++) {
            obs_buf[i * OBS_DIM + k] = obs[k];
        }
        trunk_forward(actor, &obs, &h1, &h2);
        actor_head(actor, &h2, &logp);
        log_softmax(&logp);
        let u = unit_f32(env_rand(env, s.episode, s.step, DRAW_ACTION));
        var action = sample_action(&logp, u);
        if range.greedy == 1u {
            action = greedy_action(&logp);
        }
        let value = critic_value(critic, &obs);
        let r = env_step(&s, env, action);
        var flags = 0u;
        var boot_value = 0.0;
        if r.truncated {
            flags = FLAG_TRUNCATED;
            observe(s, env, &obs);
            boot_value = critic_value(critic, &obs);
            env_finish_episode(&s, env, &stats);
        }
        stats.steps += 1u;
        transitions[i] = Transition(action, logp[action], value, r.reward, flags, boot_value);
    }
    if range.t_end == envp.rollout_len {
        observe(s, env, &obs);
        last_value[env] = critic_value(critic, &obs);
    }
    env_state[env] = s;
    ep_stats[env] = stats;
}
