//! The recurrent kernels (`gru_forward`, `gru_backward`, through
//! `kernels::gru`) against their CPU twin `cpu::gru` called env by env: on
//! the adapter (lavapipe in CI) the outputs and hidden states within 1e-5
//! and the gradient rows within 1e-4, on the CPU engine the same bits; any
//! split of the steps into dispatches gives the CPU engine's bits and the
//! adapter's results within tolerance; a sequence too long for one
//! dispatch's loop budget is refused in one range and runs in the host's.

mod common;
use common::*;
use gridnav::cpu::gru::{sequence_backward, sequence_forward, GruLayout};
use gridnav::engine::kernels::{self, GruBatch, GruChunks, GruResult};
use gridnav::engine::recording::Engine;
use gridnav::engine::shaders::{ShaderDims, LOOP_LIMIT};

/// Odd sizes, so that no two dimensions can be swapped unnoticed: obs 7, h1 5, h2 3.
fn odd() -> ShaderDims {
    dims::network(3, 5, 3)
}

/// Near the default network: obs 12, h1 32, h2 32.
fn default_ish() -> ShaderDims {
    dims::network(8, 32, 32)
}

/// N sequences of T steps and the cotangents of their outputs, `[T][N]`.
struct Case {
    d: ShaderDims,
    n: usize,
    t: usize,
    params: Vec<f32>,
    h0: Vec<f32>,
    obs: Vec<f32>,
    starts: Vec<u32>,
    d_out: Vec<f32>,
}

impl Case {
    /// Random parameters (scaled so the gates neither saturate nor vanish),
    /// inputs and cotangents; episode starts with probability 0.2, and
    /// forced ones: env 0 at its first step, env 1 at its second, env 2 at
    /// its last, env 3 at two consecutive steps; env 4 enters every range
    /// from the one before (no start at all).
    fn new(d: ShaderDims, n: usize, t: usize, seed: u64) -> Case {
        let l = GruLayout::of_dims(&d);
        let mut rng = TestRng::new(seed);
        let scale = 1.5 / (l.obs.max(l.h1).max(l.h2) as f32).sqrt();
        let params = (0..l.n_params())
            .map(|_| rng.range(-scale, scale))
            .collect();
        let h0 = (0..n * l.h2).map(|_| rng.range(-0.9, 0.9)).collect();
        let obs = (0..t * n * l.obs).map(|_| rng.range(-1.0, 1.0)).collect();
        let mut starts: Vec<u32> = (0..t * n).map(|_| (rng.below(5) == 0) as u32).collect();
        for (step, env) in [(0, 0), (1, 1), (t - 1, 2), (t / 3, 3), (t / 3 + 1, 3)] {
            starts[step * n + env] = 1;
        }
        for step in 0..t {
            starts[step * n + 4] = 0;
        }
        let d_out = (0..t * n * l.out).map(|_| rng.range(-1.0, 1.0)).collect();
        Case {
            d,
            n,
            t,
            params,
            h0,
            obs,
            starts,
            d_out,
        }
    }

    fn batch(&self) -> GruBatch<'_> {
        GruBatch {
            params: &self.params,
            h0: &self.h0,
            obs: &self.obs,
            starts: &self.starts,
            d_outputs: &self.d_out,
        }
    }

    /// The twin called env by env on its whole sequence: `sequence_forward`,
    /// then `sequence_backward` into a zeroed row.
    fn twin(&self) -> GruResult {
        let l = GruLayout::of_dims(&self.d);
        let (n, t) = (self.n, self.t);
        let column = |v: &[f32], w: usize, env: usize| -> Vec<f32> {
            (0..t)
                .flat_map(|s| v[(s * n + env) * w..(s * n + env + 1) * w].to_vec())
                .collect()
        };
        let mut r = GruResult {
            outputs: vec![0.0; t * n * l.out],
            hs: vec![0.0; t * n * l.h2],
            grad: vec![0.0; n * l.n_params()],
        };
        for env in 0..n {
            let h0 = &self.h0[env * l.h2..(env + 1) * l.h2];
            let obs = column(&self.obs, l.obs, env);
            let starts: Vec<u32> = (0..t).map(|s| self.starts[s * n + env]).collect();
            let d_out = column(&self.d_out, l.out, env);
            let mut out = vec![0.0; t * l.out];
            let mut hs = vec![0.0; t * l.h2];
            sequence_forward(&l, &self.params, h0, &obs, &starts, &mut out, &mut hs).unwrap();
            let grad = &mut r.grad[env * l.n_params()..(env + 1) * l.n_params()];
            sequence_backward(&l, &self.params, h0, &obs, &starts, &hs, &d_out, grad).unwrap();
            for s in 0..t {
                let i = s * n + env;
                r.outputs[i * l.out..(i + 1) * l.out]
                    .copy_from_slice(&out[s * l.out..(s + 1) * l.out]);
                r.hs[i * l.h2..(i + 1) * l.h2].copy_from_slice(&hs[s * l.h2..(s + 1) * l.h2]);
            }
        }
        r
    }

    fn run(&self, engine: &mut dyn Engine, chunks: GruChunks) -> GruResult {
        kernels::gru(engine, &self.d, &self.batch(), chunks)
            .unwrap_or_else(|e| panic!("{:?} in {chunks:?}: {e:#}", self.d))
    }
}

