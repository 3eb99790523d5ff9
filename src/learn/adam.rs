//! Host-side optimiser: Adam as PyTorch computes it (`torch.optim.Adam`,
//! single-tensor path: bias corrections in double precision, moments and
//! parameters in f32), global gradient-norm clipping and the linear
//! learning-rate schedule.

/// Adam state for one agent's parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Steps taken so far (PyTorch's `state['step']`).
    pub step: u64,
    /// First moments (`exp_avg`).
    pub m: Vec<f32>,
    /// Second moments (`exp_avg_sq`).
    pub v: Vec<f32>,
}

impl Adam {
    pub fn new(n: usize, beta1: f64, beta2: f64, eps: f64) -> Self {
        Adam {
            beta1,
            beta2,
            eps,
            step: 0,
            m: vec![0.0; n],
            v: vec![0.0; n],
        }
    }

    /// The state as bytes (moments, then the step count), for checks that
    /// ranks agree.
    pub fn state_bytes(&self) -> Vec<u8> {
        let mut bytes: Vec<u8> = bytemuck::cast_slice(&self.m).to_vec();
        bytes.extend_from_slice(bytemuck::cast_slice(&self.v));
        bytes.extend_from_slice(&self.step.to_le_bytes());
        bytes
    }

    /// One step of `params -= lr * m_hat / (sqrt(v_hat) + eps)` in PyTorch's operation order.
    pub fn step(&mut self, params: &mut [f32], grad: &[f32], lr: f64) {
        assert_eq!(params.len(), grad.len());
        self.step += 1;
        let t = self.step as i32;
        let bias_correction1 = 1.0 - self.beta1.powi(t);
        let bias_correction2 = 1.0 - self.beta2.powi(t);
        let step_size = (lr / bias_correction1) as f32;
        let bc2_sqrt = bias_correction2.sqrt() as f32;
        let (w1, b2, w2, eps) = (
            (1.0 - self.beta1) as f32,
            self.beta2 as f32,
            (1.0 - self.beta2) as f32,
            self.eps as f32,
        );
        for i in 0..params.len() {
            let g = grad[i];
            // exp_avg.lerp_(grad, 1 - beta1)
            self.m[i] += w1 * (g - self.m[i]);
            // exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
            self.v[i] = self.v[i] * b2 + w2 * g * g;
            let denom = self.v[i].sqrt() / bc2_sqrt + eps;
            params[i] -= step_size * (self.m[i] / denom);
        }
    }
}

/// The gradient's global L2 norm before clipping; scales `grad` in place to
/// at most `max_norm` as `torch.nn.utils.clip_grad_norm_` does (no clipping when 0).
pub fn clip_grad_norm(grad: &mut [f32], max_norm: f32) -> f64 {
    let norm = grad
        .iter()
        .map(|&g| (g as f64) * (g as f64))
        .sum::<f64>()
        .sqrt();
    if max_norm > 0.0 {
        let coef = (max_norm as f64 / (norm + 1e-6)).min(1.0) as f32;
        if coef < 1.0 {
            for g in grad.iter_mut() {
                *g *= coef;
            }
        }
    }
    norm
}

/// CleanRL's schedule: update u of U (1-based) uses lr * (1 - (u - 1) / U).
pub fn annealed_lr(lr: f64, update: u32, updates: u32) -> f64 {
    let frac = 1.0 - (update.saturating_sub(1)) as f64 / updates.max(1) as f64;
    lr * frac
}
