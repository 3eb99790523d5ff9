// Starts every env: map, target, and a random step offset into a first
// episode that no statistic counts, so episode ends spread over updates.
// CPU twin: src/cpu/env_reset.rs.

// #import shared/types
// #import shared/layout
// #import shared/rng
// #import shared/env

@group(0) @binding(0) var<uniform> envp: EnvParams;
// [N] env state, written.
@group(0) @binding(1) var<storage, read_write> env_state: array<EnvState>;
// [N][2][MAP_WORDS] free and reachable cells, written.
@group(0) @binding(2) var<storage, read_write> maps: array<u32>;
// [file_maps][MAP_WORDS] free cells of the map file's maps (one word when unused).
@group(0) @binding(3) var<storage, read> map_bank: array<u32>;
// [K] each agent's own seed, reward coefficients and learning settings.
@group(0) @binding(4) var<uniform> agents: array<AgentParams, N_AGENTS>;

@compute @workgroup_size(ENV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let env = linear_workgroup(wid, nwg) * 64u + lid.x;
    if env >= envp.n_envs {
        return;
    }
    var s: EnvState;
    env_reset(&s, env, 0u);
    s.step = env_rand(env, 0xFFFFFFFFu, 0u, DRAW_OFFSET) % envp.max_steps;
    s.counted = 0u;
    env_state[env] = s;
}
