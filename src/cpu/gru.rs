//! The recurrent network's math on the CPU: one step, a sequence forward and
//! its backpropagation through time, written as the twin that a WGSL kernel
//! will mirror line for line. The fixed orders below are the contract: the
//! kernel computes every value through the same chain of operations.
//!
//! # The network
//!
//! x = ReLU(encoder(obs)), with `encoder` a Linear(obs -> h1); then a GRU cell
//! of hidden size h2, as `torch.nn.GRU` defines it:
//!
//! ```text
//! r  = σ(W_ir x + b_ir + W_hr h + b_hr)
//! z  = σ(W_iz x + b_iz + W_hz h + b_hz)
//! n  = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))
//! h' = (1 − z) ⊙ n + z ⊙ h
//! ```
//!
//! then `head`, a Linear(h2 -> out), on h'. The parameters of one network
//! are one flat f32 slice in torch's layout, tensor after tensor
//! ([`GruLayout::tensors`]): `encoder.weight [h1][obs]`, `encoder.bias [h1]`,
//! `gru.weight_ih_l0 [3*h2][h1]`, `gru.weight_hh_l0 [3*h2][h2]`,
//! `gru.bias_ih_l0 [3*h2]`, `gru.bias_hh_l0 [3*h2]`, `head.weight [out][h2]`,
//! `head.bias [out]`; weights are `[out][in]` row-major and the gate rows
//! come in torch's order r, z, n (row `g*h2 + j` is gate g of unit j).
//!
//! # Sequences
//!
//! A sequence is one env's T steps. `starts[t]` nonzero says its episode
//! starts at step t, so the hidden state is zeroed before step t (CleanRL's
//! `ppo_atari_lstm` multiplies it by 1 - done); `hs[t]` is the hidden state
//! after step t. The hidden state entering step 0 is `h0`, detached: no
//! gradient is asked of it.
//!
//! # Fixed orders of the forward pass
//!
//! A linear unit's pre-activation is one chain, the MLP's order:
//! `acc = bias`, then `acc = fma(w[i], v[i], acc)` for i = 0, 1, ...; the
//! encoder's units, the head's outputs and each gate row's two chains use it.
//! For unit j of the cell, with row `g*h2 + j` of gate g (0 r, 1 z, 2 n):
//!
//! ```text
//! gi[g] = chain over x from bias_ih[g*h2 + j]
//! gh[g] = chain over h from bias_hh[g*h2 + j]
//! r     = σ(gi[0] + gh[0])
//! z     = σ(gi[1] + gh[1])
//! n     = tanh(fma(r, gh[2], gi[2]))
//! h'[j] = fma(z, h[j] - n, n)
//! ```
//!
//! The last line is (1 − z) n + z h with one rounding, torch's own
//! arrangement of it. ReLU is `max(v, 0)`; σ is [`sigmoid`] and tanh is
//! [`tanh`], both on the crate's exp ([`super::math::exp`]).
//!
//! # Fixed orders of the backward pass
//!
//! Only the hidden states are stored; step t's x, r, z, n and `gh_n = gh[2]`
//! are recomputed from `obs[t]` and `h_prev`, the state entering step t
//! (zero where the episode starts), in the forward pass's order. Steps run
//! t = T-1 down to 0, and in step t, with `H = 3*h2` gate rows:
//!
//! ```text
//! 1. dh[i] = dh_carry[i], then dh[i] = fma(head.weight[o][i], d_out[t][o], dh[i])
//!    for o = 0, 1, ...                      (dh_carry: what steps after t sent back)
//! 2. per unit j, products left to right:
//!    da_n = dh[j] * (1 - z) * (1 - n * n)
//!    da_r = da_n * gh_n * (r * (1 - r))
//!    da_z = dh[j] * (h_prev[j] - n) * (z * (1 - z))
//!    dgi[row of r, z, n] = da_r, da_z, da_n
//!    dgh[row of r, z, n] = da_r, da_z, da_n * r
//! 3. dx[k] = +0, then dx[k] = fma(weight_ih[row][k], dgi[row], dx[k]) for row = 0 .. H;
//!    d_pre[k] = dx[k] where x[k] > 0, else 0 (the encoder's pre-activation gradient)
//! 4. dh_carry[i] = dh[i] * z[i], then
//!    dh_carry[i] = fma(weight_hh[row][i], dgh[row], dh_carry[i]) for row = 0 .. H;
//!    dh_carry[i] = 0 where step t starts an episode (h was zeroed there)
//! ```
//!
//! Every parameter's gradient is one chain over the steps in that
//! decreasing time order, ADDED into the caller's `grad` (so a caller sums
//! envs in an order of its own by calling env after env): a weight's term is
//! `grad = fma(delta, input, grad)`, a bias's `grad = grad + delta`, with the
//! deltas and inputs
//!
//! ```text
//! tensors                            delta         input
//! head.weight, head.bias             d_out[t][o]   hs[t]
//! gru.weight_ih_l0, gru.bias_ih_l0   dgi[row]      x
//! gru.weight_hh_l0, gru.bias_hh_l0   dgh[row]      h_prev
//! encoder.weight, encoder.bias       d_pre[k]      obs[t]
//! ```
//!
//! Running the steps in chunks ([`sequence_backward_chunk`]) computes the
//! same chains, so the same bits.

