//! Twin of `shaders/grad.wgsl`: one workgroup's block of GRAD_BLOCK samples,
//! forward and backward per sample into "workgroup memory", then every
//! parameter's sum over the block in the kernel's fixed order: one chain per
//! entry over the block's samples in increasing order, a fused multiply-add a
//! sample for a weight (`fma(delta, activation, acc)`), an add for a bias or a
//! loss statistic, from +0. That order does not depend on how many samples the
//! GPU's workgroup memory holds at once, nor on the lane width: the lanes
//! compute the same chains, vectorised across entries instead of samples.

use super::math::exp;
use super::mlp::{actor_head, critic_head, grad_layers, log_softmax, trunk_forward, NetLayout};
use super::shuffle::Shuffle;
use crate::engine::consts::{
    GRAD_THREADS, LOSS_A2C, N_STATS, STAT_ACTOR_LOSS, STAT_APPROX_KL, STAT_CLIP_FRAC,
    STAT_CRITIC_LOSS, STAT_ENTROPY,
};
use crate::engine::layout::*;
use crate::engine::shaders::{ShaderDims, MAX_OBS_DIM};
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
        let (obs, h1, h2, na) = d.net_sizes();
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
    /// `[K]` each agent's key of the epoch's sample order.
    pub shuffle_keys: &'a [u32],
    pub adv_norm: &'a [[f32; 2]],
}

/// One block's per-sample activations, output gradients and loss terms.
struct Block {
    pub acts: Vec<f32>,
    pub dels: Vec<f32>,
    pub stats: Vec<f32>,
}

/// A block's samples, gathered from their places in the batch ([`gather`]):
/// at most GRAD_THREADS samples of at most [`MAX_OBS_DIM`] features.
pub(crate) struct Gathered {
    pub count: usize,
    pub agent: usize,
    pub trs: [Transition; GRAD_THREADS as usize],
    pub ars: [[f32; 2]; GRAD_THREADS as usize],
    /// `[sample][obs_dim]`.
    pub xs: [f32; GRAD_THREADS as usize * MAX_OBS_DIM],
}

