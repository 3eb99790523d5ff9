// The recurrent network forward over the steps [t_begin, t_end) of N
// sequences, one invocation per env: each step's outputs and the hidden state
// after it are written, and a range takes up the state where the previous
// one left it in `hs`, so a sequence runs as dispatches the host sizes for
// llvmpipe's loop limit (ShaderDims::gru_forward_chunk). CPU twin:
// src/cpu/gru_forward.rs.

// #import shared/types
// #import shared/layout
// #import shared/gru

@group(0) @binding(0) var<uniform> grup: GruParams;
// [GRU_P] one network for every env, at the offsets G_* (shared/layout.wgsl).
@group(0) @binding(1) var<storage, read> params: array<f32>;
// [N][H2] hidden state entering step 0.
@group(0) @binding(2) var<storage, read> h0: array<f32>;
// [T][N][OBS_DIM] observations.
@group(0) @binding(3) var<storage, read> obs: array<f32>;
// [T][N] nonzero where an episode starts: the state entering that step is zero.
@group(0) @binding(4) var<storage, read> starts: array<u32>;
// [T][N][N_ACT] the head's outputs, written.
@group(0) @binding(5) var<storage, read_write> outputs: array<f32>;
// [T][N][H2] hidden state after each step, written; read at t_begin - 1.
@group(0) @binding(6) var<storage, read_write> hs: array<f32>;

@compute @workgroup_size(ENV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let env = linear_workgroup(wid, nwg) * ENV_THREADS + lid.x;
    let n_envs = grup.n_envs;
    if env >= n_envs {
        return;
    }
    // The state entering t_begin: h0 at the sequence's first step, else the
    // state after step t_begin - 1, which the previous range wrote.
    var h: array<f32, H2>;
    if grup.t_begin == 0u {
        for (var k = 0u; k < H2; k++) {
            h[k] = h0[env * H2 + k];
        }
    } else {
        let at = ((grup.t_begin - 1u) * n_envs + env) * H2;
        for (var k = 0u; k < H2; k++) {
            h[k] = hs[at + k];
        }
    }
    var o: array<f32, OBS_DIM>;
    var x: array<f32, H1>;
    var h_next: array<f32, H2>;
    var y: array<f32, N_ACT>;
    for (var t = grup.t_begin; t < grup.t_end; t++) {
        let i = t * n_envs + env;
        if starts[i] != 0u {
            h = array<f32, H2>();
        }
        for (var k = 0u; k < OBS_DIM; k++) {
            o[k] = obs[i * OBS_DIM + k];
        }
        gru_step(&o, &h, &x, &h_next, &y);
        for (var k = 0u; k < H2; k++) {
            hs[i * H2 + k] = h_next[k];
        }
        for (var k = 0u; k < N_ACT; k++) {
            outputs[i * N_ACT + k] = y[k];
        }
        h = h_next;
    }
}
