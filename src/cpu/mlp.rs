//! Twin of `shaders/shared/mlp.wgsl`: actor and critic forward passes over a
//! flat parameter slice laid out as in `shaders/shared/layout.wgsl`.

use super::math::{exp, ln};
use crate::engine::shaders::ShaderDims;

/// Offsets inside one network (shared/layout.wgsl L_*).
#[derive(Clone, Copy, Debug)]
pub struct NetLayout {
    pub w1: usize,
    pub b1: usize,
    pub w2: usize,
    pub b2: usize,
    pub wh: usize,
}

impl NetLayout {
    pub fn new(d: &ShaderDims) -> Self {
        let (obs, h1, h2) = (d.obs_dim() as usize, d.h1 as usize, d.h2 as usize);
        let w1 = 0;
        let b1 = w1 + h1 * obs;
        let w2 = b1 + h1;
        let b2 = w2 + h2 * h1;
        let wh = b2 + h2;
        NetLayout { w1, b1, w2, b2, wh }
    }
}

/// One weight layer's place in an agent's gradient row: `n_out` x `n_in`
/// weights from `at`, then its `n_out` biases.
#[derive(Clone, Copy, Debug)]
pub struct GradLayer {
    pub at: usize,
    pub n_out: usize,
    pub n_in: usize,
}

/// The six layers in the order `grad.wgsl` writes their gradients: the
/// actor's two trunk layers and head, then the critic's (one output).
pub fn grad_layers(d: &ShaderDims) -> [GradLayer; 6] {
    let net = NetLayout::new(d);
    let (od, n1, n2, na) = d.net_sizes();
    let ap = d.actor_params() as usize;
    let layer = |at, n_out, n_in| GradLayer { at, n_out, n_in };
    [
        layer(net.w1, n1, od),
        layer(net.w2, n2, n1),
        layer(net.wh, na, n2),
        layer(ap + net.w1, n1, od),
        layer(ap + net.w2, n2, n1),
        layer(ap + net.wh, 1, n2),
    ]
}

/// WGSL: `trunk_forward`.
pub fn trunk_forward(
    d: &ShaderDims,
    params: &[f32],
    base: usize,
    x: &[f32],
    h1: &mut [f32],
    h2: &mut [f32],
) {
    let l = NetLayout::new(d);
    let (obs, n1, n2) = (d.obs_dim() as usize, d.h1 as usize, d.h2 as usize);
    dense_relu(
        &params[base + l.w1..],
        &params[base + l.b1..],
        &x[..obs],
        &mut h1[..n1],
    );
    dense_relu(
        &params[base + l.w2..],
        &params[base + l.b2..],
        &h1[..n1],
        &mut h2[..n2],
    );
}

/// out = relu(W x + b), W [out][in] row-major; each output is the chain
/// acc = b, then acc = fma(w_i, x_i, acc) for i = 0, 1, ... in that order, as
/// the WGSL loop computes it with `fma` and the lanes with `mul_add`.
fn dense_relu(w: &[f32], b: &[f32], x: &[f32], out: &mut [f32]) {
    let n_in = x.len();
    for ((v, row), &bias) in out.iter_mut().zip(w.chunks_exact(n_in)).zip(b) {
        let mut acc = bias;
        for (wi, xi) in row.iter().zip(x) {
            acc = wi.mul_add(*xi, acc);
        }
        *v = acc.max(0.0);
    }
}

pub fn actor_head(d: &ShaderDims, params: &[f32], base: usize, h2: &[f32], logits: &mut [f32]) {
    let l = NetLayout::new(d);
    let (n2, na) = (d.h2 as usize, d.n_actions as usize);
    for o in 0..na {
        let mut acc = params[base + l.wh + na * n2 + o];
        for i in 0..n2 {
            acc = params[base + l.wh + o * n2 + i].mul_add(h2[i], acc);
        }
        logits[o] = acc;
    }
}

pub fn critic_head(d: &ShaderDims, params: &[f32], base: usize, h2: &[f32]) -> f32 {
    let l = NetLayout::new(d);
    let n2 = d.h2 as usize;
    let mut acc = params[base + l.wh + n2];
    for i in 0..n2 {
        acc = params[base + l.wh + i].mul_add(h2[i], acc);
    }
    acc
}

pub fn critic_value(d: &ShaderDims, params: &[f32], base: usize, x: &[f32]) -> f32 {
    let mut h1 = [0.0f32; 64];
    let mut h2 = [0.0f32; 64];
    trunk_forward(d, params, base, x, &mut h1, &mut h2);
    critic_head(d, params, base, &h2)
}

/// log-softmax of the logits, in place.
pub fn log_softmax(z: &mut [f32]) {
    let mut m = z[0];
    for &v in &z[1..] {
        m = m.max(v);
    }
    let mut sum = 0.0f32;
    for &v in z.iter() {
        sum += exp(v - m);
    }
    let log_sum = m + ln(sum);
    for v in z.iter_mut() {
        *v -= log_sum;
    }
}

/// Inverse CDF of the categorical distribution at u in [0, 1).
/// WGSL: `greedy_action`. The most likely action, the lowest index on ties.
pub fn greedy_action(logp: &[f32]) -> u32 {
    let mut action = 0;
    for j in 1..logp.len() {
        if logp[j] > logp[action] {
            action = j;
        }
    }
    action as u32
}

pub fn sample_action(logp: &[f32], u: f32) -> u32 {
    let mut cdf = 0.0f32;
    let mut action = logp.len() as u32 - 1;
    let mut found = false;
    let mut j = 0;
    while j < logp.len() - 1 && !found {
        cdf += exp(logp[j]);
        found = u < cdf;
        if found {
            action = j as u32;
        }
        j += 1;
    }
    action
}
