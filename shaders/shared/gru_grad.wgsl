// One step of the recurrent network's backpropagation through time, the loop
// body of cpu::gru::sequence_backward_chunk in its order (its module doc
// lists the chains). Apart from shared/gru.wgsl because it writes the
// gradient: kernels that import this declare `grad: array<f32>`, rows of
// GRU_P, besides shared/gru.wgsl's `params`.
//
// Every parameter's gradient is one chain over the steps, newest first, and
// a step adds one term to it: a weight's `fma(delta, input, grad)`, a bias's
// `grad + delta`. Terms go four entries of a row at a time (a vec4 over its
// inputs), each lane its entry's own chain.

// Entries u..u+3 of the observation, past its end the last one again.
fn gru_o4(v: ptr<function, array<f32, OBS_DIM>>, u: u32) -> vec4<f32> {
    let last = OBS_DIM - u - 1u;
    return vec4<f32>((*v)[u], (*v)[u + min(1u, last)], (*v)[u + min(2u, last)], (*v)[u + min(3u, last)]);
}

// The gradient at at..at+3 of a row with `left` entries from at on: past
// its end the last one again, read without a loop.
fn gru_grad4(at: u32, left: u32) -> vec4<f32> {
    let last = left - 1u;
    return vec4<f32>(grad[at], grad[at + min(1u, last)], grad[at + min(2u, last)], grad[at + min(3u, last)]);
}

// Stores the lanes of v that lie in the row (`left` entries from at on).
fn gru_grad_store4(at: u32, left: u32, v: vec4<f32>) {
    grad[at] = v.x;
    if left > 1u {
        grad[at + 1u] = v.y;
    }
    if left > 2u {
        grad[at + 2u] = v.z;
    }
    if left > 3u {
        grad[at + 3u] = v.w;
    }
}

// Step t of BPTT for the gradient row at gb: o is the step's observation,
// h_prev the state entering it as the forward pass saw it (zero where the
// episode starts, `start`), h_t the state after it, dy the cotangents of its
// outputs; dh_carry holds dL/dh_t from the steps after t and is left holding
// dL/dh_{t-1} (zero across a start, where the state was zeroed).
fn gru_backward_step(
    o: ptr<function, array<f32, OBS_DIM>>,
    h_prev: ptr<function, array<f32, H2>>,
    h_t: ptr<function, array<f32, H2>>,
    dy: ptr<function, array<f32, N_ACT>>,
    dh_carry: ptr<function, array<f32, H2>>,
    start: bool,
    gb: u32,
) {
    // The step's x, r, z, n and gh_n, recomputed in the forward pass's order.
    var x: array<f32, H1>;
    var r: array<f32, H2>;
    var z: array<f32, H2>;
    var n: array<f32, H2>;
    var gh_n: array<f32, H2>;
    gru_encode(o, &x);
    for (var j = 0u; j < H2; j += 4u) {
        let g = gru_gates(&x, h_prev, j);
        for (var c = 0u; c < min(4u, H2 - j); c++) {
            r[j + c] = g.r[c];
            z[j + c] = g.z[c];
            n[j + c] = g.n[c];
            gh_n[j + c] = g.gh_n[c];
        }
    }

    // dL/dh_t: the carry, then the head's chain over the outputs.
    var dh: array<f32, H2>;
    for (var i = 0u; i < H2; i += 4u) {
        var acc = gru_h4(dh_carry, i);
        for (var k = 0u; k < N_ACT; k++) {
            acc = fma(gru_param4(G_HEAD_W + k * H2 + i, 1u, i, H2), vec4<f32>((*dy)[k]), acc);
        }
        for (var c = 0u; c < min(4u, H2 - i); c++) {
            dh[i + c] = acc[c];
        }
    }
    for (var k = 0u; k < N_ACT; k++) {
        grad[gb + G_HEAD_B + k] += (*dy)[k];
        let d = vec4<f32>((*dy)[k]);
        for (var i = 0u; i < H2; i += 4u) {
            let at = gb + G_HEAD_W + k * H2 + i;
            gru_grad_store4(at, H2 - i, fma(d, gru_h4(h_t, i), gru_grad4(at, H2 - i)));
        }
    }

    // The gates' pre-activation gradients, products left to right.
    var dgi: array<f32, G_ROWS>;
    var dgh: array<f32, G_ROWS>;
    for (var j = 0u; j < H2; j++) {
        let da_n = dh[j] * (1.0 - z[j]) * (1.0 - n[j] * n[j]);
        let da_r = da_n * gh_n[j] * (r[j] * (1.0 - r[j]));
        let da_z = dh[j] * ((*h_prev)[j] - n[j]) * (z[j] * (1.0 - z[j]));
        dgi[j] = da_r;
        dgi[H2 + j] = da_z;
        dgi[2u * H2 + j] = da_n;
        dgh[j] = da_r;
        dgh[H2 + j] = da_z;
        dgh[2u * H2 + j] = da_n * r[j];
    }
    for (var row = 0u; row < G_ROWS; row++) {
        grad[gb + G_B_IH + row] += dgi[row];
        grad[gb + G_B_HH + row] += dgh[row];
        let di = vec4<f32>(dgi[row]);
        for (var i = 0u; i < H1; i += 4u) {
            let at = gb + G_W_IH + row * H1 + i;
            gru_grad_store4(at, H1 - i, fma(di, gru_x4(&x, i), gru_grad4(at, H1 - i)));
        }
        let dg = vec4<f32>(dgh[row]);
        for (var i = 0u; i < H2; i += 4u) {
            let at = gb + G_W_HH + row * H2 + i;
            gru_grad_store4(at, H2 - i, fma(dg, gru_h4(h_prev, i), gru_grad4(at, H2 - i)));
        }
    }

    // The encoder: dx a chain over the gate rows from +0, through the ReLU.
    var d_pre: array<f32, H1>;
    for (var k = 0u; k < H1; k += 4u) {
        var acc = vec4<f32>(0.0);
        for (var row = 0u; row < G_ROWS; row++) {
            acc = fma(gru_param4(G_W_IH + row * H1 + k, 1u, k, H1), vec4<f32>(dgi[row]), acc);
        }
        let d = select(vec4<f32>(0.0), acc, gru_x4(&x, k) > vec4<f32>(0.0));
        for (var c = 0u; c < min(4u, H1 - k); c++) {
            d_pre[k + c] = d[c];
        }
    }
    for (var k = 0u; k < H1; k++) {
        grad[gb + G_ENC_B + k] += d_pre[k];
        let d = vec4<f32>(d_pre[k]);
        for (var i = 0u; i < OBS_DIM; i += 4u) {
            let at = gb + G_ENC_W + k * OBS_DIM + i;
            gru_grad_store4(at, OBS_DIM - i, fma(d, gru_o4(o, i), gru_grad4(at, OBS_DIM - i)));
        }
    }

    // dL/dh_{t-1}: through z, then a chain over the gate rows. No gradient
    // crosses a start: the state entering it was zeroed.
    for (var i = 0u; i < H2; i += 4u) {
        var acc = gru_h4(&dh, i) * gru_h4(&z, i);
        for (var row = 0u; row < G_ROWS; row++) {
            acc = fma(gru_param4(G_W_HH + row * H2 + i, 1u, i, H2), vec4<f32>(dgh[row]), acc);
        }
        let carried = select(acc, vec4<f32>(0.0), start);
        for (var c = 0u; c < min(4u, H2 - i); c++) {
            (*dh_carry)[i + c] = carried[c];
        }
    }
}
