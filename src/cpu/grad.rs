//! Twin of `shaders/grad.wgsl`: one workgroup's block of GRAD_BLOCK samples,
//! forward and backward per sample into "workgroup memory", then every
//! parameter's sum over the block in a fixed order.

use super::math::exp;
use super::mlp::{actor_head, critic_head, log_softmax, trunk_forward, NetLayout};
use crate::consts::{
    GRAD_THREADS, LOSS_A2C, N_STATS, STAT_ACTOR_LOSS, STAT_APPROX_KL, STAT_CLIP_FRAC,
    STAT_CRITIC_LOSS, STAT_ENTROPY,
};
use crate::layout::*;
use crate::shaders::ShaderDims;
use rayon::prelude::*;

/// Offsets of one sample's activations and output gradients (ACT_* and DEL_* in the WGSL).
pub(crate) struct BlockLayout {
    pub act_a1: usize,
    pub act_a2: usize,
    pub act_c1: usize,
    pub act_c2: usize,
    pub act_stride: usize,
    pub del_d2: usize,
    pub del_dz: usize,
    pub del_e1: usize,
    pub del_e2: usize,
    pub del_dv: usize,
    pub del_stride: usize,
}

impl BlockLayout {
    pub fn new(d: &ShaderDims) -> Self {
        let (obs, h1, h2, na) = (
            d.obs_dim() as usize,
            d.h1 as usize,
            d.h2 as usize,
            d.n_actions as usize,
        );
        let act_a1 = obs;
        let act_a2 = act_a1 + h1;
        let act_c1 = act_a2 + h2;
        let act_c2 = act_c1 + h1;
        let del_d2 = h1;
        let del_dz = del_d2 + h2;
        let del_e1 = del_dz + na;
        let del_e2 = del_e1 + h1;
        let del_dv = del_e2 + h2;
        BlockLayout {
            act_a1,
            act_a2,
            act_c1,
            act_c2,
            act_stride: act_c2 + h2,
            del_d2,
            del_dz,
            del_e1,
            del_e2,
            del_dv,
            del_stride: del_dv + 1,
        }
    }
}

/// The buffers the grad kernel reads.
pub struct GradInputs<'a> {
    pub params: &'a [f32],
    pub agents: &'a [AgentParams],
    pub obs: &'a [f32],
    pub transitions: &'a [Transition],
    pub adv_ret: &'a [[f32; 2]],
    pub perm: &'a [u32],
    pub adv_norm: &'a [[f32; 2]],
}

/// One block's per-sample activations, output gradients and loss terms.
pub(crate) struct Block {
    pub acts: Vec<f32>,
    pub dels: Vec<f32>,
    pub stats: Vec<f32>,
}

/// A block's samples, gathered from their places in the batch.
pub(crate) struct Gathered {
    pub count: usize,
    pub agent: usize,
    pub trs: [Transition; GRAD_THREADS as usize],
    pub ars: [[f32; 2]; GRAD_THREADS as usize],
    /// `[sample][obs_dim]`.
    pub xs: [f32; GRAD_THREADS as usize * 20],
}

/// The policy term of one sample: d(loss)/d(logp of the action taken) and the
/// sample's actor loss. a2c's `-logp * A`, or PPO's clipped surrogate, whose
/// gradient is zero where the clipped side is the larger (the WGSL's
/// `select` in `sample_backward`). The lane engine calls it per lane, so
/// both compute the same bits.
pub(crate) fn policy_terms(
    p: &GradParams,
    clip_coef: f32,
    adv: f32,
    ratio: f32,
    logp_a: f32,
) -> (f32, f32) {
    if p.loss == LOSS_A2C {
        (-adv * p.inv_mb, -logp_a * adv)
    } else {
        let pg1 = -adv * ratio;
        let pg2 = -adv * ratio.clamp(1.0 - clip_coef, 1.0 + clip_coef);
        (
            if pg1 >= pg2 {
                -adv * ratio * p.inv_mb
            } else {
                0.0
            },
            pg1.max(pg2),
        )
    }
}

