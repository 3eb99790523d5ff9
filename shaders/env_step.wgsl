// Steps every env T times with given actions: the environment alone, for
// exact trajectory tests and env-only benchmarks. CPU twin: src/cpu/env_step.rs.

// #import shared/types
// #import shared/layout
// #import shared/rng
// #import shared/env

@group(0) @binding(0) var<uniform> envp: EnvParams;
// [N] env state, carried across dispatches.
@group(0) @binding(1) var<storage, read_write> env_state: array<EnvState>;
// [N][2][MAP_WORDS] free and reachable cells.
@group(0) @binding(2) var<storage, read_write> maps: array<u32>;
// [N] episodes that ended in this dispatch.
@group(0) @binding(3) var<storage, read_write> ep_stats: array<EpisodeStats>;
// [T][N] actions to take.
@group(0) @binding(4) var<storage, read> actions: array<u32>;
// [T][N][OBS_DIM] observation before each step (after it with range.obs_after), written.
@group(0) @binding(5) var<storage, read_write> obs_buf: array<f32>;
// [T][N] action, reward and flags, written (log-prob and values are 0).
@group(0) @binding(6) var<storage, read_write> transitions: array<Transition>;
// The steps of this dispatch.
@group(0) @binding(7) var<uniform> range: StepRange;
// [file_maps][MAP_WORDS] free cells of the map file's maps (one word when unused).
@group(0) @binding(8) var<storage, read> map_bank: array<u32>;
// [K] each agent's own seed, reward coefficients and learning settings.
@group(0) @binding(9) var<uniform> agents: array<AgentParams, N_AGENTS>;

fn write_obs(s: EnvState, env: u32, i: u32) {
    var obs: array<f32, OBS_DIM>;
    observe(s, env, &obs);
    for (var k = 0u; k < OBS_DIM; k++) {
        obs_buf[i * OBS_DIM + k] = obs[k];
    }
}

@compute @workgroup_size(ENV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let env = linear_workgroup(wid, nwg) * 64u + lid.x;
    if env >= envp.n_envs {
        return;
    }
    var s = env_state[env];
    var stats = ep_stats[env];
    if range.t_begin == 0u {
        stats = EpisodeStats(0u, 0u, 0u, 0.0, 0u, 0u, 0u, 0u);
    }
    for (var t = range.t_begin; t < range.t_end; t++) {
        let i = t * envp.n_envs + env;
        if range.obs_after == 0u {
            write_obs(s, env, i);
        }
        let action = actions[i];
        let r = env_step(&s, env, action);
        var flags = 0u;
        if r.truncated {
            flags = FLAG_TRUNCATED;
            env_finish_episode(&s, env, &stats);
        }
        // After the auto-reset: the first observation of the next episode.
        if range.obs_after == 1u {
            write_obs(s, env, i);
        }
        stats.steps += 1u;
        transitions[i] = Transition(action, 0.0, 0.0, r.reward, flags, 0.0);
    }
    env_state[env] = s;
    ep_stats[env] = stats;
}