impl Gathered {
    pub fn new() -> Box<Self> {
        Box::new(Gathered {
            count: 0,
            agent: 0,
            trs: [Transition::default(); GRAD_THREADS as usize],
            ars: [[0.0f32; 2]; GRAD_THREADS as usize],
            xs: [0.0f32; GRAD_THREADS as usize * MAX_OBS_DIM],
        })
    }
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

/// The actor's part of one sample's loss, from its log-probabilities `logp`
/// (`[n_actions]`): writes d(loss)/d(logits) into `dz` and the actor's loss
/// statistics into `st` (`[N_STATS]`), each already divided by the minibatch
/// size. The twin and the lanes call it per sample, so both compute the
/// same bits.
pub(crate) fn actor_terms(
    p: &GradParams,
    hp: &AgentParams,
    adv_norm: Option<[f32; 2]>,
    logp: &[f32],
    (tr, adv): (&Transition, f32),
    dz: &mut [f32],
    st: &mut [f32],
) {
    let na = logp.len();
    let mut entropy = 0.0f32;
    for &lp in logp {
        entropy -= exp(lp) * lp;
    }
    let mut adv = adv;
    if let Some(nrm) = adv_norm {
        adv = (adv - nrm[0]) * nrm[1];
    }
    // An action past the policy's (a caller's transitions) reads the last
    // one, as the WGSL does, instead of past the array.
    let logp_a = logp[(tr.action as usize).min(na - 1)];
    let log_ratio = logp_a - tr.logp;
    let ratio = exp(log_ratio);
    let (g_logp, actor_loss) = policy_terms(p, hp.clip_coef, adv, ratio, logp_a);
    st[STAT_ACTOR_LOSS] = actor_loss * p.inv_mb;
    st[STAT_ENTROPY] = entropy * p.inv_mb;
    st[STAT_APPROX_KL] = ((ratio - 1.0) - log_ratio) * p.inv_mb;
    st[STAT_CLIP_FRAC] = if (ratio - 1.0).abs() > hp.clip_coef {
        p.inv_mb
    } else {
        0.0
    };
    let ent_scale = hp.ent_coef * p.inv_mb;
    for k in 0..na {
        let pk = exp(logp[k]);
        let onehot = if k as u32 == tr.action { 1.0 } else { 0.0 };
        dz[k] = g_logp * (onehot - pk) + ent_scale * pk * (logp[k] + entropy);
    }
}

/// The critic's part of one sample's loss from its value `v`: d(loss)/dv
/// and the critic-loss statistic, divided by the minibatch size.
pub(crate) fn critic_terms(
    p: &GradParams,
    hp: &AgentParams,
    v: f32,
    tr: &Transition,
    ret: f32,
) -> (f32, f32) {
    let (dv, critic_loss) = if p.loss == LOSS_A2C {
        (-2.0 * (ret - v) * p.inv_mb, (ret - v) * (ret - v))
    } else {
        let unclipped = (v - ret) * (v - ret);
        let mut clipped = unclipped;
        let mut vc = v;
        if p.clip_vloss == 1 {
            vc = tr.value + (v - tr.value).clamp(-hp.clip_coef, hp.clip_coef);
            clipped = (vc - ret) * (vc - ret);
        }
        // The larger term's derivative. Inside the clip range the clipped
        // value is v up to rounding and its derivative passes through the
        // clamp (as torch.clamp's does, bounds included); outside it is 0.
        let inside = (v - tr.value).abs() <= hp.clip_coef;
        let dv = if unclipped >= clipped {
            hp.vf_coef * (v - ret) * p.inv_mb
        } else if inside {
            hp.vf_coef * (vc - ret) * p.inv_mb
        } else {
            0.0
        };
        (dv, 0.5 * unclipped.max(clipped))
    };
    (dv, critic_loss * p.inv_mb)
}

/// The advantage normalisation of `agent`'s current minibatch, when on.
pub(crate) fn adv_norm(p: &GradParams, inp: &GradInputs, agent: usize) -> Option<[f32; 2]> {
    (p.norm_adv == 1).then(|| inp.adv_norm[agent * p.minibatches as usize + p.mb_index as usize])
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
    let (od, n1, n2, na) = d.net_sizes();
    let actor = agent * d.agent_params() as usize;
    let critic = actor + d.actor_params() as usize;
    let params = inp.params;
    let mut h1 = [0.0f32; 64];
    let mut h2 = [0.0f32; 64];
    let mut logp = [0.0f32; 4];
    trunk_forward(d, params, actor, x, &mut h1, &mut h2);
    actor_head(d, params, actor, &h2, &mut logp);
    log_softmax(&mut logp[..na]);
    let st = &mut blk.stats[j * N_STATS..(j + 1) * N_STATS];
    let dl = &mut blk.dels[j * l.del_stride..(j + 1) * l.del_stride];
    actor_terms(
        p,
        hp,
        adv_norm(p, inp, agent),
        &logp[..na],
        (&tr, ar[0]),
        &mut dl[l.del_dz..l.del_dz + na],
        st,
    );
    for i in 0..n2 {
        let mut acc = 0.0f32;
        for o in 0..na {
            acc = dl[l.del_dz + o].mul_add(params[actor + net.wh + o * n2 + i], acc);
        }
        dl[l.del_d2 + i] = if h2[i] > 0.0 { acc } else { 0.0 };
    }
    for i in 0..n1 {
        let mut acc = 0.0f32;
        for o in 0..n2 {
            acc = dl[l.del_d2 + o].mul_add(params[actor + net.w2 + o * n1 + i], acc);
        }
        dl[i] = if h1[i] > 0.0 { acc } else { 0.0 };
    }
    let ac = &mut blk.acts[j * l.act_stride..(j + 1) * l.act_stride];
    ac[..od].copy_from_slice(x);
    ac[l.act_a1..l.act_a1 + n1].copy_from_slice(&h1[..n1]);
    ac[l.act_a2..l.act_a2 + n2].copy_from_slice(&h2[..n2]);

    trunk_forward(d, params, critic, x, &mut h1, &mut h2);
    let v = critic_head(d, params, critic, &h2);
    let (dv, critic_loss) = critic_terms(p, hp, v, &tr, ar[1]);
    blk.stats[j * N_STATS + STAT_CRITIC_LOSS] = critic_loss;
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
            acc = dl[l.del_e2 + o].mul_add(params[critic + net.w2 + o * n1 + i], acc);
        }
        dl[l.del_e1 + i] = if h1[i] > 0.0 { acc } else { 0.0 };
    }
    ac[l.act_c1..l.act_c1 + n1].copy_from_slice(&h1[..n1]);
    ac[l.act_c2..l.act_c2 + n2].copy_from_slice(&h2[..n2]);
}

/// One layer's weight [n_out][n_in] then bias [n_out], summed over the
/// block's `nb` samples: weights as fused multiply-add chains, biases as adds.
#[allow(clippy::too_many_arguments)]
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
    let d = |s: usize, o: usize| blk.dels[s * l.del_stride + del + o];
    for (q, o_q) in out[..n_out * (n_in + 1)].iter_mut().enumerate() {
        let mut acc = 0.0f32;
        if q < n_out * n_in {
            let (o, i) = (q / n_in, q % n_in);
            for s in 0..nb {
                acc = d(s, o).mul_add(blk.acts[s * l.act_stride + act + i], acc);
            }
        } else {
            for s in 0..nb {
                acc += d(s, q - n_out * n_in);
            }
        }
        *o_q = acc;
    }
}

/// Block `block`'s agent, its first position in the agent's order and its
/// sample count (the last block of a minibatch may hold fewer).
pub(crate) fn block_positions(d: &ShaderDims, p: &GradParams, block: usize) -> (usize, u32, usize) {
    let nb = d.grad_block() as usize;
    let agent = block / p.n_blocks as usize;
    let local = block - agent * p.n_blocks as usize;
    let count = (p.mb_size as usize).saturating_sub(local * nb).min(nb);
    (agent, p.mb_start + (local * nb) as u32, count)
}

