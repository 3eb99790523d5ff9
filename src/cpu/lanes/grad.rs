//! The gradient kernel on the lane engine: a block's samples as rows, and
//! every layer of the forward pass, the backward pass and the weight
//! gradient as a small blocked matrix product with W *units* in lanes
//! ([`gemm`]): a tile of 4 rows by 2W units sits in registers, each loaded
//! weight (or activation) serves the tile's 4 rows, each broadcast value its
//! 2W units, one fused multiply-add a term.
//!
//! The bits are the twin's (`super::super::grad`), at every width: the twin
//! computes each output as one chain over its terms in a fixed order
//! (`mul_add` a term), and a lane here is one output's chain in the same
//! order. The forward pass chains over a layer's inputs, the backward pass
//! over its outputs, and a weight's gradient over the block's samples in
//! increasing order (`shaders/grad.wgsl` describes the order), so nothing
//! vectorises across a chain: the lanes run across units, and the width only
//! decides how many chains run at once.
//!
//! The per-sample loss terms run as the twin's: the actor's (log-softmax,
//! entropy, the clipped surrogate) in sample lanes, W samples at once, the
//! value loss by the twin's own function per sample.

use super::mlp::log_softmax;
use super::order::Samples;
use super::width::{self, LaneFn, Width};
use crate::cpu::grad::{self, adv_norm, critic_terms, Gathered, GradInputs};
use crate::cpu::math::exp;
use crate::cpu::mlp::{grad_layers, NetLayout};
use crate::cpu::shuffle::Shuffle;
use crate::engine::consts::{
    GRAD_THREADS, N_STATS, STAT_ACTOR_LOSS, STAT_APPROX_KL, STAT_CLIP_FRAC, STAT_CRITIC_LOSS,
    STAT_ENTROPY,
};
use crate::engine::layout::{AgentParams, GradParams};
use crate::engine::shaders::ShaderDims;

/// Padded widths are multiples of this, so one packing serves every lane
/// width (8 or 16) and rows start on 64-byte boundaries.
const PAD: usize = 16;
/// Samples a block holds: the GPU's workgroup size.
const BLOCK: usize = GRAD_THREADS as usize;
/// Rows of a register tile.
const TILE_ROWS: usize = 6;

fn pad(n: usize) -> usize {
    n.next_multiple_of(PAD)
}

/// Where one network's weights sit once repacked for unit lanes, every row
/// zero-padded to [`PAD`]: the forward pass reads each layer transposed
/// (`[in][out]`, a row of outputs per input), the backward pass reads it as
/// stored (`[out][in]`, a row of inputs per output).
#[derive(Clone, Copy)]
struct NetPack {
    w1t: usize,
    b1: usize,
    w2t: usize,
    b2: usize,
    wht: usize,
    bh: usize,
    w2: usize,
    wh: usize,
    len: usize,
}

impl NetPack {
    /// A network of `od` inputs, hidden layers of `n1` and `n2` and `nh` outputs.
    fn new(od: usize, n1: usize, n2: usize, nh: usize) -> Self {
        let w1t = 0;
        let b1 = w1t + od * pad(n1);
        let w2t = b1 + pad(n1);
        let b2 = w2t + n1 * pad(n2);
        let wht = b2 + pad(n2);
        let bh = wht + n2 * pad(nh);
        let w2 = bh + pad(nh);
        let wh = w2 + n2 * pad(n1);
        let len = wh + nh * pad(n2);
        NetPack {
            w1t,
            b1,
            w2t,
            b2,
            wht,
            bh,
            w2,
            wh,
            len,
        }
    }

