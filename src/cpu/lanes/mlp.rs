//! Twin of `shaders/shared/mlp.wgsl` in lanes: the dense layers, actor
//! log-softmax and critic head of W inputs at once, each lane summing in the
//! scalar twin's order (`super::super::mlp`).

use crate::cpu::math::{exp, ln};
use crate::cpu::mlp::NetLayout;
use crate::shaders::ShaderDims;

/// The largest hidden layer.
pub(crate) const MAX_HIDDEN: usize = 64;

/// `dense_relu` of the twin's MLP in lanes: each output is
/// b + w0 x0 + w1 x1 + ... in that order, per lane.
#[inline(always)]
pub(crate) fn dense_relu<const W: usize>(
    w: &[f32],
    b: &[f32],
    x: &[[f32; W]],
    out: &mut [[f32; W]],
) {
    let n_in = x.len();
    for (o, (v, &bias)) in out.iter_mut().zip(b).enumerate() {
        let row = &w[o * n_in..(o + 1) * n_in];
        let mut acc = [bias; W];
        for (wi, xi) in row.iter().zip(x) {
            for l in 0..W {
                acc[l] += wi * xi[l];
            }
        }
        for l in 0..W {
            v[l] = acc[l].max(0.0);
        }
    }
}

pub(crate) struct Trunk<const W: usize> {
    pub h1: [[f32; W]; MAX_HIDDEN],
    pub h2: [[f32; W]; MAX_HIDDEN],
}

impl<const W: usize> Trunk<W> {
    #[inline(always)]
    pub fn new() -> Self {
        Trunk {
            h1: [[0.0; W]; MAX_HIDDEN],
            h2: [[0.0; W]; MAX_HIDDEN],
        }
    }

    /// `trunk_forward` of the network at `base`.
    #[inline(always)]
    pub fn forward(&mut self, d: &ShaderDims, params: &[f32], base: usize, x: &[[f32; W]]) {
        let l = NetLayout::new(d);
        let (od, n1, n2) = (d.obs_dim() as usize, d.h1 as usize, d.h2 as usize);
        dense_relu(
            &params[base + l.w1..base + l.b1],
            &params[base + l.b1..base + l.b1 + n1],
            &x[..od],
            &mut self.h1[..n1],
        );
        dense_relu(
            &params[base + l.w2..base + l.b2],
            &params[base + l.b2..base + l.b2 + n2],
            &self.h1[..n1],
            &mut self.h2[..n2],
        );
    }

    /// `actor_head` then `log_softmax`, in lanes.
    #[inline(always)]
    pub fn actor_logp(
        &self,
        d: &ShaderDims,
        params: &[f32],
        base: usize,
        logp: &mut [[f32; W]; 4],
    ) {
        let wh = base + NetLayout::new(d).wh;
        let (n2, na) = (d.h2 as usize, d.n_actions as usize);
        for o in 0..na {
            let mut acc = [params[wh + na * n2 + o]; W];
            let row = &params[wh + o * n2..wh + (o + 1) * n2];
            for (wi, hi) in row.iter().zip(&self.h2[..n2]) {
                for l in 0..W {
                    acc[l] += wi * hi[l];
                }
            }
            logp[o] = acc;
        }
        let mut m = logp[0];
        for z in &logp[1..na] {
            for l in 0..W {
                m[l] = m[l].max(z[l]);
            }
        }
        let mut sum = [0.0f32; W];
        for z in &logp[..na] {
            for l in 0..W {
                sum[l] += exp(z[l] - m[l]);
            }
        }
        let mut log_sum = [0.0f32; W];
        for l in 0..W {
            log_sum[l] = m[l] + ln(sum[l]);
        }
        for z in &mut logp[..na] {
            for l in 0..W {
                z[l] -= log_sum[l];
            }
        }
    }

    /// `critic_head`, in lanes.
    #[inline(always)]
    pub fn critic(&self, d: &ShaderDims, params: &[f32], base: usize) -> [f32; W] {
        let wh = base + NetLayout::new(d).wh;
        let n2 = d.h2 as usize;
        let mut acc = [params[wh + n2]; W];
        for (wi, hi) in params[wh..wh + n2].iter().zip(&self.h2[..n2]) {
            for l in 0..W {
                acc[l] += wi * hi[l];
            }
        }
        acc
    }
}
