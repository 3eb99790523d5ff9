//! The gradient kernel with W samples of a block in lanes: forward and
//! backward of the actor and critic per lane, the twin's f32 operations in
//! the twin's order (`super::super::grad::sample_backward`), into the same
//! per-sample activations and output gradients.
//!
//! The weight gradients are then summed by the twin's own code
//! (`grad::workgroup_with`): for each parameter, over the block's samples
//! 0, 1, ... in order, as `shaders/grad.wgsl` sums them in workgroup memory;
//! `grad_reduce` then adds the blocks' partial rows in block order. Every sum
//! has one fixed order, whatever the lane width or the thread count, so the
//! result is bit-reproducible and bit-identical to the twin's.

use super::mlp::Trunk;
use super::width::{self, LaneFn, Width};
use crate::consts::{
    LOSS_A2C, N_STATS, STAT_ACTOR_LOSS, STAT_APPROX_KL, STAT_CLIP_FRAC, STAT_CRITIC_LOSS,
    STAT_ENTROPY,
};
use crate::cpu::grad::{self, Block, BlockLayout, Gathered, GradInputs};
use crate::cpu::math::exp;
use crate::cpu::mlp::NetLayout;
use crate::layout::GradParams;
use crate::shaders::ShaderDims;

/// The grad kernel over its bindings ([`crate::bindings::GradBindings`], checked) at `width`.
pub(crate) fn run_grad(w: Width, d: &ShaderDims, b: &mut [&mut [u32]]) {
    grad::run_with(d, b, |d, p, inp, block, row| {
        grad::workgroup_with(d, p, inp, block, row, |l, blk, g| {
            width::run(
                w,
                Backward {
                    d,
                    p,
                    inp,
                    l,
                    blk,
                    g,
                },
            )
        })
    })
}

struct Backward<'a> {
    d: &'a ShaderDims,
    p: &'a GradParams,
    inp: &'a GradInputs<'a>,
    l: &'a BlockLayout,
    blk: &'a mut Block,
    g: &'a Gathered,
}

impl LaneFn for Backward<'_> {
    type Out = ();
    #[inline(always)]
    fn call<const W: usize>(self) {
        let mut j0 = 0;
        while j0 < self.g.count {
            let n = W.min(self.g.count - j0);
            backward::<W>(self.d, self.p, self.inp, self.l, self.blk, self.g, j0, n);
            j0 += n;
        }
    }
}

/// Samples `j0..j0 + n` of the block (n <= W; lanes past n repeat sample
/// `j0 + n - 1` and are not stored).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn backward<const W: usize>(
    d: &ShaderDims,
    p: &GradParams,
    inp: &GradInputs,
    l: &BlockLayout,
    blk: &mut Block,
    g: &Gathered,
    j0: usize,
    n: usize,
) {
    let agent = g.agent;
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
    let j = |lane: usize| j0 + lane.min(n - 1);
    let mut x = [[0.0f32; W]; 20];
    for (k, xk) in x[..od].iter_mut().enumerate() {
        for lane in 0..W {
            xk[lane] = g.xs[j(lane) * od + k];
        }
    }
    let action: [u32; W] = std::array::from_fn(|lane| g.trs[j(lane)].action);
    let old_logp: [f32; W] = std::array::from_fn(|lane| g.trs[j(lane)].logp);
    let old_value: [f32; W] = std::array::from_fn(|lane| g.trs[j(lane)].value);
    let ar: [[f32; 2]; W] = std::array::from_fn(|lane| g.ars[j(lane)]);

    let mut t = Trunk::<W>::new();
    let mut logp = [[0.0f32; W]; 4];
    t.forward(d, params, actor, &x);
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
        let logp_a = logp[(action[lane] as usize).min(na - 1)][lane];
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
    let mut d2 = [[0.0f32; W]; 64];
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
    let mut d1 = [[0.0f32; W]; 64];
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
    for lane in 0..n {
        let jj = j0 + lane;
        let ac = &mut blk.acts[jj * l.act_stride..(jj + 1) * l.act_stride];
        for k in 0..od {
            ac[k] = x[k][lane];
        }
        for i in 0..n1 {
            ac[l.act_a1 + i] = t.h1[i][lane];
        }
        for i in 0..n2 {
            ac[l.act_a2 + i] = t.h2[i][lane];
        }
        let dl = &mut blk.dels[jj * l.del_stride..(jj + 1) * l.del_stride];
        for k in 0..na {
            dl[l.del_dz + k] = dz[k][lane];
        }
        for i in 0..n2 {
            dl[l.del_d2 + i] = d2[i][lane];
        }
        for i in 0..n1 {
            dl[i] = d1[i][lane];
        }
    }

    t.forward(d, params, critic, &x);
    let v = t.critic(d, params, critic);
    let mut dv = [0.0f32; W];
    for lane in 0..W {
        let (ret, v) = (ar[lane][1], v[lane]);
        let (g, critic_loss) = if p.loss == LOSS_A2C {
            (-2.0 * (ret - v) * p.inv_mb, (ret - v) * (ret - v))
        } else {
            let unclipped = (v - ret) * (v - ret);
            let mut clipped = unclipped;
            if p.clip_vloss == 1 {
                let vc = old_value[lane] + (v - old_value[lane]).clamp(-hp.clip_coef, hp.clip_coef);
                clipped = (vc - ret) * (vc - ret);
            }
            let g = if unclipped >= clipped {
                hp.vf_coef * (v - ret) * p.inv_mb
            } else {
                0.0
            };
            (g, 0.5 * unclipped.max(clipped))
        };
        dv[lane] = g;
        stats[lane][STAT_CRITIC_LOSS] = critic_loss * p.inv_mb;
    }
    let mut e2 = [[0.0f32; W]; 64];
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
    let mut e1 = [[0.0f32; W]; 64];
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
    for lane in 0..n {
        let jj = j0 + lane;
        blk.stats[jj * N_STATS..(jj + 1) * N_STATS].copy_from_slice(&stats[lane]);
        let dl = &mut blk.dels[jj * l.del_stride..(jj + 1) * l.del_stride];
        dl[l.del_dv] = dv[lane];
        for i in 0..n2 {
            dl[l.del_e2 + i] = e2[i][lane];
        }
        for i in 0..n1 {
            dl[l.del_e1 + i] = e1[i][lane];
        }
        let ac = &mut blk.acts[jj * l.act_stride..(jj + 1) * l.act_stride];
        for i in 0..n1 {
            ac[l.act_c1 + i] = t.h1[i][lane];
        }
        for i in 0..n2 {
            ac[l.act_c2 + i] = t.h2[i][lane];
        }
    }
}