    /// Packs the network at `params[base..]` (shared/layout.wgsl) into `out`.
    fn pack(&self, d: &ShaderDims, nh: usize, params: &[f32], base: usize, out: &mut [f32]) {
        let l = NetLayout::new(d);
        let (od, n1, n2, _) = d.net_sizes();
        let p = |at: usize| params[base + at];
        // (weights, biases, inputs, outputs) as stored, and where their
        // transpose and biases go.
        let layers = [
            (l.w1, l.b1, od, n1, self.w1t, self.b1),
            (l.w2, l.b2, n1, n2, self.w2t, self.b2),
            (l.wh, l.wh + nh * n2, n2, nh, self.wht, self.bh),
        ];
        for (w, b, n_in, n_out, wt, bias) in layers {
            for o in 0..n_out {
                for i in 0..n_in {
                    out[wt + i * pad(n_out) + o] = p(w + o * n_in + i);
                }
                out[bias + o] = p(b + o);
            }
        }
        // The backward pass reads layer 2 and the head as stored (no
        // gradient flows back to the observation).
        for (w, n_in, n_out, rows) in [(l.w2, n1, n2, self.w2), (l.wh, n2, nh, self.wh)] {
            for o in 0..n_out {
                for i in 0..n_in {
                    out[rows + o * pad(n_in) + i] = p(w + o * n_in + i);
                }
            }
        }
    }
}

/// Every agent's actor and critic, packed (zeros in the padding).
struct Packed {
    actor: NetPack,
    critic: NetPack,
    stride: usize,
    data: Vec<f32>,
}

impl Packed {
    fn new(d: &ShaderDims, params: &[f32], agents: usize) -> Self {
        let (od, n1, n2, na) = d.net_sizes();
        let actor = NetPack::new(od, n1, n2, na);
        let critic = NetPack::new(od, n1, n2, 1);
        let stride = actor.len + critic.len;
        let mut data = vec![0.0f32; agents * stride];
        for (k, out) in data.chunks_exact_mut(stride).enumerate() {
            let base = k * d.agent_params() as usize;
            let (a, c) = out.split_at_mut(actor.len);
            actor.pack(d, na, params, base, a);
            critic.pack(d, 1, params, base + d.actor_params() as usize, c);
        }
        Packed {
            actor,
            critic,
            stride,
            data,
        }
    }
}

/// A block's per-sample rows, `[BLOCK][pad(width)]` each: inputs, the
/// actor's activations a1, a2 and logits z, its output gradients dz, d2, d1,
/// the critic's c1, c2 and value v, its output gradients dv, e2, e1, and the
/// loss statistics.
struct Rows {
    x: Vec<f32>,
    a1: Vec<f32>,
    a2: Vec<f32>,
    z: Vec<f32>,
    dz: Vec<f32>,
    d2: Vec<f32>,
    d1: Vec<f32>,
    c1: Vec<f32>,
    c2: Vec<f32>,
    v: Vec<f32>,
    dv: Vec<f32>,
    e2: Vec<f32>,
    e1: Vec<f32>,
    st: Vec<f32>,
}

impl Rows {
    fn new(d: &ShaderDims) -> Self {
        let (od, n1, n2, na) = d.net_sizes();
        // Past the block's rows, those a last register tile reads.
        let rows = |width: usize| vec![0.0f32; (BLOCK + TILE_ROWS) * pad(width)];
        Rows {
            x: rows(od),
            a1: rows(n1),
            a2: rows(n2),
            z: rows(na),
            dz: rows(na),
            d2: rows(n2),
            d1: rows(n1),
            c1: rows(n1),
            c2: rows(n2),
            v: rows(1),
            dv: rows(1),
            e2: rows(n2),
            e1: rows(n1),
            st: rows(N_STATS),
        }
    }
}

/// One thread's scratch: its block's gathered samples and their rows.
struct Scratch {
    g: Box<Gathered>,
    rows: Rows,
}

/// The grad kernel over its bindings ([`crate::engine::bindings::GradBindings`], checked) at `width`.
pub(crate) fn run_grad(w: Width, d: &ShaderDims, b: &mut [&mut [u32]]) {
    // The parameters, read whole here (binding 1), repacked once per call.
    let packed = {
        let params: &[f32] = bytemuck::cast_slice(&*b[1]);
        let agents = params.len() / d.agent_params() as usize;
        Packed::new(d, params, agents)
    };
    grad::run_with(
        d,
        b,
        || Scratch {
            g: Gathered::new(),
            rows: Rows::new(d),
        },
        |s, d, p, inp, block, row| {
            let (agent, first, count) = grad::block_positions(d, p, block);
            let mut samples = [0u32; BLOCK];
            width::run(
                w,
                Samples {
                    p,
                    order: Shuffle::new(inp.shuffle_keys[agent], p.batch),
                    agent: agent as u32,
                    first,
                    out: &mut samples[..count],
                },
            );
            grad::gather_samples(d, inp, agent, &samples[..count], &mut s.g);
            let net = &packed.data[agent * packed.stride..(agent + 1) * packed.stride];
            width::run(
                w,
                Block {
                    d,
                    p,
                    inp,
                    g: &s.g,
                    packed: &packed,
                    net,
                    r: &mut s.rows,
                    row,
                },
            );
        },
    )
}

