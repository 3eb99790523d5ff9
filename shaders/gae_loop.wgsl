// GAE by the per-env reverse loop: one invocation per env, newest step to
// oldest. Serves many envs. CPU twin: src/cpu/gae_loop.rs.

// #import shared/types
// #import shared/gae

@group(0) @binding(0) var<uniform> gaep: GaeParams;
// [T][N] rewards, values, flags and truncation bootstrap values.
@group(0) @binding(1) var<storage, read> transitions: array<Transition>;
// [N] value after the last step.
@group(0) @binding(2) var<storage, read> last_value: array<f32>;
// [T][N] (advantage, return), written.
@group(0) @binding(3) var<storage, read_write> adv_ret: array<vec2<f32>>;
// [K] each agent's gamma and lambda (and its other settings).
@group(0) @binding(4) var<uniform> agents: array<AgentParams, N_AGENTS>;

@compute @workgroup_size(ENV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let env = linear_workgroup(wid, nwg) * 64u + lid.x;
    if env >= gaep.n_envs {
        return;
    }
    var adv = 0.0;
    for (var k = 0u; k < gaep.rollout_len; k++) {
        let t = gaep.rollout_len - 1u - k;
        let ab = gae_coefficients(env, t);
        adv = ab.y + ab.x * adv;
        let i = t * gaep.n_envs + env;
        adv_ret[i] = vec2<f32>(adv, adv + transitions[i].value);
    }
}
