//! Host optimiser against hand-computed PyTorch-formula values.

use gridnav::learn::adam::{annealed_lr, clip_grad_norm, Adam};

/// torch.optim.Adam's update written out in f64 for one parameter.
fn torch_adam(p0: f64, grads: &[f64], lr: f64) -> Vec<f64> {
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8f64);
    let (mut p, mut m, mut v) = (p0, 0.0, 0.0);
    let mut out = Vec::new();
    for (k, g) in grads.iter().enumerate() {
        let t = (k + 1) as i32;
        m = b1 * m + (1.0 - b1) * g;
        v = b2 * v + (1.0 - b2) * g * g;
        let m_hat = m / (1.0 - b1.powi(t));
        let v_hat = v / (1.0 - b2.powi(t));
        p -= lr * m_hat / (v_hat.sqrt() + eps);
        out.push(p);
    }
    out
}

#[test]
fn adam_matches_pytorch_formula_over_several_steps() {
    let grads = [
        [0.5f32, -1.0, 1e-3],
        [0.25, 2.0, -1e-3],
        [-0.75, 0.5, 0.0],
        [0.1, -0.1, 5.0],
        [1.0, 1.0, 1.0],
    ];
    let p0 = [0.3f32, -0.7, 0.0];
    let lr = 1e-3;
    let mut adam = Adam::new(3, 0.9, 0.999, 1e-8);
    let mut params = p0;
    let mut got = vec![Vec::new(); 3];
    for g in &grads {
        adam.step(&mut params, g, lr);
        for i in 0..3 {
            got[i].push(params[i]);
        }
    }
    assert_eq!(adam.step, 5);
    for i in 0..3 {
        let g: Vec<f64> = grads.iter().map(|g| g[i] as f64).collect();
        let want = torch_adam(p0[i] as f64, &g, lr);
        for (k, (a, b)) in got[i].iter().zip(&want).enumerate() {
            assert!(
                (*a as f64 - b).abs() < 1e-7,
                "param {i} step {}: {a} vs {b}",
                k + 1
            );
        }
    }
    // First step moves each parameter by lr against the gradient's sign (bias correction).
    assert!((got[0][0] as f64 - (0.3 - 1e-3)).abs() < 1e-7);
}

#[test]
fn grad_norm_clipping_matches_torch() {
    let mut g = vec![3.0f32, 4.0];
    let norm = clip_grad_norm(&mut g, 0.5);
    assert!((norm - 5.0).abs() < 1e-12);
    let coef = 0.5 / (5.0 + 1e-6);
    assert!(
        (g[0] as f64 - 3.0 * coef).abs() < 1e-6 && (g[1] as f64 - 4.0 * coef).abs() < 1e-6,
        "{g:?}"
    );
    let mut small = vec![0.1f32, 0.1];
    clip_grad_norm(&mut small, 0.5);
    assert_eq!(small, vec![0.1, 0.1]);
    let mut off = vec![30.0f32, 40.0];
    assert!((clip_grad_norm(&mut off, 0.0) - 50.0).abs() < 1e-9);
    assert_eq!(off, vec![30.0, 40.0]);
}

#[test]
fn learning_rate_anneals_linearly_as_cleanrl() {
    assert_eq!(annealed_lr(1e-3, 1, 4), 1e-3);
    assert!((annealed_lr(1e-3, 2, 4) - 0.75e-3).abs() < 1e-15);
    assert!((annealed_lr(1e-3, 4, 4) - 0.25e-3).abs() < 1e-15);
}