fn sample_backward(
    d: &ShaderDims,
    l: &BlockLayout,
    p: &GradParams,
    inp: &GradInputs,
    blk: &mut Block,
    (j, agent): (usize, usize),
    (tr, ar, x): (Transition, [f32; 2], &[f32]),
) {
    let hp = &inp.agents[agent];
    let net = NetLayout::new(d);
    let (od, n1, n2, na) = (
        d.obs_dim() as usize,
        d.h1 as usize,
        d.h2 as usize,
        d.n_actions as usize,
    );
    let actor = agent * d.agent_params() as usize;
    let critic = actor + d.actor_params() as usize;
    let params = inp.params;
    let mut h1 = [0.0f32; 64];
    let mut h2 = [0.0f32; 64];
    let mut logp = [0.0f32; 4];
    trunk_forward(d, params, actor, x, &mut h1, &mut h2);
    actor_head(d, params, actor, &h2, &mut logp);
    log_softmax(&mut logp[..na]);
    let mut entropy = 0.0f32;
    for &lp in &logp[..na] {
        entropy -= exp(lp) * lp;
    }
    let mut adv = ar[0];
    if p.norm_adv == 1 {
        let nrm = inp.adv_norm[agent * p.minibatches as usize + p.mb_index as usize];
        adv = (adv - nrm[0]) * nrm[1];
    }
    // An action past the policy's (a caller's transitions) reads the last
    // one, as the WGSL does, instead of past the array.
    let logp_a = logp[(tr.action as usize).min(na - 1)];
    let log_ratio = logp_a - tr.logp;
    let ratio = exp(log_ratio);
    let (g_logp, actor_loss) = policy_terms(p, hp.clip_coef, adv, ratio, logp_a);
    let st = &mut blk.stats[j * N_STATS..(j + 1) * N_STATS];
    st[STAT_ACTOR_LOSS] = actor_loss * p.inv_mb;
    st[STAT_ENTROPY] = entropy * p.inv_mb;
    st[STAT_APPROX_KL] = ((ratio - 1.0) - log_ratio) * p.inv_mb;
    st[STAT_CLIP_FRAC] = if (ratio - 1.0).abs() > hp.clip_coef {
        p.inv_mb
    } else {
        0.0
    };
    let dl = &mut blk.dels[j * l.del_stride..(j + 1) * l.del_stride];
    let ent_scale = hp.ent_coef * p.inv_mb;
    for k in 0..na {
        let pk = exp(logp[k]);
        let onehot = if k as u32 == tr.action { 1.0 } else { 0.0 };
        dl[l.del_dz + k] = g_logp * (onehot - pk) + ent_scale * pk * (logp[k] + entropy);
    }
    for i in 0..n2 {
        let mut acc = 0.0f32;
        for o in 0..na {
            acc += dl[l.del_dz + o] * params[actor + net.wh + o * n2 + i];
        }
        dl[l.del_d2 + i] = if h2[i] > 0.0 { acc } else { 0.0 };
    }
    for i in 0..n1 {
        let mut acc = 0.0f32;
        for o in 0..n2 {
            acc += dl[l.del_d2 + o] * params[actor + net.w2 + o * n1 + i];
        }
        dl[i] = if h1[i] > 0.0 { acc } else { 0.0 };
    }
    let ac = &mut blk.acts[j * l.act_stride..(j + 1) * l.act_stride];
    ac[..od].copy_from_slice(x);
    ac[l.act_a1..l.act_a1 + n1].copy_from_slice(&h1[..n1]);
    ac[l.act_a2..l.act_a2 + n2].copy_from_slice(&h2[..n2]);

    trunk_forward(d, params, critic, x, &mut h1, &mut h2);
    let v = critic_head(d, params, critic, &h2);
    let (dv, critic_loss) = if p.loss == LOSS_A2C {
        (-2.0 * (ar[1] - v) * p.inv_mb, (ar[1] - v) * (ar[1] - v))
    } else {
        let unclipped = (v - ar[1]) * (v - ar[1]);
        let mut clipped = unclipped;
        if p.clip_vloss == 1 {
            let vc = tr.value + (v - tr.value).clamp(-hp.clip_coef, hp.clip_coef);
            clipped = (vc - ar[1]) * (vc - ar[1]);
        }
        let dv = if unclipped >= clipped {
            hp.vf_coef * (v - ar[1]) * p.inv_mb
        } else {
            0.0
        };
        (dv, 0.5 * unclipped.max(clipped))
    };
    blk.stats[j * N_STATS + STAT_CRITIC_LOSS] = critic_loss * p.inv_mb;
    dl[l.del_dv] = dv;
    for i in 0..n2 {
        dl[l.del_e2 + i] = if h2[i] > 0.0 {
            dv * params[critic + net.wh + i]
        } else {
            0.0
        };
    }
    for i in 0..n1 {
        let mut acc = 0.0f32;
        for o in 0..n2 {
            acc += dl[l.del_e2 + o] * params[critic + net.w2 + o * n1 + i];
        }
        dl[l.del_e1 + i] = if h1[i] > 0.0 { acc } else { 0.0 };
    }
    ac[l.act_c1..l.act_c1 + n1].copy_from_slice(&h1[..n1]);
    ac[l.act_c2..l.act_c2 + n2].copy_from_slice(&h2[..n2]);
}