/// The block's samples, gathered from their places in the batch. They sit
/// at random places: a loop of independent loads the CPU overlaps, instead
/// of one cache miss per sample stalling the backward pass.
pub(crate) fn gather(
    d: &ShaderDims,
    p: &GradParams,
    inp: &GradInputs,
    block: usize,
    g: &mut Gathered,
) {
    let (agent, first, count) = block_positions(d, p, block);
    let order = Shuffle::new(inp.shuffle_keys[agent], p.batch);
    let mut samples = [0u32; GRAD_THREADS as usize];
    for (j, s) in samples[..count].iter_mut().enumerate() {
        *s = order.sample_at(p, agent as u32, first + j as u32);
    }
    gather_samples(d, inp, agent, &samples[..count], g);
}

/// Copies `samples` (indices into the `[T][N]` buffers) of `agent` into `g`.
pub(crate) fn gather_samples(
    d: &ShaderDims,
    inp: &GradInputs,
    agent: usize,
    samples: &[u32],
    g: &mut Gathered,
) {
    let od = d.obs_dim() as usize;
    g.count = samples.len();
    g.agent = agent;
    for (j, &sample) in samples.iter().enumerate() {
        let sample = sample as usize;
        g.trs[j] = inp.transitions[sample];
        g.ars[j] = inp.adv_ret[sample];
        g.xs[j * od..(j + 1) * od].copy_from_slice(&inp.obs[sample * od..(sample + 1) * od]);
    }
}

/// One workgroup, of agent `block / n_blocks`: writes its partial row `[GRAD_ROW]`.
pub fn workgroup(d: &ShaderDims, p: &GradParams, inp: &GradInputs, block: usize, row: &mut [f32]) {
    let l = BlockLayout::new(d);
    let nb = d.grad_block() as usize;
    let mut blk = Block {
        acts: vec![0.0; nb * l.act_stride],
        dels: vec![0.0; nb * l.del_stride],
        stats: vec![0.0; nb * N_STATS],
    };
    let mut g = Gathered::new();
    gather(d, p, inp, block, &mut g);
    let od = d.obs_dim() as usize;
    let nb = g.count;
    for j in 0..nb {
        let x = &g.xs[j * od..(j + 1) * od];
        sample_backward(
            d,
            &l,
            p,
            inp,
            &mut blk,
            (j, g.agent),
            (g.trs[j], g.ars[j], x),
        );
    }
    // Each layer's output deltas and input activations in the block's
    // memory (the first layer's deltas and the observation both start at 0).
    let slots = [
        (0, 0),
        (l.del_d2, l.act_a1),
        (l.del_dz, l.act_a2),
        (l.del_e1, 0),
        (l.del_e2, l.act_c1),
        (l.del_dv, l.act_c2),
    ];
    for (g, (del, act)) in grad_layers(d).into_iter().zip(slots) {
        layer_grad(&l, &blk, nb, &mut row[g.at..], g.n_out, g.n_in, del, act);
    }
    let agent_p = d.agent_params() as usize;
    for k in 0..N_STATS {
        let mut acc = 0.0f32;
        for s in 0..nb {
            acc += blk.stats[s * N_STATS + k];
        }
        row[agent_p + k] = acc;
    }
}

/// The kernel over buffers in the order of [`crate::engine::bindings::GradBindings`], which
/// [`super::dispatch`] checked against the kernel's contract.
pub(crate) fn run(d: &ShaderDims, b: &mut [&mut [u32]]) {
    run_with(
        d,
        b,
        || (),
        |_, d, p, inp, block, row| workgroup(d, p, inp, block, row),
    )
}

/// [`run`] with `wg` as the workgroup, given scratch of its thread made by `init`.
pub(crate) fn run_with<S>(
    d: &ShaderDims,
    b: &mut [&mut [u32]],
    init: impl Fn() -> S + Sync + Send,
    wg: impl Fn(&mut S, &ShaderDims, &GradParams, &GradInputs, usize, &mut [f32]) + Sync + Send,
) {
    let [gradp, params, obs, transitions, adv_ret, keys, adv_norm, partials, agents] = b else {
        unreachable!("grad takes 9 bindings, as super::dispatch checked")
    };
    let p: GradParams = super::uniform(gradp);
    let inp = GradInputs {
        params: super::view(params),
        agents: super::view(agents),
        obs: super::view(obs),
        transitions: super::view(transitions),
        adv_ret: super::view(adv_ret),
        shuffle_keys: keys,
        adv_norm: super::view(adv_norm),
    };
    let row = d.grad_row();
    let partials: &mut [f32] = super::view_mut(partials);
    partials[..(p.agents * p.n_blocks) as usize * row]
        .par_chunks_mut(row)
        .enumerate()
        .for_each_init(init, |scratch, (block, out)| {
            wg(scratch, d, &p, &inp, block, out)
        });
}