struct Block<'a> {
    d: &'a ShaderDims,
    p: &'a GradParams,
    inp: &'a GradInputs<'a>,
    g: &'a Gathered,
    packed: &'a Packed,
    /// The block's agent's packed actor, then critic.
    net: &'a [f32],
    r: &'a mut Rows,
    row: &'a mut [f32],
}

/// A matrix read by [`gemm`]: element (r, k) at `data[r * row + k * col]`.
#[derive(Clone, Copy)]
struct Strided<'a> {
    data: &'a [f32],
    row: usize,
    col: usize,
}

/// `y(r, j..j + W) = init[j..] + sum over k < kn of x(r, k) * m[k * ms + j..]`
/// for rows `r < rows` and units `j < jp` (a multiple of W), each lane one
/// chain of fused multiply-adds over k in increasing order, from `init` or
/// +0; `out(r, j, lanes)` takes each result. Rows run in tiles of
/// [`TILE_ROWS`], so `x` must hold rows up to `rows` rounded up to that (the
/// callers' buffers do; what those rows compute is not taken).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm<const W: usize>(
    rows: usize,
    jp: usize,
    kn: usize,
    x: Strided,
    m: &[f32],
    ms: usize,
    init: Option<&[f32]>,
    mut out: impl FnMut(usize, usize, [f32; W]),
) {
    if rows == 0 || kn == 0 || jp == 0 {
        // No term: every chain is its start.
        for r in 0..rows {
            for j in (0..jp).step_by(W) {
                out(
                    r,
                    j,
                    init.map_or([0.0; W], |b| b[j..j + W].try_into().unwrap()),
                );
            }
        }
        return;
    }
    // Every index the tiles read, checked once here rather than per load.
    let last_row = rows.next_multiple_of(TILE_ROWS) - 1;
    assert!(last_row * x.row + (kn - 1) * x.col < x.data.len());
    assert!((kn - 1) * ms + jp <= m.len());
    assert!(init.is_none_or(|b| b.len() >= jp));
    let mut j = 0;
    while j < jp {
        if jp - j >= 2 * W {
            tile::<W, 2>(rows, j, kn, x, m, ms, init, &mut out);
            j += 2 * W;
        } else {
            tile::<W, 1>(rows, j, kn, x, m, ms, init, &mut out);
            j += W;
        }
    }
}

/// [`gemm`]'s units `j..j + V W`, every row; its caller checked the bounds.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tile<const W: usize, const V: usize>(
    rows: usize,
    j: usize,
    kn: usize,
    x: Strided,
    m: &[f32],
    ms: usize,
    init: Option<&[f32]>,
    out: &mut impl FnMut(usize, usize, [f32; W]),
) {
    let start: [[f32; W]; V] = match init {
        Some(b) => std::array::from_fn(|v| b[j + v * W..j + (v + 1) * W].try_into().unwrap()),
        None => [[0.0; W]; V],
    };
    let mut r0 = 0;
    while r0 < rows {
        let mut acc = [start; TILE_ROWS];
        for k in 0..kn {
            // SAFETY: k < kn and j + V W <= jp, rows r0 + r <= last_row:
            // within the bounds gemm asserted.
            let mv: [[f32; W]; V] = std::array::from_fn(|v| unsafe {
                let at = k * ms + j + v * W;
                std::ptr::read_unaligned(m.as_ptr().add(at) as *const [f32; W])
            });
            for (r, acc) in acc.iter_mut().enumerate() {
                let xs = unsafe { *x.data.get_unchecked((r0 + r) * x.row + k * x.col) };
                for v in 0..V {
                    for l in 0..W {
                        acc[v][l] = xs.mul_add(mv[v][l], acc[v][l]);
                    }
                }
            }
        }
        for (r, acc) in acc.iter().enumerate() {
            if r0 + r < rows {
                for (v, a) in acc.iter().enumerate() {
                    out(r0 + r, j + v * W, *a);
                }
            }
        }
        r0 += TILE_ROWS;
    }
}

