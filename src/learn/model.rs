//! The agent's parameter vector: layer names and shapes as PyTorch's
//! `nn.Sequential(Linear, ReLU, Linear, ReLU, Linear)` (`actor.0.weight`
//! [out, in], ...), at the offsets of `shaders/shared/layout.wgsl`, and the
//! initialisation rules.

use crate::config::Init;
use crate::engine::shaders::ShaderDims;

/// One tensor of the parameter vector.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub name: String,
    /// `[out, in]` for weights, `[out]` for biases.
    pub shape: Vec<usize>,
    /// Offset in the agent's parameter vector.
    pub offset: usize,
}

impl Tensor {
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The agent's tensors in storage order: actor, then critic.
pub fn tensors(d: &ShaderDims) -> Vec<Tensor> {
    let (obs, h1, h2, na) = d.net_sizes();
    let mut out = Vec::new();
    let mut offset = 0;
    for (net, head) in [("actor", na), ("critic", 1)] {
        for (idx, (o, i)) in [(0, (h1, obs)), (2, (h2, h1)), (4, (head, h2))] {
            out.push(Tensor {
                name: format!("{net}.{idx}.weight"),
                shape: vec![o, i],
                offset,
            });
            offset += o * i;
            out.push(Tensor {
                name: format!("{net}.{idx}.bias"),
                shape: vec![o],
                offset,
            });
            offset += o;
        }
    }
    debug_assert_eq!(offset, d.agent_params() as usize);
    out
}

/// SplitMix64: the host's seeded stream for initialisation and minibatch order.
#[derive(Clone, Debug)]
pub struct HostRng(u64);

impl HostRng {
    pub fn new(seed: u64, stream: u64) -> Self {
        let mut r = HostRng(seed ^ stream.wrapping_mul(0xD134_2543_DE82_EF95));
        r.next_u64();
        r
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in 0..n.
    pub fn below(&mut self, n: u32) -> u32 {
        (((self.next_u64() >> 32) * n as u64) >> 32) as u32
    }
    pub fn gaussian(&mut self) -> f64 {
        let u1 = 1.0 - self.unit();
        let u2 = self.unit();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// A fresh parameter vector for one agent.
pub fn init_params(d: &ShaderDims, init: Init, seed: u32) -> Vec<f32> {
    let mut params = vec![0.0f32; d.agent_params() as usize];
    let mut rng = HostRng::new(seed as u64, 0x1A17);
    let ts = tensors(d);
    for pair in ts.chunks(2) {
        let (w, b) = (&pair[0], &pair[1]);
        let (rows, cols) = (w.shape[0], w.shape[1]);
        match init {
            Init::Pytorch => {
                let bound = 1.0 / (cols as f64).sqrt();
                for p in &mut params[w.offset..w.offset + w.len()] {
                    *p = ((rng.unit() * 2.0 - 1.0) * bound) as f32;
                }
                for p in &mut params[b.offset..b.offset + b.len()] {
                    *p = ((rng.unit() * 2.0 - 1.0) * bound) as f32;
                }
            }
            Init::Orthogonal => {
                let gain = match w.name.as_str() {
                    "actor.4.weight" => 0.01,
                    "critic.4.weight" => 1.0,
                    _ => std::f64::consts::SQRT_2,
                };
                let q = orthogonal(rows, cols, &mut rng);
                for (p, v) in params[w.offset..w.offset + w.len()].iter_mut().zip(q) {
                    *p = (v * gain) as f32;
                }
            }
        }
    }
    params
}

/// A rows x cols matrix (row-major) with orthonormal rows or columns, as
/// `torch.nn.init.orthogonal_`: Gram-Schmidt on a Gaussian matrix.
fn orthogonal(rows: usize, cols: usize, rng: &mut HostRng) -> Vec<f64> {
    let (long, short) = (rows.max(cols), rows.min(cols));
    // `short` vectors of length `long`.
    let mut q: Vec<Vec<f64>> = (0..short)
        .map(|_| (0..long).map(|_| rng.gaussian()).collect())
        .collect();
    for k in 0..short {
        for j in 0..k {
            let dot: f64 = (0..long).map(|i| q[k][i] * q[j][i]).sum();
            let qj = q[j].clone();
            for (v, w) in q[k].iter_mut().zip(&qj) {
                *v -= dot * w;
            }
        }
        let norm = q[k].iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
        for v in q[k].iter_mut() {
            *v /= norm;
        }
    }
    let mut out = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            out[r * cols + c] = if rows >= cols { q[c][r] } else { q[r][c] };
        }
    }
    out
}