fn chunks(forward: u32, backward: u32) -> GruChunks {
    GruChunks { forward, backward }
}

/// The chunkings every case runs in: the host's, a step per dispatch, and
/// uneven ones that leave a short last range.
fn chunkings(d: &ShaderDims) -> Vec<GruChunks> {
    let fit = GruChunks::fitting(d);
    vec![
        fit,
        chunks(1, 1),
        chunks(5.min(fit.forward), 3.min(fit.backward)),
        chunks(fit.forward.min(10), 2),
    ]
}

/// The largest of |a - b| / max(1, |a|, |b|), [`assert_close`]'s measure.
fn worst(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(&x, &y)| (x - y).abs() / 1f32.max(x.abs()).max(y.abs()))
        .fold(0.0, f32::max)
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[track_caller]
fn assert_same_bits(what: &str, a: &GruResult, b: &GruResult) {
    assert_eq!(bits(&a.outputs), bits(&b.outputs), "{what}: outputs");
    assert_eq!(bits(&a.hs), bits(&b.hs), "{what}: hidden states");
    assert_eq!(bits(&a.grad), bits(&b.grad), "{what}: gradient");
}

/// Outputs and hidden states within 1e-5, gradient rows within 1e-4;
/// returns the worst errors (outputs and states, gradient).
#[track_caller]
fn assert_within(what: &str, got: &GruResult, want: &GruResult) -> (f32, f32) {
    assert_close(
        &format!("{what}: outputs"),
        &got.outputs,
        &want.outputs,
        1e-5,
    );
    assert_close(&format!("{what}: hidden states"), &got.hs, &want.hs, 1e-5);
    assert_close(&format!("{what}: gradient"), &got.grad, &want.grad, 1e-4);
    (
        worst(&got.outputs, &want.outputs).max(worst(&got.hs, &want.hs)),
        worst(&got.grad, &want.grad),
    )
}

#[test]
fn the_cpu_engine_gives_the_twins_bits_in_any_chunks() {
    let mut cpu = cpu();
    for (d, seed) in [(odd(), 1), (default_ish(), 2)] {
        let c = Case::new(d, 7, 37, seed);
        let want = c.twin();
        // The gradient must be more than its zeros and the states more than h0.
        assert!(want.grad.iter().filter(|g| g.abs() > 1e-3).count() > want.grad.len() / 2);
        let mut runs = chunkings(&d);
        // One range for the whole sequence, each way where it fits the budget.
        let fit = GruChunks::fitting(&d);
        runs.push(chunks(fit.forward.min(37), fit.backward.min(37)));
        for ch in runs {
            let got = c.run(&mut *cpu, ch);
            assert_same_bits(&format!("{d:?} in {ch:?}"), &got, &want);
        }
    }
    // At the odd sizes the whole sequence fits one dispatch each way.
    let fit = GruChunks::fitting(&odd());
    assert!(fit.forward >= 37 && fit.backward >= 37, "{fit:?}");
}