/// `sum over s < count of y[s * ys + j]` for each j < n, a chain of adds
/// over the samples, into `out[..n]`: four vectors of W units at a time, so
/// that four independent chains hide the adds' latency.
#[inline(always)]
fn column_sums<const W: usize>(y: &[f32], ys: usize, count: usize, n: usize, out: &mut [f32]) {
    let mut j = 0;
    while j < n {
        if j + 4 * W <= n.next_multiple_of(W) {
            column_group::<W, 4>(y, ys, count, n, j, out);
            j += 4 * W;
        } else {
            column_group::<W, 1>(y, ys, count, n, j, out);
            j += W;
        }
    }
}

/// [`column_sums`] of units `j..j + V W` (those below n stored).
#[inline(always)]
fn column_group<const W: usize, const V: usize>(
    y: &[f32],
    ys: usize,
    count: usize,
    n: usize,
    j: usize,
    out: &mut [f32],
) {
    let mut acc = [[0.0f32; W]; V];
    for s in 0..count {
        let v = &y[s * ys + j..s * ys + j + V * W];
        for (k, acc) in acc.iter_mut().enumerate() {
            for l in 0..W {
                acc[l] += v[k * W + l];
            }
        }
    }
    for (k, acc) in acc.iter().enumerate() {
        let at = j + k * W;
        if at < n {
            let take = W.min(n - at);
            out[at..at + take].copy_from_slice(&acc[..take]);
        }
    }
}

/// A dense layer over the block's rows: `y[s] = act(b + W x[s])`, W read
/// transposed from `wt` (`[n_in][pad(n_out)]`), each output one chain over
/// the inputs from its bias, as the twin's `dense_relu`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn dense<const W: usize>(
    count: usize,
    x: &[f32],
    n_in: usize,
    wt: &[f32],
    b: &[f32],
    n_out: usize,
    relu: bool,
    y: &mut [f32],
) {
    let (xs, ys) = (pad(n_in), pad(n_out));
    gemm::<W>(
        count,
        n_out.next_multiple_of(W),
        n_in,
        Strided {
            data: x,
            row: xs,
            col: 1,
        },
        wt,
        ys,
        Some(b),
        |s, j, v| {
            let at = s * ys + j;
            let y: &mut [f32; W] = (&mut y[at..at + W]).try_into().unwrap();
            for l in 0..W {
                y[l] = if relu { v[l].max(0.0) } else { v[l] };
            }
        },
    );
}

/// One network's forward pass over the block's input rows `x`: its two
/// ReLU layers and its head of `nh` outputs into `out` (h1, h2, head rows),
/// from the network packed at `net` as `pack` lays it out.
#[inline(always)]
fn forward<const W: usize>(
    d: &ShaderDims,
    count: usize,
    pack: &NetPack,
    net: &[f32],
    nh: usize,
    x: &[f32],
    [h1, h2, head]: [&mut Vec<f32>; 3],
) {
    let (od, n1, n2, _) = d.net_sizes();
    dense::<W>(
        count,
        x,
        od,
        &net[pack.w1t..],
        &net[pack.b1..],
        n1,
        true,
        h1,
    );
    dense::<W>(
        count,
        h1,
        n1,
        &net[pack.w2t..],
        &net[pack.b2..],
        n2,
        true,
        h2,
    );
    dense::<W>(
        count,
        h2,
        n2,
        &net[pack.wht..],
        &net[pack.bh..],
        nh,
        false,
        head,
    );
}

/// Output gradients through a layer: `y[s][i] = (h[s][i] > 0) * sum over
/// o < n_out of del[s][o] W[o][i]`, W read as stored (`[n_out][pad(n_in)]`),
/// each one chain over the outputs from +0, as the twin's backward loops.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn back<const W: usize>(
    count: usize,
    del: &[f32],
    n_out: usize,
    w: &[f32],
    h: &[f32],
    n_in: usize,
    y: &mut [f32],
) {
    let (ds, ys) = (pad(n_out), pad(n_in));
    gemm::<W>(
        count,
        n_in.next_multiple_of(W),
        n_out,
        Strided {
            data: del,
            row: ds,
            col: 1,
        },
        w,
        ys,
        None,
        |s, j, v| {
            let at = s * ys + j;
            let h: &[f32; W] = h[at..at + W].try_into().unwrap();
            let y: &mut [f32; W] = (&mut y[at..at + W]).try_into().unwrap();
            for l in 0..W {
                y[l] = if h[l] > 0.0 { v[l] } else { 0.0 };
            }
        },
    );
}