use super::math::exp;
use crate::engine::shaders::ShaderDims;
use crate::ensure;
use crate::error::Result;
use std::ops::Range;

/// The sizes of one recurrent network: observation, encoder output (the
/// GRU's input), hidden state, and head output. The parameters' offsets
/// follow from them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GruLayout {
    pub obs: usize,
    pub h1: usize,
    pub h2: usize,
    pub out: usize,
}

/// One tensor of the flat parameters: its `torch.nn` name in a module with
/// submodules `encoder`, `gru` and `head`, its shape, and where it starts.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GruTensor {
    pub name: &'static str,
    pub shape: Vec<usize>,
    pub offset: usize,
}

impl GruTensor {
    /// How many values it holds (torch's `numel`).
    pub fn numel(&self) -> usize {
        self.shape.iter().product()
    }
}

impl GruLayout {
    pub fn new(obs: usize, h1: usize, h2: usize, out: usize) -> Result<Self> {
        let l = GruLayout { obs, h1, h2, out };
        l.check()?;
        Ok(l)
    }

    /// Every size at least 1, and the parameter count within a WGSL kernel's
    /// u32 indices.
    fn check(&self) -> Result<()> {
        let GruLayout { obs, h1, h2, out } = *self;
        ensure!(
            obs >= 1 && h1 >= 1 && h2 >= 1 && out >= 1,
            Input,
            "GRU sizes must be at least 1: obs {obs}, h1 {h1}, h2 {h2}, out {out}"
        );
        let count = || -> Option<usize> {
            let rows = h2.checked_mul(3)?;
            [
                h1.checked_mul(obs)?,
                h1,
                rows.checked_mul(h1)?,
                rows.checked_mul(h2)?,
                rows,
                rows,
                out.checked_mul(h2)?,
                out,
            ]
            .iter()
            .try_fold(0usize, |sum, &n| sum.checked_add(n))
        };
        ensure!(
            count().is_some_and(|n| n <= u32::MAX as usize),
            Input,
            "GRU sizes obs {obs}, h1 {h1}, h2 {h2}, out {out} need more than 2^32 - 1 parameters"
        );
        Ok(())
    }

