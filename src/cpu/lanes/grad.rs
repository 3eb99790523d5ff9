//! The gradient kernel with W samples of a block in lanes: forward and
//! backward of the actor and critic per lane, the twin's f32 operations in
//! the twin's order (`super::super::grad::sample_backward`).
//!
//! The sums over the block's samples follow the kernel's summation order
//! (`lane_sum` in `shaders/grad.wgsl`): sample s adds into lane
//! s % GRAD_LANES, then a tree over the lanes. So the lanes never need
//! taking apart into samples, as a per-sample order would: the backward pass
//! keeps each chunk's activations and output gradients as lane vectors, and
//! each parameter's sum is one pass over the block's chunks, W lanes at a time
//! in registers ([`sum_chunks`]), then [`grad::lane_sum`]. With W = 8, chunk c
//! of the block fills lanes 8 (c % 2) to 8 (c % 2) + 7; with W = 16 every
//! chunk fills all sixteen.
//! `grad_reduce` then adds the blocks' partial rows in block order. Every sum
//! has one fixed order, whatever the lane width or the thread count, so the
//! result is bit-reproducible and bit-identical to the twin's.

use super::mlp::{Trunk, MAX_HIDDEN};
use super::order::Samples;
use super::width::{self, LaneFn, Width};
use crate::consts::{
    GRAD_LANES, GRAD_THREADS, LOSS_A2C, N_STATS, STAT_ACTOR_LOSS, STAT_APPROX_KL, STAT_CLIP_FRAC,
    STAT_CRITIC_LOSS, STAT_ENTROPY,
};
use crate::cpu::grad::{self, BlockLayout, Gathered, GradInputs};
use crate::cpu::math::exp;
use crate::cpu::mlp::{grad_layers, NetLayout};
use crate::cpu::shuffle::Shuffle;
use crate::layout::GradParams;
use crate::shaders::ShaderDims;

/// Where a chunk's lane vectors sit in the block's store: its inputs and
/// activations (the actor's a1, a2 and the critic's c1, c2), output
/// gradients (d1, d2, dz for the actor, e1, e2, dv for the critic) and loss
/// statistics, W lanes each.
struct Slots {
    x: usize,
    a1: usize,
    a2: usize,
    c1: usize,
    c2: usize,
    d1: usize,
    d2: usize,
    dz: usize,
    e1: usize,
    e2: usize,
    dv: usize,
    st: usize,
    stride: usize,
}

impl Slots {
    /// The twin's per-sample layout (activations, then output gradients,
    /// then statistics), each float a vector of W lanes here.
    fn new(d: &ShaderDims) -> Self {
        let l = BlockLayout::new(d);
        let dels = l.act_stride;
        let st = dels + l.del_stride;
        Slots {
            x: 0,
            a1: l.act_a1,
            a2: l.act_a2,
            c1: l.act_c1,
            c2: l.act_c2,
            d1: dels,
            d2: dels + l.del_d2,
            dz: dels + l.del_dz,
            e1: dels + l.del_e1,
            e2: dels + l.del_e2,
            dv: dels + l.del_dv,
            st,
            stride: st + N_STATS,
        }
    }
}

/// One thread's scratch: its block's samples, and the store of their lane
/// vectors (a block's chunks one after another) on a 64-byte boundary, so a
/// vector never straddles a cache line.
struct Scratch {
    g: Box<Gathered>,
    buf: Vec<f32>,
    offset: usize,
    len: usize,
}

impl Scratch {
    fn new(d: &ShaderDims) -> Self {
        // Whole chunks of up to 16 lanes, even for blocks of fewer samples.
        let len = (d.grad_block() as usize).next_multiple_of(GRAD_LANES) * Slots::new(d).stride;
        let buf = vec![0.0f32; len + 16];
        let offset = buf.as_ptr().align_offset(64).min(16);
        Scratch {
            g: Gathered::new(),
            buf,
            offset,
            len,
        }
    }
}