/// A layer's gradient over the block: weights `[n_out][n_in]`, each
/// `sum over s of del[s][o] act[s][i]` as one chain of fused multiply-adds
/// over the samples in increasing order, then biases `[n_out]`, each a chain
/// of adds; into `out`.
#[inline(always)]
fn layer_grad<const W: usize>(
    count: usize,
    del: &[f32],
    n_out: usize,
    act: &[f32],
    n_in: usize,
    out: &mut [f32],
) {
    let (ds, as_) = (pad(n_out), pad(n_in));
    let (weights, biases) = out[..n_out * (n_in + 1)].split_at_mut(n_out * n_in);
    gemm::<W>(
        n_out,
        n_in.next_multiple_of(W),
        count,
        Strided {
            data: del,
            row: 1,
            col: ds,
        },
        act,
        as_,
        None,
        |o, j, v| {
            let take = W.min(n_in - j);
            weights[o * n_in + j..o * n_in + j + take].copy_from_slice(&v[..take]);
        },
    );
    column_sums::<W>(del, ds, count, n_out, biases);
}

/// The twin's `log_softmax` and [`actor_terms`] for samples `s0..s0 + n`
/// (n <= W) in sample lanes, from their logits rows into their dz and
/// statistics rows: each lane the twin's operations in the twin's order (the
/// twin calls the same functions per sample; tests/lanes.rs holds the two
/// equal). Lanes past n repeat sample `s0 + n - 1` and are not stored.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn actor_lanes<const W: usize>(
    p: &GradParams,
    hp: &AgentParams,
    nrm: Option<[f32; 2]>,
    na: usize,
    g: &Gathered,
    s0: usize,
    n: usize,
    r: &mut Rows,
) {
    let (pz, ps) = (pad(na), pad(N_STATS));
    let j = |lane: usize| s0 + lane.min(n - 1);
    let mut logp = [[0.0f32; W]; 4];
    for (k, lp) in logp[..na].iter_mut().enumerate() {
        for lane in 0..W {
            lp[lane] = r.z[j(lane) * pz + k];
        }
    }
    let action: [u32; W] = std::array::from_fn(|lane| g.trs[j(lane)].action);
    let old_logp: [f32; W] = std::array::from_fn(|lane| g.trs[j(lane)].logp);
    let adv: [f32; W] = std::array::from_fn(|lane| g.ars[j(lane)][0]);
    log_softmax(&mut logp[..na]);
    // actor_terms.
    let mut entropy = [0.0f32; W];
    for lp in &logp[..na] {
        for l in 0..W {
            entropy[l] -= exp(lp[l]) * lp[l];
        }
    }
    let mut g_logp = [0.0f32; W];
    let mut stats = [[0.0f32; N_STATS]; W];
    for l in 0..W {
        let mut adv = adv[l];
        if let Some(nrm) = nrm {
            adv = (adv - nrm[0]) * nrm[1];
        }
        // logp[min(action, na - 1)] as selects, which vectorise (an index per lane does not).
        let mut logp_a = logp[na - 1][l];
        for (k, lp) in logp[..na - 1].iter().enumerate() {
            if action[l] == k as u32 {
                logp_a = lp[l];
            }
        }
        let log_ratio = logp_a - old_logp[l];
        let ratio = exp(log_ratio);
        let (gl, actor_loss) = grad::policy_terms(p, hp.clip_coef, adv, ratio, logp_a);
        g_logp[l] = gl;
        let st = &mut stats[l];
        st[STAT_ACTOR_LOSS] = actor_loss * p.inv_mb;
        st[STAT_ENTROPY] = entropy[l] * p.inv_mb;
        st[STAT_APPROX_KL] = ((ratio - 1.0) - log_ratio) * p.inv_mb;
        st[STAT_CLIP_FRAC] = if (ratio - 1.0).abs() > hp.clip_coef {
            p.inv_mb
        } else {
            0.0
        };
    }
    let ent_scale = hp.ent_coef * p.inv_mb;
    let mut dz = [[0.0f32; W]; 4];
    for k in 0..na {
        for l in 0..W {
            let pk = exp(logp[k][l]);
            let onehot = if action[l] == k as u32 { 1.0 } else { 0.0 };
            dz[k][l] = g_logp[l] * (onehot - pk) + ent_scale * pk * (logp[k][l] + entropy[l]);
        }
    }
    for l in 0..n {
        let s = s0 + l;
        for k in 0..na {
            r.dz[s * pz + k] = dz[k][l];
        }
        r.st[s * ps..s * ps + N_STATS].copy_from_slice(&stats[l]);
    }
}