    pub fn encoder_weight(&self) -> usize {
        0
    }
    pub fn encoder_bias(&self) -> usize {
        self.encoder_weight() + self.h1 * self.obs
    }
    pub fn weight_ih(&self) -> usize {
        self.encoder_bias() + self.h1
    }
    pub fn weight_hh(&self) -> usize {
        self.weight_ih() + 3 * self.h2 * self.h1
    }
    pub fn bias_ih(&self) -> usize {
        self.weight_hh() + 3 * self.h2 * self.h2
    }
    pub fn bias_hh(&self) -> usize {
        self.bias_ih() + 3 * self.h2
    }
    pub fn head_weight(&self) -> usize {
        self.bias_hh() + 3 * self.h2
    }
    pub fn head_bias(&self) -> usize {
        self.head_weight() + self.out * self.h2
    }
    /// The network the kernels `gru_forward` and `gru_backward` are built
    /// for at `d`: its observation, h1, h2, and an output per action
    /// (sizes that pass [`crate::engine::contract::check_dims`] are all at least 1).
    pub fn of_dims(d: &ShaderDims) -> Self {
        let (obs, h1, h2, out) = d.net_sizes();
        GruLayout { obs, h1, h2, out }
    }

    /// The parameters of one network.
    pub fn n_params(&self) -> usize {
        self.head_bias() + self.out
    }

    /// The tensors in their order in the flat parameters, under the names of
    /// torch's `state_dict` (a checkpoint prefixes them with `actor.` or
    /// `critic.`).
    pub fn tensors(&self) -> [GruTensor; 8] {
        let GruLayout { obs, h1, h2, out } = *self;
        let t = |name, shape: &[usize], offset| GruTensor {
            name,
            shape: shape.to_vec(),
            offset,
        };
        [
            t("encoder.weight", &[h1, obs], self.encoder_weight()),
            t("encoder.bias", &[h1], self.encoder_bias()),
            t("gru.weight_ih_l0", &[3 * h2, h1], self.weight_ih()),
            t("gru.weight_hh_l0", &[3 * h2, h2], self.weight_hh()),
            t("gru.bias_ih_l0", &[3 * h2], self.bias_ih()),
            t("gru.bias_hh_l0", &[3 * h2], self.bias_hh()),
            t("head.weight", &[out, h2], self.head_weight()),
            t("head.bias", &[out], self.head_bias()),
        ]
    }

    /// The f32 values [`sequence_backward_chunk`]'s scratch holds: `x [h1]`,
    /// then `h_prev`, `r`, `z`, `n`, `gh_n` and `dh`, `[h2]` each, then `dgi`
    /// and `dgh`, `[3*h2]` each.
    pub fn backward_scratch_len(&self) -> usize {
        self.h1 + 12 * self.h2
    }
}

/// Beyond ±80 σ only creeps towards 0 or stays 1: the clamp keeps exp's
/// argument where its result is a finite normal float on every device.
const SIGMOID_CLAMP: f32 = 80.0;
/// Beyond ±20 tanh is ±1 in f32 with or without the clamp; it keeps exp's
/// result finite, so no device's exp needs to return inf.
const TANH_CLAMP: f32 = 20.0;

/// `σ(v) = 1 / (1 + exp(-clamp(v, -80, 80)))`: finite and within 0..=1 for
/// every v but NaN, which it returns.
#[inline(always)]
pub fn sigmoid(v: f32) -> f32 {
    1.0 / (1.0 + exp(-v.clamp(-SIGMOID_CLAMP, SIGMOID_CLAMP)))
}

/// `tanh(v) = 1 - 2 / (exp(2 * clamp(v, -20, 20)) + 1)`: finite and within
/// -1..=1 for every v but NaN, which it returns. Its error is absolute (about f32's
/// epsilon near 0), which the gradients never notice.
#[inline(always)]
pub fn tanh(v: f32) -> f32 {
    1.0 - 2.0 / (exp(2.0 * v.clamp(-TANH_CLAMP, TANH_CLAMP)) + 1.0)
}

/// A linear unit: `acc = params[bias]`, then
/// `acc = fma(params[row + i], v[i], acc)` for i = 0, 1, ...
#[inline(always)]
fn chain(params: &[f32], bias: usize, row: usize, v: &[f32]) -> f32 {
    let mut acc = params[bias];
    for i in 0..v.len() {
        acc = params[row + i].mul_add(v[i], acc);
    }
    acc
}