/// The grad kernel over its bindings ([`crate::bindings::GradBindings`], checked) at `width`.
pub(crate) fn run_grad(w: Width, d: &ShaderDims, b: &mut [&mut [u32]]) {
    grad::run_with(
        d,
        b,
        || Scratch::new(d),
        |s, d, p, inp, block, row| {
            let (agent, first, count) = grad::block_positions(d, p, block);
            let mut samples = [0u32; GRAD_THREADS as usize];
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
            let store = &mut s.buf[s.offset..s.offset + s.len];
            width::run(
                w,
                Block {
                    d,
                    p,
                    inp,
                    g: &s.g,
                    store,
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
    store: &'a mut [f32],
    row: &'a mut [f32],
}

impl LaneFn for Block<'_> {
    type Out = ();
    #[inline(always)]
    fn call<const W: usize>(self) {
        let (d, row) = (self.d, self.row);
        let sl = Slots::new(d);
        let store: &mut [[f32; W]] = bytemuck::cast_slice_mut(self.store);
        // Made once a block, not once a chunk: zeroing them is not free.
        let mut v = Values::<W>::new();
        let mut chunks = 0;
        while chunks * W < self.g.count {
            let j0 = chunks * W;
            let n = W.min(self.g.count - j0);
            let out = &mut store[chunks * sl.stride..(chunks + 1) * sl.stride];
            backward::<W>(d, self.p, self.inp, self.g, &sl, out, &mut v, j0, n);
            chunks += 1;
        }
        let store = &store[..chunks * sl.stride];
        // Each layer's output deltas and input activations in a chunk's store.
        let slots = [
            (sl.d1, sl.x),
            (sl.d2, sl.a1),
            (sl.dz, sl.a2),
            (sl.e1, sl.x),
            (sl.e2, sl.c1),
            (sl.dv, sl.c2),
        ];
        for (g, (del, act)) in grad_layers(d).into_iter().zip(slots) {
            let (n_out, n_in) = (g.n_out, g.n_in);
            let out = &mut row[g.at..g.at + n_out * (n_in + 1)];
            for o in 0..n_out {
                for i in 0..n_in {
                    out[o * n_in + i] = sum_chunks(store, sl.stride, |c| {
                        let (g, a) = (c[del + o], c[act + i]);
                        std::array::from_fn(|l| g[l] * a[l])
                    });
                }
                out[n_out * n_in + o] = sum_chunks(store, sl.stride, |c| c[del + o]);
            }
        }
        let at = d.agent_params() as usize;
        for k in 0..N_STATS {
            row[at + k] = sum_chunks(store, sl.stride, |c| c[sl.st + k]);
        }
    }
}

/// The sum over the block's samples of `term` (a chunk's W lanes of it) in
/// the kernel's order: chunk c adds into lanes W c % GRAD_LANES to
/// W c % GRAD_LANES + W - 1, in increasing c, then [`grad::lane_sum`]. The
/// partial sums stay in registers: one pass over the chunks per parameter.
#[inline(always)]
fn sum_chunks<const W: usize>(
    store: &[[f32; W]],
    stride: usize,
    term: impl Fn(&[[f32; W]]) -> [f32; W],
) -> f32 {
    // 8 lanes fill the sixteen in two chunks, 16 in one.
    const { assert!(W == GRAD_LANES || 2 * W == GRAD_LANES) };
    let mut low = [0.0f32; W];
    let mut high = [0.0f32; W];
    let mut chunks = store.chunks_exact(stride);
    while let Some(c) = chunks.next() {
        let t = term(c);
        for l in 0..W {
            low[l] += t[l];
        }
        if W < GRAD_LANES {
            let Some(c) = chunks.next() else { break };
            let t = term(c);
            for l in 0..W {
                high[l] += t[l];
            }
        }
    }
    let mut lanes = [0.0f32; GRAD_LANES];
    lanes[..W].copy_from_slice(&low);
    if W < GRAD_LANES {
        lanes[W..].copy_from_slice(&high);
    }
    grad::lane_sum(lanes)
}

/// A chunk's activations and output gradients, in lanes.
struct Values<const W: usize> {
    t: Trunk<W>,
    x: [[f32; W]; 20],
    d1: [[f32; W]; MAX_HIDDEN],
    d2: [[f32; W]; MAX_HIDDEN],
    e1: [[f32; W]; MAX_HIDDEN],
    e2: [[f32; W]; MAX_HIDDEN],
}

impl<const W: usize> Values<W> {
    #[inline(always)]
    fn new() -> Self {
        Values {
            t: Trunk::new(),
            x: [[0.0; W]; 20],
            d1: [[0.0; W]; MAX_HIDDEN],
            d2: [[0.0; W]; MAX_HIDDEN],
            e1: [[0.0; W]; MAX_HIDDEN],
            e2: [[0.0; W]; MAX_HIDDEN],
        }
    }
}

/// Zeroes lanes `n..W` (samples past the block's end, which repeat its
/// last), so they add nothing: x + (+-0) is x for every partial sum.
#[inline(always)]
fn zero_past<const W: usize>(v: &mut [[f32; W]], n: usize) {
    for x in v {
        for l in n..W {
            x[l] = 0.0;
        }
    }
}

/// Samples `j0..j0 + n` of the block (n <= W; lanes past n repeat sample
/// `j0 + n - 1` and are zeroed where they would add), into the chunk's `out`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward<const W: usize>(
    d: &ShaderDims,
    p: &GradParams,
    inp: &GradInputs,
    g: &Gathered,
    sl: &Slots,
    out: &mut [[f32; W]],
    v: &mut Values<W>,
    j0: usize,
    n: usize,
) {
    let Values {
        t,
        x,
        d1,
        d2,
        e1,
        e2,
    } = v;
    let agent = g.agent;
    let hp = &inp.agents[agent];
    let net = NetLayout::new(d);
    let (od, n1, n2, na) = d.net_sizes();
    let actor = agent * d.agent_params() as usize;
    let critic = actor + d.actor_params() as usize;
    let params = inp.params;
    let j = |lane: usize| j0 + lane.min(n - 1);
    for (k, xk) in x[..od].iter_mut().enumerate() {
        for lane in 0..W {
            xk[lane] = g.xs[j(lane) * od + k];
        }
    }
    let action: [u32; W] = std::array::from_fn(|lane| g.trs[j(lane)].action);
    let old_logp: [f32; W] = std::array::from_fn(|lane| g.trs[j(lane)].logp);
    let old_value: [f32; W] = std::array::from_fn(|lane| g.trs[j(lane)].value);
    let ar: [[f32; 2]; W] = std::array::from_fn(|lane| g.ars[j(lane)]);

    let mut logp = [[0.0f32; W]; 4];
    t.forward(d, params, actor, &x[..]);
    t.actor_logp(d, params, actor, &mut logp);
    let mut entropy = [0.0f32; W];
    for lp in &logp[..na] {
        for lane in 0..W {
            entropy[lane] -= exp(lp[lane]) * lp[lane];
        }
    }
    let nrm = (p.norm_adv == 1)
        .then(|| inp.adv_norm[agent * p.minibatches as usize + p.mb_index as usize]);
    let mut g_logp = [0.0f32; W];
    let mut stats = [[0.0f32; N_STATS]; W];
    for lane in 0..W {
        let mut adv = ar[lane][0];
        if let Some(nrm) = nrm {
            adv = (adv - nrm[0]) * nrm[1];
        }
        // logp[min(action, na - 1)] as selects, which vectorise (an index per lane does not).
        let mut logp_a = logp[na - 1][lane];
        for (k, lp) in logp[..na - 1].iter().enumerate() {
            if action[lane] == k as u32 {
                logp_a = lp[lane];
            }
        }
        let log_ratio = logp_a - old_logp[lane];
        let ratio = exp(log_ratio);
        let (gl, actor_loss) = grad::policy_terms(p, hp.clip_coef, adv, ratio, logp_a);
        g_logp[lane] = gl;
        let st = &mut stats[lane];
        st[STAT_ACTOR_LOSS] = actor_loss * p.inv_mb;
        st[STAT_ENTROPY] = entropy[lane] * p.inv_mb;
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
        for lane in 0..W {
            let pk = exp(logp[k][lane]);
            let onehot = if action[lane] == k as u32 { 1.0 } else { 0.0 };
            dz[k][lane] =
                g_logp[lane] * (onehot - pk) + ent_scale * pk * (logp[k][lane] + entropy[lane]);
        }
    }
    for i in 0..n2 {
        let mut acc = [0.0f32; W];
        for (o, dzo) in dz[..na].iter().enumerate() {
            let w = params[actor + net.wh + o * n2 + i];
            for lane in 0..W {
                acc[lane] += dzo[lane] * w;
            }
        }
        for lane in 0..W {
            d2[i][lane] = if t.h2[i][lane] > 0.0 { acc[lane] } else { 0.0 };
        }
    }
    for i in 0..n1 {
        let mut acc = [0.0f32; W];
        for (o, d2o) in d2[..n2].iter().enumerate() {
            let w = params[actor + net.w2 + o * n1 + i];
            for lane in 0..W {
                acc[lane] += d2o[lane] * w;
            }
        }
        for lane in 0..W {
            d1[i][lane] = if t.h1[i][lane] > 0.0 { acc[lane] } else { 0.0 };
        }
    }
    zero_past(&mut dz[..na], n);
    zero_past(&mut d2[..n2], n);
    zero_past(&mut d1[..n1], n);
    out[sl.x..sl.x + od].copy_from_slice(&x[..od]);
    out[sl.a1..sl.a1 + n1].copy_from_slice(&t.h1[..n1]);
    out[sl.a2..sl.a2 + n2].copy_from_slice(&t.h2[..n2]);
    out[sl.d1..sl.d1 + n1].copy_from_slice(&d1[..n1]);
    out[sl.d2..sl.d2 + n2].copy_from_slice(&d2[..n2]);
    out[sl.dz..sl.dz + na].copy_from_slice(&dz[..na]);

    t.forward(d, params, critic, &x[..]);
    let v = t.critic(d, params, critic);
    let mut dv = [0.0f32; W];
    for lane in 0..W {
        let (ret, v) = (ar[lane][1], v[lane]);
        let (g, critic_loss) = if p.loss == LOSS_A2C {
            (-2.0 * (ret - v) * p.inv_mb, (ret - v) * (ret - v))
        } else {
            let unclipped = (v - ret) * (v - ret);
            let mut clipped = unclipped;
            let mut vc = v;
            if p.clip_vloss == 1 {
                vc = old_value[lane] + (v - old_value[lane]).clamp(-hp.clip_coef, hp.clip_coef);
                clipped = (vc - ret) * (vc - ret);
            }
            // As the twin: the clipped term's derivative passes the clamp inside its range.
            let inside = (v - old_value[lane]).abs() <= hp.clip_coef;
            let g = if unclipped >= clipped {
                hp.vf_coef * (v - ret) * p.inv_mb
            } else if inside {
                hp.vf_coef * (vc - ret) * p.inv_mb
            } else {
                0.0
            };
            (g, 0.5 * unclipped.max(clipped))
        };
        dv[lane] = g;
        stats[lane][STAT_CRITIC_LOSS] = critic_loss * p.inv_mb;
    }
    for i in 0..n2 {
        let w = params[critic + net.wh + i];
        for lane in 0..W {
            e2[i][lane] = if t.h2[i][lane] > 0.0 {
                dv[lane] * w
            } else {
                0.0
            };
        }
    }
    for i in 0..n1 {
        let mut acc = [0.0f32; W];
        for (o, e2o) in e2[..n2].iter().enumerate() {
            let w = params[critic + net.w2 + o * n1 + i];
            for lane in 0..W {
                acc[lane] += e2o[lane] * w;
            }
        }
        for lane in 0..W {
            e1[i][lane] = if t.h1[i][lane] > 0.0 { acc[lane] } else { 0.0 };
        }
    }
    let mut dv = [dv];
    zero_past(&mut dv, n);
    zero_past(&mut e2[..n2], n);
    zero_past(&mut e1[..n1], n);
    out[sl.c1..sl.c1 + n1].copy_from_slice(&t.h1[..n1]);
    out[sl.c2..sl.c2 + n2].copy_from_slice(&t.h2[..n2]);
    out[sl.e1..sl.e1 + n1].copy_from_slice(&e1[..n1]);
    out[sl.e2..sl.e2 + n2].copy_from_slice(&e2[..n2]);
    out[sl.dv] = dv[0];
    for k in 0..N_STATS {
        out[sl.st + k] = std::array::from_fn(|lane| if lane < n { stats[lane][k] } else { 0.0 });
    }
}