impl LaneFn for Block<'_> {
    type Out = ();
    #[inline(always)]
    fn call<const W: usize>(self) {
        let Block {
            d,
            p,
            inp,
            g,
            packed,
            net,
            r,
            row,
        } = self;
        let (od, n1, n2, na) = d.net_sizes();
        let (count, agent) = (g.count, g.agent);
        let hp = &inp.agents[agent];
        let (actor, critic) = net.split_at(packed.actor.len);
        let (pa, pc) = (packed.actor, packed.critic);
        for s in 0..count {
            let x = &mut r.x[s * pad(od)..(s + 1) * pad(od)];
            x[..od].copy_from_slice(&g.xs[s * od..(s + 1) * od]);
            x[od..].fill(0.0);
        }

        // ACTOR: forward, the loss terms per sample, backward.
        let (a1, a2, z) = (&mut r.a1, &mut r.a2, &mut r.z);
        forward::<W>(d, count, &pa, actor, na, &r.x, [a1, a2, z]);
        let nrm = adv_norm(p, inp, agent);
        for s0 in (0..count).step_by(W) {
            actor_lanes::<W>(p, hp, nrm, na, g, s0, W.min(count - s0), r);
        }
        back::<W>(count, &r.dz, na, &actor[pa.wh..], &r.a2, n2, &mut r.d2);
        back::<W>(count, &r.d2, n2, &actor[pa.w2..], &r.a1, n1, &mut r.d1);

        // CRITIC: forward, the value loss per sample, backward.
        let (c1, c2, v) = (&mut r.c1, &mut r.c2, &mut r.v);
        forward::<W>(d, count, &pc, critic, 1, &r.x, [c1, c2, v]);
        for s in 0..count {
            let (dv, loss) = critic_terms(p, hp, r.v[s * PAD], &g.trs[s], g.ars[s][1]);
            r.dv[s * PAD] = dv;
            r.st[s * pad(N_STATS) + STAT_CRITIC_LOSS] = loss;
        }
        // Through the one-output head: a product, not a sum.
        let wc = &critic[pc.wh..pc.wh + pad(n2)];
        let p2 = pad(n2);
        for s in 0..count {
            let dv = r.dv[s * PAD];
            let h = &r.c2[s * p2..(s + 1) * p2];
            let e = &mut r.e2[s * p2..(s + 1) * p2];
            for ((e, &h), &w) in e.iter_mut().zip(h).zip(wc) {
                *e = if h > 0.0 { dv * w } else { 0.0 };
            }
        }
        back::<W>(count, &r.e2, n2, &critic[pc.w2..], &r.c1, n1, &mut r.e1);

        // GRADIENT: each layer's output gradients against its inputs.
        let layers: [(&[f32], &[f32]); 6] = [
            (&r.d1, &r.x),
            (&r.d2, &r.a1),
            (&r.dz, &r.a2),
            (&r.e1, &r.x),
            (&r.e2, &r.c1),
            (&r.dv, &r.c2),
        ];
        for (gl, (del, act)) in grad_layers(d).into_iter().zip(layers) {
            layer_grad::<W>(count, del, gl.n_out, act, gl.n_in, &mut row[gl.at..]);
        }
        let at = d.agent_params() as usize;
        for k in 0..N_STATS {
            let mut acc = 0.0f32;
            for s in 0..count {
                acc += r.st[s * pad(N_STATS) + k];
            }
            row[at + k] = acc;
        }
    }
}