#[test]
fn the_adapter_matches_the_twin_in_any_chunks() {
    let mut gpu = gpu();
    for (d, seed) in [(odd(), 1), (default_ish(), 2)] {
        let c = Case::new(d, 7, 37, seed);
        let want = c.twin();
        let fit = GruChunks::fitting(&d);
        let whole = c.run(&mut *gpu, fit);
        let (mut fwd, mut grad) = assert_within(&format!("{d:?} in {fit:?}"), &whole, &want);
        for ch in chunkings(&d).into_iter().skip(1) {
            let got = c.run(&mut *gpu, ch);
            let what = format!("{d:?} in {ch:?}");
            let (f, g) = assert_within(&what, &got, &want);
            (fwd, grad) = (fwd.max(f), grad.max(g));
            // Chunks against the host's ranges on the adapter itself.
            assert_within(&format!("{what} against {fit:?}"), &got, &whole);
        }
        eprintln!(
            "{d:?}: worst relative error against the twin: outputs and states {fwd:e}, gradient {grad:e}"
        );
    }
}

#[test]
fn a_sequence_past_one_dispatchs_budget_runs_in_the_hosts_ranges() {
    let d = default_ish();
    let c = Case::new(d, 7, 128, 3);
    let fit = GruChunks::fitting(&d);
    // A single range would spend more than the budget each way.
    let dispatch = |steps: u32, per_step: u32, fixed: u32| steps * per_step + fixed;
    assert!(dispatch(128, d.gru_forward_iterations(), d.h2) > LOOP_LIMIT);
    assert!(dispatch(128, d.gru_backward_iterations(), 2 * d.h2) > LOOP_LIMIT);
    assert!(fit.forward < 128 && fit.backward < 128, "{fit:?}");
    assert!(dispatch(fit.forward, d.gru_forward_iterations(), d.h2) <= LOOP_LIMIT);
    assert!(dispatch(fit.backward, d.gru_backward_iterations(), 2 * d.h2) <= LOOP_LIMIT);
    let want = c.twin();
    for (mut engine, name) in [(cpu(), "cpu"), (gpu(), "gpu")] {
        for one in [chunks(128, fit.backward), chunks(fit.forward, 128)] {
            let e = kernels::gru(&mut *engine, &d, &c.batch(), one).unwrap_err();
            assert_eq!(e.kind(), gridnav::ErrorKind::Input, "{name}");
            let msg = format!("{e:#}");
            assert!(msg.contains("loop iterations"), "{name}: {msg}");
        }
        let got = c.run(&mut *engine, fit);
        if name == "cpu" {
            assert_same_bits(name, &got, &want);
        } else {
            let (f, g) = assert_within(&format!("{name}, T = 128 in {fit:?}"), &got, &want);
            eprintln!(
                "T = 128 at {d:?} in {fit:?}: worst relative error outputs and states {f:e}, gradient {g:e}"
            );
        }
    }
}

/// Every size the kernels are built for takes at least a step per dispatch
/// each way: the largest network the configs allow, and the odd sizes.
#[test]
fn every_size_fits_a_step_in_a_dispatch() {
    let mut sizes = common::dims::odd_sizes();
    sizes.push(dims::network(16, 64, 64));
    for d in sizes {
        let fit = GruChunks::fitting(&d);
        assert!(fit.forward >= 1 && fit.backward >= 1, "{d:?}: {fit:?}");
    }
}

#[test]
fn batches_that_do_not_fit_are_refused() {
    let d = odd();
    let c = Case::new(d, 7, 5, 4);
    let fit = GruChunks::fitting(&d);
    let mut cpu = cpu();
    let b = c.batch();
    for (bad, needle) in [
        (
            GruBatch {
                params: &c.params[1..],
                ..b
            },
            "parameters",
        ),
        (
            GruBatch {
                h0: &c.h0[1..],
                ..b
            },
            "h0",
        ),
        (
            GruBatch {
                starts: &c.starts[1..],
                ..b
            },
            "episode starts",
        ),
        (
            GruBatch {
                obs: &c.obs[1..],
                ..b
            },
            "observation",
        ),
        (
            GruBatch {
                d_outputs: &c.d_out[1..],
                ..b
            },
            "cotangents",
        ),
    ] {
        let e = kernels::gru(&mut *cpu, &d, &bad, fit).unwrap_err();
        assert!(format!("{e:#}").contains(needle), "{needle}: {e:#}");
    }
    let e = kernels::gru(&mut *cpu, &d, &b, chunks(0, 1)).unwrap_err();
    assert!(format!("{e:#}").contains("at least one step"), "{e:#}");
}