/// x = ReLU(encoder(obs)).
fn encode(l: &GruLayout, params: &[f32], obs: &[f32], x: &mut [f32]) {
    for k in 0..l.h1 {
        let acc = chain(
            params,
            l.encoder_bias() + k,
            l.encoder_weight() + k * l.obs,
            obs,
        );
        x[k] = acc.max(0.0);
    }
}

/// Unit j's gates from x and the hidden state entering the step; `gh_n`
/// (W_hn h + b_hn) is kept for the backward pass.
struct Gates {
    r: f32,
    z: f32,
    n: f32,
    gh_n: f32,
}

#[inline(always)]
fn gates(l: &GruLayout, params: &[f32], x: &[f32], h: &[f32], j: usize) -> Gates {
    let (h1, h2) = (l.h1, l.h2);
    let gi = |g: usize| {
        let row = g * h2 + j;
        chain(params, l.bias_ih() + row, l.weight_ih() + row * h1, x)
    };
    let gh = |g: usize| {
        let row = g * h2 + j;
        chain(params, l.bias_hh() + row, l.weight_hh() + row * h2, h)
    };
    let r = sigmoid(gi(0) + gh(0));
    let z = sigmoid(gi(1) + gh(1));
    let gh_n = gh(2);
    let n = tanh(r.mul_add(gh_n, gi(2)));
    Gates { r, z, n, gh_n }
}

/// One step on checked shapes.
fn step(
    l: &GruLayout,
    params: &[f32],
    obs: &[f32],
    h: &[f32],
    h_out: &mut [f32],
    out: &mut [f32],
    encoded: &mut [f32],
) {
    encode(l, params, obs, encoded);
    for j in 0..l.h2 {
        let g = gates(l, params, encoded, h, j);
        h_out[j] = g.z.mul_add(h[j] - g.n, g.n);
    }
    for o in 0..l.out {
        out[o] = chain(params, l.head_bias() + o, l.head_weight() + o * l.h2, h_out);
    }
}

/// `got` values where a `[rows][cols]` buffer belongs.
fn expect_len(what: &str, got: usize, rows: usize, cols: usize) -> Result<()> {
    let want = rows.checked_mul(cols);
    ensure!(
        want == Some(got),
        Input,
        "GRU {what}: {got} values where [{rows}][{cols}] belong"
    );
    Ok(())
}

/// One step of the network: from the observation `obs [obs]` and the hidden
/// state `h [h2]`, the next hidden state `h_out [h2]` and the head's output
/// `out [out]`. `encoded [h1]` is scratch for the encoder's output, so that
/// the step allocates nothing.
pub fn gru_step(
    l: &GruLayout,
    params: &[f32],
    obs: &[f32],
    h: &[f32],
    h_out: &mut [f32],
    out: &mut [f32],
    encoded: &mut [f32],
) -> Result<()> {
    l.check()?;
    expect_len("params", params.len(), 1, l.n_params())?;
    expect_len("obs", obs.len(), 1, l.obs)?;
    expect_len("h", h.len(), 1, l.h2)?;
    expect_len("h_out", h_out.len(), 1, l.h2)?;
    expect_len("out", out.len(), 1, l.out)?;
    expect_len("encoded", encoded.len(), 1, l.h1)?;
    step(l, params, obs, h, h_out, out, encoded);
    Ok(())
}

/// The shapes every sequence function shares; T is `starts.len()`. `per_step`
/// names the `[T][width]` buffers of the call.
fn check_sequence(
    l: &GruLayout,
    params: &[f32],
    h0: &[f32],
    obs: &[f32],
    starts: &[u32],
    per_step: &[(&str, usize, usize)],
) -> Result<()> {
    l.check()?;
    let t = starts.len();
    expect_len("params", params.len(), 1, l.n_params())?;
    expect_len("h0", h0.len(), 1, l.h2)?;
    expect_len("obs", obs.len(), t, l.obs)?;
    for &(what, len, width) in per_step {
        expect_len(what, len, t, width)?;
    }
    Ok(())
}