/// One layer's weight [n_out][n_in] then bias [n_out], summed over the block.
/// The WGSL gives each entry a thread that loops over the samples; here the
/// samples are the outer loop and every entry accumulates at once, which keeps
/// each entry's sum in the same order (bit-identical) but turns one long chain
/// of dependent adds per entry into rows of independent ones the compiler
/// vectorises.
fn layer_grad(
    l: &BlockLayout,
    blk: &Block,
    nb: usize,
    out: &mut [f32],
    n_out: usize,
    n_in: usize,
    del: usize,
    act: usize,
) {
    let (weights, biases) = out[..n_out * (n_in + 1)].split_at_mut(n_out * n_in);
    weights.fill(0.0);
    biases.fill(0.0);
    for s in 0..nb {
        let d = &blk.dels[s * l.del_stride + del..][..n_out];
        let a = &blk.acts[s * l.act_stride + act..][..n_in];
        for (row, &g) in weights.chunks_exact_mut(n_in).zip(d) {
            for (w, &x) in row.iter_mut().zip(a) {
                *w += g * x;
            }
        }
        for (b, &g) in biases.iter_mut().zip(d) {
            *b += g;
        }
    }
}

/// One workgroup, of agent `block / n_blocks`: writes its partial row `[GRAD_ROW]`.
pub fn workgroup(d: &ShaderDims, p: &GradParams, inp: &GradInputs, block: usize, row: &mut [f32]) {
    workgroup_with(d, p, inp, block, row, |l, blk, g| {
        let od = d.obs_dim() as usize;
        for j in 0..g.count {
            let x = &g.xs[j * od..(j + 1) * od];
            sample_backward(d, l, p, inp, blk, (j, g.agent), (g.trs[j], g.ars[j], x));
        }
    })
}

