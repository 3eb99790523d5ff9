// The actor and critic forward passes. Kernels that import
// this declare `params: array<f32>`. Both networks share the trunk layout
// (shared/layout.wgsl) at their own base offset. CPU twin: src/cpu/mlp.rs.

// ReLU activations of the two hidden layers. Every dense sum is one chain:
// acc = bias, then acc = fma(w_i, x_i, acc) for i = 0, 1, ..., the order the
// CPU twin computes with mul_add, so the two differ only where a device does
// not fuse fma. Outputs go four at a time (a vec4 of chains), so each input
// read serves four of them.
fn trunk_forward(base: u32, x: ptr<function, array<f32, OBS_DIM>>, h1: ptr<function, array<f32, H1>>, h2: ptr<function, array<f32, H2>>) {
    for (var o = 0u; o < H1; o += 4u) {
        let w = base + L_W1 + o * OBS_DIM;
        var acc = param4(base + L_B1 + o, 1u, o, H1);
        for (var i = 0u; i < OBS_DIM; i++) {
            acc = fma(param4(w + i, OBS_DIM, o, H1), vec4<f32>((*x)[i]), acc);
        }
        for (var c = 0u; c < min(4u, H1 - o); c++) {
            (*h1)[o + c] = max(acc[c], 0.0);
        }
    }
    for (var o = 0u; o < H2; o += 4u) {
        let w = base + L_W2 + o * H1;
        var acc = param4(base + L_B2 + o, 1u, o, H2);
        for (var i = 0u; i < H1; i++) {
            acc = fma(param4(w + i, H1, o, H2), vec4<f32>((*h1)[i]), acc);
        }
        for (var c = 0u; c < min(4u, H2 - o); c++) {
            (*h2)[o + c] = max(acc[c], 0.0);
        }
    }
}

// Parameters at + c * stride for c < 4, of a layer of n outputs from output
// o: past n the last one again, read without a loop (llvmpipe counts every
// loop iteration against its limit), computed on and never stored.
fn param4(at: u32, stride: u32, o: u32, n: u32) -> vec4<f32> {
    let last = n - o - 1u;
    return vec4<f32>(
        param(at),
        param(at + min(1u, last) * stride),
        param(at + min(2u, last) * stride),
        param(at + min(3u, last) * stride),
    );
}

fn actor_head(base: u32, h2: ptr<function, array<f32, H2>>, logits: ptr<function, array<f32, N_ACT>>) {
    for (var o = 0u; o < N_ACT; o++) {
        var acc = param(base + L_WH + N_ACT * H2 + o);
        for (var i = 0u; i < H2; i++) {
            acc = fma(param(base + L_WH + o * H2 + i), (*h2)[i], acc);
        }
        (*logits)[o] = acc;
    }
}

fn critic_head(base: u32, h2: ptr<function, array<f32, H2>>) -> f32 {
    var acc = param(base + L_WH + H2);
    for (var i = 0u; i < H2; i++) {
        acc = fma(param(base + L_WH + i), (*h2)[i], acc);
    }
    return acc;
}

fn critic_value(base: u32, x: ptr<function, array<f32, OBS_DIM>>) -> f32 {
    var h1: array<f32, H1>;
    var h2: array<f32, H2>;
    trunk_forward(base, x, &h1, &h2);
    return critic_head(base, &h2);
}

// log-softmax of the logits, in place.
fn log_softmax(z: ptr<function, array<f32, N_ACT>>) {
    var m = (*z)[0];
    for (var j = 1u; j < N_ACT; j++) {
        m = max(m, (*z)[j]);
    }
    var sum = 0.0;
    for (var j = 0u; j < N_ACT; j++) {
        sum += exp((*z)[j] - m);
    }
    let log_sum = m + log(sum);
    for (var j = 0u; j < N_ACT; j++) {
        (*z)[j] = (*z)[j] - log_sum;
    }
}

// Inverse CDF of the categorical distribution at u in [0, 1).
// The most likely action, the lowest index on ties.
fn greedy_action(logp: ptr<function, array<f32, N_ACT>>) -> u32 {
    var action = 0u;
    for (var j = 1u; j < N_ACT; j++) {
        action = select(action, j, (*logp)[j] > (*logp)[action]);
    }
    return action;
}

fn sample_action(logp: ptr<function, array<f32, N_ACT>>, u: f32) -> u32 {
    var cdf = 0.0;
    var action = N_ACT - 1u;
    var found = false;
    for (var j = 0u; j < N_ACT - 1u && !found; j++) {
        cdf += exp((*logp)[j]);
        found = u < cdf;
        action = select(action, j, found);
    }
    return action;
}