/// The hidden state entering step t: zero where an episode starts, else h0
/// or the state after step t - 1.
fn previous_hidden(h2: usize, h0: &[f32], hs: &[f32], starts: &[u32], t: usize, h: &mut [f32]) {
    if starts[t] != 0 {
        h.fill(0.0);
    } else if t == 0 {
        h.copy_from_slice(h0);
    } else {
        h.copy_from_slice(&hs[(t - 1) * h2..t * h2]);
    }
}

/// The network over one env's T steps: `obs [T][obs]`, `starts [T]` (nonzero:
/// the episode starts at step t, so h is zeroed before it), from the hidden
/// state `h0 [h2]`; writes the head's outputs `out [T][out]` and the hidden
/// state after each step, `hs [T][h2]`.
pub fn sequence_forward(
    l: &GruLayout,
    params: &[f32],
    h0: &[f32],
    obs: &[f32],
    starts: &[u32],
    out: &mut [f32],
    hs: &mut [f32],
) -> Result<()> {
    check_sequence(
        l,
        params,
        h0,
        obs,
        starts,
        &[("out", out.len(), l.out), ("hs", hs.len(), l.h2)],
    )?;
    let mut encoded = vec![0.0f32; l.h1];
    let mut h_prev = vec![0.0f32; l.h2];
    for t in 0..starts.len() {
        previous_hidden(l.h2, h0, hs, starts, t, &mut h_prev);
        step(
            l,
            params,
            &obs[t * l.obs..(t + 1) * l.obs],
            &h_prev,
            &mut hs[t * l.h2..(t + 1) * l.h2],
            &mut out[t * l.out..(t + 1) * l.out],
            &mut encoded,
        );
    }
    Ok(())
}

/// Backpropagation through the whole sequence: the gradient of
/// `L = Σ_t Σ_o d_out[t][o] out[t][o]` w.r.t. every parameter, ADDED into
/// `grad [n_params]`. `h0`, `obs` and `starts` are [`sequence_forward`]'s,
/// `hs [T][h2]` its hidden states, `d_out [T][out]` the cotangents of its
/// outputs. The same bits as [`sequence_backward_chunk`] over 0..T with a
/// zero carry.
pub fn sequence_backward(
    l: &GruLayout,
    params: &[f32],
    h0: &[f32],
    obs: &[f32],
    starts: &[u32],
    hs: &[f32],
    d_out: &[f32],
    grad: &mut [f32],
) -> Result<()> {
    l.check()?;
    let mut dh_carry = vec![0.0f32; l.h2];
    let mut scratch = vec![0.0f32; l.backward_scratch_len()];
    sequence_backward_chunk(
        l,
        params,
        h0,
        obs,
        starts,
        hs,
        d_out,
        0..starts.len(),
        &mut dh_carry,
        &mut scratch,
        grad,
    )
}

