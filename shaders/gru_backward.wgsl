// Backpropagation through time over the steps [t_begin, t_end) of N
// sequences, newest first, one invocation per env: recomputes each step from
// the hidden states the forward pass wrote, adds every parameter's term into
// the env's gradient row, and carries dL/dh in `dh` from one range to the
// one before it, so a sequence runs as dispatches the host sizes for
// llvmpipe's loop limit (ShaderDims::gru_backward_chunk), last range first.
// CPU twin: src/cpu/gru_backward.rs.

// #import shared/types
// #import shared/layout
// #import shared/gru
// #import shared/gru_grad

@group(0) @binding(0) var<uniform> grup: GruParams;
// [GRU_P] one network for every env, at the offsets G_* (shared/layout.wgsl).
@group(0) @binding(1) var<storage, read> params: array<f32>;
// [N][H2] hidden state entering step 0.
@group(0) @binding(2) var<storage, read> h0: array<f32>;
// [T][N][OBS_DIM] observations.
@group(0) @binding(3) var<storage, read> obs: array<f32>;
// [T][N] nonzero where an episode starts: the state entering that step is zero.
@group(0) @binding(4) var<storage, read> starts: array<u32>;
// [T][N][H2] hidden state after each step, as gru_forward wrote it.
@group(0) @binding(5) var<storage, read> hs: array<f32>;
// [T][N][N_ACT] cotangents of the outputs: the gradient is that of
// L = sum over t and k of d_outputs * outputs.
@group(0) @binding(6) var<storage, read> d_outputs: array<f32>;
// [N][H2] dL/dh carried between ranges: zeros before the last range (nothing
// after the sequence sends gradient back); each range leaves the gradient of
// the state entering its first step.
@group(0) @binding(7) var<storage, read_write> dh: array<f32>;
// [N][GRU_P] each env's gradient, added to: zeros before the last range.
@group(0) @binding(8) var<storage, read_write> grad: array<f32>;

@compute @workgroup_size(ENV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let env = linear_workgroup(wid, nwg) * ENV_THREADS + lid.x;
    let n_envs = grup.n_envs;
    if env >= n_envs {
        return;
    }
    var dh_carry: array<f32, H2>;
    for (var k = 0u; k < H2; k++) {
        dh_carry[k] = dh[env * H2 + k];
    }
    var o: array<f32, OBS_DIM>;
    var h_prev: array<f32, H2>;
    var h_t: array<f32, H2>;
    var dy: array<f32, N_ACT>;
    for (var s = 0u; s < grup.t_end - grup.t_begin; s++) {
        let t = grup.t_end - 1u - s;
        let i = t * n_envs + env;
        let start = starts[i] != 0u;
        // The state entering step t, as the forward pass saw it.
        if start {
            h_prev = array<f32, H2>();
        } else if t == 0u {
            for (var k = 0u; k < H2; k++) {
                h_prev[k] = h0[env * H2 + k];
            }
        } else {
            for (var k = 0u; k < H2; k++) {
                h_prev[k] = hs[(i - n_envs) * H2 + k];
            }
        }
        for (var k = 0u; k < OBS_DIM; k++) {
            o[k] = obs[i * OBS_DIM + k];
        }
        for (var k = 0u; k < H2; k++) {
            h_t[k] = hs[i * H2 + k];
        }
        for (var k = 0u; k < N_ACT; k++) {
            dy[k] = d_outputs[i * N_ACT + k];
        }
        gru_backward_step(&o, &h_prev, &h_t, &dy, &dh_carry, start, env * GRU_P);
    }
    for (var k = 0u; k < H2; k++) {
        dh[env * H2 + k] = dh_carry[k];
    }
}