/// [`workgroup`] with `backward` filling the block's samples in (the twin
/// one sample at a time, the lane engine W at a time); the sums over the
/// block that follow are the same for both.
pub(crate) fn workgroup_with(
    d: &ShaderDims,
    p: &GradParams,
    inp: &GradInputs,
    block: usize,
    row: &mut [f32],
    backward: impl FnOnce(&BlockLayout, &mut Block, &Gathered),
) {
    let l = BlockLayout::new(d);
    let nb = d.grad_block() as usize;
    let mut blk = Block {
        acts: vec![0.0; nb * l.act_stride],
        dels: vec![0.0; nb * l.del_stride],
        stats: vec![0.0; nb * N_STATS],
    };
    // The block's samples sit at random places in the batch: gather them
    // first, in a loop of independent loads the CPU overlaps, instead of
    // stalling on one cache miss per sample inside the backward pass.
    let od = d.obs_dim() as usize;
    let agent = block / p.n_blocks as usize;
    let local = block - agent * p.n_blocks as usize;
    let count = (p.mb_size as usize).saturating_sub(local * nb).min(nb);
    let first = agent * p.batch as usize + p.mb_start as usize + local * nb;
    // A block holds at most GRAD_THREADS samples of at most 4 + 16 features.
    let mut g = Gathered {
        count,
        agent,
        trs: [Transition::default(); GRAD_THREADS as usize],
        ars: [[0.0f32; 2]; GRAD_THREADS as usize],
        xs: [0.0f32; GRAD_THREADS as usize * 20],
    };
    for (j, &sample) in inp.perm[first..first + count].iter().enumerate() {
        let sample = sample as usize;
        g.trs[j] = inp.transitions[sample];
        g.ars[j] = inp.adv_ret[sample];
        g.xs[j * od..(j + 1) * od].copy_from_slice(&inp.obs[sample * od..(sample + 1) * od]);
    }
    backward(&l, &mut blk, &g);
    let net = NetLayout::new(d);
    let (od, n1, n2, na) = (
        d.obs_dim() as usize,
        d.h1 as usize,
        d.h2 as usize,
        d.n_actions as usize,
    );
    let ap = d.actor_params() as usize;
    layer_grad(&l, &blk, nb, &mut row[net.w1..], n1, od, 0, 0);
    layer_grad(&l, &blk, nb, &mut row[net.w2..], n2, n1, l.del_d2, l.act_a1);
    layer_grad(&l, &blk, nb, &mut row[net.wh..], na, n2, l.del_dz, l.act_a2);
    layer_grad(&l, &blk, nb, &mut row[ap + net.w1..], n1, od, l.del_e1, 0);
    layer_grad(
        &l,
        &blk,
        nb,
        &mut row[ap + net.w2..],
        n2,
        n1,
        l.del_e2,
        l.act_c1,
    );
    layer_grad(
        &l,
        &blk,
        nb,
        &mut row[ap + net.wh..],
        1,
        n2,
        l.del_dv,
        l.act_c2,
    );
    let agent_p = d.agent_params() as usize;
    for k in 0..N_STATS {
        let mut acc = 0.0f32;
        for s in 0..nb {
            acc += blk.stats[s * N_STATS + k];
        }
        row[agent_p + k] = acc;
    }
}

/// The kernel over buffers in the order of [`crate::bindings::GradBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    run_with(d, b, workgroup)
}

/// [`run`] with `wg` as the workgroup.
pub(crate) fn run_with(
    d: &ShaderDims,
    b: &mut [&mut [u32]],
    wg: impl Fn(&ShaderDims, &GradParams, &GradInputs, usize, &mut [f32]) + Sync,
) {
    let [gradp, params, obs, transitions, adv_ret, perm, adv_norm, partials, agents] = b else {
        unreachable!("grad takes 9 bindings, as super::dispatch checked")
    };
    let p: GradParams = super::uniform(gradp);
    let inp = GradInputs {
        params: super::view(params),
        agents: super::view(agents),
        obs: super::view(obs),
        transitions: super::view(transitions),
        adv_ret: super::view(adv_ret),
        perm,
        adv_norm: super::view(adv_norm),
    };
    let row = d.grad_row();
    let partials: &mut [f32] = super::view_mut(partials);
    partials[..(p.agents * p.n_blocks) as usize * row]
        .par_chunks_mut(row)
        .enumerate()
        .for_each(|(block, out)| wg(d, &p, &inp, block, out));
}
