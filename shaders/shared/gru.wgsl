// The recurrent network's forward step: x = ReLU(encoder(obs)), a GRU cell of
// H2 units as torch.nn.GRU defines it, and a head H2 -> N_ACT on the new
// hidden state. Kernels that import this declare `params: array<f32>`, one
// network at the offsets G_* of shared/layout.wgsl. CPU twin: src/cpu/gru.rs,
// whose module doc fixes the order of every operation; each chain here is
// the twin's chain.
//
// One invocation runs one env. Units go four at a time, a vec4 of chains,
// each lane the twin's scalar chain for its unit, so that each input read
// serves four of them and the loops make a quarter of the iterations that
// llvmpipe counts against its limit (ShaderDims::gru_forward_iterations).

// Parameters at + c * stride for c < 4, of n units from unit u: past n the
// last one again (computed on, never stored), read without a loop.
fn gru_param4(at: u32, stride: u32, u: u32, n: u32) -> vec4<f32> {
    let last = n - u - 1u;
    return vec4<f32>(
        params[at],
        params[at + min(1u, last) * stride],
        params[at + min(2u, last) * stride],
        params[at + min(3u, last) * stride],
    );
}

// Entries u..u+3 of a private vector, past its end the last one again.
fn gru_h4(v: ptr<function, array<f32, H2>>, u: u32) -> vec4<f32> {
    let last = H2 - u - 1u;
    return vec4<f32>((*v)[u], (*v)[u + min(1u, last)], (*v)[u + min(2u, last)], (*v)[u + min(3u, last)]);
}

fn gru_x4(v: ptr<function, array<f32, H1>>, u: u32) -> vec4<f32> {
    let last = H1 - u - 1u;
    return vec4<f32>((*v)[u], (*v)[u + min(1u, last)], (*v)[u + min(2u, last)], (*v)[u + min(3u, last)]);
}

// σ(v) = 1 / (1 + exp(-clamp(v, -80, 80))), the twin's: beyond ±80 σ only
// creeps towards 0 or stays 1, and exp's result stays a finite normal float.
fn gru_sigmoid(v: vec4<f32>) -> vec4<f32> {
    return 1.0 / (1.0 + exp(-clamp(v, vec4<f32>(-80.0), vec4<f32>(80.0))));
}

// tanh(v) = 1 - 2 / (exp(2 clamp(v, -20, 20)) + 1), the twin's: beyond ±20
// tanh is ±1 in f32, and no device's exp has to return inf.
fn gru_tanh(v: vec4<f32>) -> vec4<f32> {
    return 1.0 - 2.0 / (exp(2.0 * clamp(v, vec4<f32>(-20.0), vec4<f32>(20.0))) + 1.0);
}

// x = ReLU(encoder(o)): each unit one chain from its bias over the observation.
fn gru_encode(o: ptr<function, array<f32, OBS_DIM>>, x: ptr<function, array<f32, H1>>) {
    for (var k = 0u; k < H1; k += 4u) {
        let w = G_ENC_W + k * OBS_DIM;
        var acc = gru_param4(G_ENC_B + k, 1u, k, H1);
        for (var i = 0u; i < OBS_DIM; i++) {
            acc = fma(gru_param4(w + i, OBS_DIM, k, H1), vec4<f32>((*o)[i]), acc);
        }
        let v = max(acc, vec4<f32>(0.0));
        for (var c = 0u; c < min(4u, H1 - k); c++) {
            (*x)[k + c] = v[c];
        }
    }
}

// Units j..j+3's gates from x and the state h entering the step; gh_n
// (W_hn h + b_hn) is kept for the backward step.
struct GruGates {
    r: vec4<f32>,
    z: vec4<f32>,
    n: vec4<f32>,
    gh_n: vec4<f32>,
}

fn gru_gates(x: ptr<function, array<f32, H1>>, h: ptr<function, array<f32, H2>>, j: u32) -> GruGates {
    // Rows j, H2 + j and 2 H2 + j: gates r, z and n of unit j.
    let row_r = j;
    let row_z = H2 + j;
    let row_n = 2u * H2 + j;
    var gi_r = gru_param4(G_B_IH + row_r, 1u, j, H2);
    var gi_z = gru_param4(G_B_IH + row_z, 1u, j, H2);
    var gi_n = gru_param4(G_B_IH + row_n, 1u, j, H2);
    for (var i = 0u; i < H1; i++) {
        let v = vec4<f32>((*x)[i]);
        gi_r = fma(gru_param4(G_W_IH + row_r * H1 + i, H1, j, H2), v, gi_r);
        gi_z = fma(gru_param4(G_W_IH + row_z * H1 + i, H1, j, H2), v, gi_z);
        gi_n = fma(gru_param4(G_W_IH + row_n * H1 + i, H1, j, H2), v, gi_n);
    }
    var gh_r = gru_param4(G_B_HH + row_r, 1u, j, H2);
    var gh_z = gru_param4(G_B_HH + row_z, 1u, j, H2);
    var gh_n = gru_param4(G_B_HH + row_n, 1u, j, H2);
    for (var i = 0u; i < H2; i++) {
        let v = vec4<f32>((*h)[i]);
        gh_r = fma(gru_param4(G_W_HH + row_r * H2 + i, H2, j, H2), v, gh_r);
        gh_z = fma(gru_param4(G_W_HH + row_z * H2 + i, H2, j, H2), v, gh_z);
        gh_n = fma(gru_param4(G_W_HH + row_n * H2 + i, H2, j, H2), v, gh_n);
    }
    let r = gru_sigmoid(gi_r + gh_r);
    let z = gru_sigmoid(gi_z + gh_z);
    let n = gru_tanh(fma(r, gh_n, gi_n));
    return GruGates(r, z, n, gh_n);
}

// One step: from the observation o and the state h entering the step, the
// next state h_out and the head's outputs y on it; x is scratch for the
// encoder's output. h' = fma(z, h - n, n) is (1 - z) n + z h with one
// rounding, the twin's (and torch's) arrangement.
fn gru_step(
    o: ptr<function, array<f32, OBS_DIM>>,
    h: ptr<function, array<f32, H2>>,
    x: ptr<function, array<f32, H1>>,
    h_out: ptr<function, array<f32, H2>>,
    y: ptr<function, array<f32, N_ACT>>,
) {
    gru_encode(o, x);
    for (var j = 0u; j < H2; j += 4u) {
        let g = gru_gates(x, h, j);
        let next = fma(g.z, gru_h4(h, j) - g.n, g.n);
        for (var c = 0u; c < min(4u, H2 - j); c++) {
            (*h_out)[j + c] = next[c];
        }
    }
    for (var k = 0u; k < N_ACT; k += 4u) {
        let w = G_HEAD_W + k * H2;
        var acc = gru_param4(G_HEAD_B + k, 1u, k, N_ACT);
        for (var i = 0u; i < H2; i++) {
            acc = fma(gru_param4(w + i, H2, k, N_ACT), vec4<f32>((*h_out)[i]), acc);
        }
        for (var c = 0u; c < min(4u, N_ACT - k); c++) {
            (*y)[k + c] = acc[c];
        }
    }
}
