// Batched inference (`gridnav.Policy.act`): the actor's forward pass on given
// observations, then each one's action, drawn at a given uniform or the most
// likely, and its log-probability. CPU twin: src/cpu/act.rs.

// #import shared/types
// #import shared/layout
// #import shared/mlp

@group(0) @binding(0) var<uniform> actp: ActParams;
// [AGENT_P] actor then critic parameters of one agent, as vec4s (see
// rollout.wgsl); `param(i)` reads entry i.
// #params 1
// [B][OBS_DIM] observations.
@group(0) @binding(2) var<storage, read> obs_in: array<f32>;
// [B] uniforms in [0, 1) the sampled actions are drawn at (the host's stream).
@group(0) @binding(3) var<storage, read> uniforms: array<f32>;
// [B] actions, written.
@group(0) @binding(4) var<storage, read_write> actions: array<u32>;
// [B] each action's log-probability, written.
@group(0) @binding(5) var<storage, read_write> logps: array<f32>;

@compute @workgroup_size(ENV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let b = linear_workgroup(wid, nwg) * ENV_THREADS + lid.x;
    if b >= actp.n_obs {
        return;
    }
    var x: array<f32, OBS_DIM>;
    for (var k = 0u; k < OBS_DIM; k++) {
        x[k] = obs_in[b * OBS_DIM + k];
    }
    var h1: array<f32, H1>;
    var h2: array<f32, H2>;
    var logp: array<f32, N_ACT>;
    trunk_forward(0u, &x, &h1, &h2);
    actor_head(0u, &h2, &logp);
    log_softmax(&logp);
    var action = sample_action(&logp, uniforms[b]);
    if actp.greedy == 1u {
        action = greedy_action(&logp);
    }
    actions[b] = action;
    logps[b] = logp[action];
}
