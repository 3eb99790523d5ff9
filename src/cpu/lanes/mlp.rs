//! Twin of `shaders/shared/mlp.wgsl` in lanes: the dense layers, actor
//! log-softmax and critic head of W inputs at once, each lane summing in the
//! scalar twin's order (`super::super::mlp`), a fused multiply-add a term.

use crate::cpu::math::{exp, ln};
use crate::cpu::mlp::NetLayout;
use crate::engine::shaders::ShaderDims;

/// The largest hidden layer.
pub(crate) const MAX_HIDDEN: usize = 64;

/// `dense_relu` of the twin's MLP in lanes: each output is the twin's chain
/// b, then fma(w_i, x_i, acc) for i = 0, 1, ..., per lane. Outputs go eight
/// at a time: each input vector loaded serves eight chains, enough
/// independent ones to keep both FMA units of a core busy.
#[inline(always)]
pub(crate) fn dense_relu<const W: usize>(
    w: &[f32],
    b: &[f32],
    x: &[[f32; W]],
    out: &mut [[f32; W]],
) {
    let n_out = out.len();
    // Every index the rows read, checked once here rather than per load.
    assert!(w.len() >= n_out * x.len() && b.len() >= n_out);
    let mut o = 0;
    while o + 8 <= n_out {
        dense_rows::<W, 8>(w, b, x, out, o);
        o += 8;
    }
    if o + 4 <= n_out {
        dense_rows::<W, 4>(w, b, x, out, o);
        o += 4;
    }
    while o < n_out {
        dense_rows::<W, 1>(w, b, x, out, o);
        o += 1;
    }
}

/// Outputs `o..o + R` of [`dense_relu`], which checked the bounds.
#[inline(always)]
fn dense_rows<const W: usize, const R: usize>(
    w: &[f32],
    b: &[f32],
    x: &[[f32; W]],
    out: &mut [[f32; W]],
    o: usize,
) {
    let n_in = x.len();
    let mut acc: [[f32; W]; R] = std::array::from_fn(|r| [b[o + r]; W]);
    for (i, xi) in x.iter().enumerate() {
        for (r, acc) in acc.iter_mut().enumerate() {
            // SAFETY: (o + r) * n_in + i < n_out * n_in <= w.len(), asserted.
            let wi = unsafe { *w.get_unchecked((o + r) * n_in + i) };
            for l in 0..W {
                acc[l] = wi.mul_add(xi[l], acc[l]);
            }
        }
    }
    for (r, acc) in acc.iter().enumerate() {
        for l in 0..W {
            out[o + r][l] = acc[l].max(0.0);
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
                    acc[l] = wi.mul_add(hi[l], acc[l]);
                }
            }
            logp[o] = acc;
        }
        log_softmax(&mut logp[..na]);
    }

    /// `critic_head`, in lanes.
    #[inline(always)]
    pub fn critic(&self, d: &ShaderDims, params: &[f32], base: usize) -> [f32; W] {
        let wh = base + NetLayout::new(d).wh;
        let n2 = d.h2 as usize;
        let mut acc = [params[wh + n2]; W];
        for (wi, hi) in params[wh..wh + n2].iter().zip(&self.h2[..n2]) {
            for l in 0..W {
                acc[l] = wi.mul_add(hi[l], acc[l]);
            }
        }
        acc
    }
}

/// The twin's `log_softmax` of W sets of logits at once (`z[k][lane]`), in
/// place, each lane the twin's operations in its order.
#[inline(always)]
pub(crate) fn log_softmax<const W: usize>(z: &mut [[f32; W]]) {
    let mut m = z[0];
    for v in &z[1..] {
        for l in 0..W {
            m[l] = m[l].max(v[l]);
        }
    }
    let mut sum = [0.0f32; W];
    for v in z.iter() {
        for l in 0..W {
            sum[l] += exp(v[l] - m[l]);
        }
    }
    let log_sum: [f32; W] = std::array::from_fn(|l| m[l] + ln(sum[l]));
    for v in z.iter_mut() {
        for l in 0..W {
            v[l] -= log_sum[l];
        }
    }
}