/// [`sequence_backward`]'s steps `time` (t0..t1, run t1 - 1 down to t0) of
/// the sequence whose whole buffers it is given, so that a kernel bounded in
/// loop iterations can run BPTT chunk by chunk, last chunk first. On entry
/// `dh_carry [h2]` holds `dL/dh_{t1-1}` from the steps at and after t1 (zeros
/// for t1 = T); on return, `dL/dh_{t0-1}` from the steps at and after t0 (zero
/// where step t0 starts an episode; for t0 = 0 the gradient of h0, which
/// callers drop). `scratch` holds [`GruLayout::backward_scratch_len`]
/// values. Chunks that cover 0..T, each passing its carry on, give the same
/// bits as the whole sequence at once.
pub fn sequence_backward_chunk(
    l: &GruLayout,
    params: &[f32],
    h0: &[f32],
    obs: &[f32],
    starts: &[u32],
    hs: &[f32],
    d_out: &[f32],
    time: Range<usize>,
    dh_carry: &mut [f32],
    scratch: &mut [f32],
    grad: &mut [f32],
) -> Result<()> {
    check_sequence(
        l,
        params,
        h0,
        obs,
        starts,
        &[("hs", hs.len(), l.h2), ("d_out", d_out.len(), l.out)],
    )?;
    expect_len("grad", grad.len(), 1, l.n_params())?;
    expect_len("dh_carry", dh_carry.len(), 1, l.h2)?;
    expect_len("scratch", scratch.len(), 1, l.backward_scratch_len())?;
    let n_steps = starts.len();
    ensure!(
        time.start <= time.end && time.end <= n_steps,
        Input,
        "GRU backward: steps {}..{} of a sequence of {n_steps}",
        time.start,
        time.end
    );

    let (od, h1, h2, no) = (l.obs, l.h1, l.h2, l.out);
    let rows = 3 * h2;
    let (x, rest) = scratch.split_at_mut(h1);
    let (h_prev, rest) = rest.split_at_mut(h2);
    let (r, rest) = rest.split_at_mut(h2);
    let (z, rest) = rest.split_at_mut(h2);
    let (n, rest) = rest.split_at_mut(h2);
    let (gh_n, rest) = rest.split_at_mut(h2);
    let (dh, rest) = rest.split_at_mut(h2);
    let (dgi, dgh) = rest.split_at_mut(rows);

    for t in time.rev() {
        let obs_t = &obs[t * od..(t + 1) * od];
        let h_t = &hs[t * h2..(t + 1) * h2];
        let d_out_t = &d_out[t * no..(t + 1) * no];
        previous_hidden(h2, h0, hs, starts, t, h_prev);
        encode(l, params, obs_t, x);
        for j in 0..h2 {
            let g = gates(l, params, x, h_prev, j);
            (r[j], z[j], n[j], gh_n[j]) = (g.r, g.z, g.n, g.gh_n);
        }

        for i in 0..h2 {
            let mut acc = dh_carry[i];
            for o in 0..no {
                acc = params[l.head_weight() + o * h2 + i].mul_add(d_out_t[o], acc);
            }
            dh[i] = acc;
        }
        for o in 0..no {
            grad[l.head_bias() + o] += d_out_t[o];
            for i in 0..h2 {
                let at = l.head_weight() + o * h2 + i;
                grad[at] = d_out_t[o].mul_add(h_t[i], grad[at]);
            }
        }

        for j in 0..h2 {
            let da_n = dh[j] * (1.0 - z[j]) * (1.0 - n[j] * n[j]);
            let da_r = da_n * gh_n[j] * (r[j] * (1.0 - r[j]));
            let da_z = dh[j] * (h_prev[j] - n[j]) * (z[j] * (1.0 - z[j]));
            (dgi[j], dgi[h2 + j], dgi[2 * h2 + j]) = (da_r, da_z, da_n);
            (dgh[j], dgh[h2 + j], dgh[2 * h2 + j]) = (da_r, da_z, da_n * r[j]);
        }
        for row in 0..rows {
            grad[l.bias_ih() + row] += dgi[row];
            grad[l.bias_hh() + row] += dgh[row];
            for i in 0..h1 {
                let at = l.weight_ih() + row * h1 + i;
                grad[at] = dgi[row].mul_add(x[i], grad[at]);
            }
            for i in 0..h2 {
                let at = l.weight_hh() + row * h2 + i;
                grad[at] = dgh[row].mul_add(h_prev[i], grad[at]);
            }
        }

        for k in 0..h1 {
            let mut acc = 0.0f32;
            for row in 0..rows {
                acc = params[l.weight_ih() + row * h1 + k].mul_add(dgi[row], acc);
            }
            let d_pre = if x[k] > 0.0 { acc } else { 0.0 };
            grad[l.encoder_bias() + k] += d_pre;
            for i in 0..od {
                let at = l.encoder_weight() + k * od + i;
                grad[at] = d_pre.mul_add(obs_t[i], grad[at]);
            }
        }

        // No gradient crosses a start: the state entering it was zeroed.
        for i in 0..h2 {
            let mut acc = dh[i] * z[i];
            for row in 0..rows {
                acc = params[l.weight_hh() + row * h2 + i].mul_add(dgh[row], acc);
            }
            dh_carry[i] = if starts[t] != 0 { 0.0 } else { acc };
        }
    }
    Ok(())
}
