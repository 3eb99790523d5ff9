//! The GRU twin (`gridnav::cpu::gru`): its gradient against central finite
//! differences of an independent f64 network written here, its outputs and
//! gradient against `torch.nn.GRU` (`tests/gru_torch_check.py`, in the venv
//! that `GRIDNAV_TORCH_PYTHON` names), chunked BPTT against the whole
//! sequence bit for bit, repeatability, the activations' range, and shape
//! errors as input errors.

mod common;
use common::TestRng;
use gridnav::cpu::gru::{
    gru_step, sequence_backward, sequence_backward_chunk, sequence_forward, sigmoid, tanh,
    GruLayout,
};
use gridnav::cpu::math::exp;
use gridnav::ErrorKind;
use std::path::{Path, PathBuf};
use std::process::Command;

/// `n` test values uniform in [-1, 1).
fn values(rng: &mut TestRng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.range(-1.0, 1.0)).collect()
}

/// Odd sizes, so that no two dimensions can be swapped unnoticed.
const OBS: usize = 7;
const H1: usize = 5;
const H2: usize = 3;
const OUT: usize = 4;

fn layout() -> GruLayout {
    GruLayout::new(OBS, H1, H2, OUT).unwrap()
}

/// One env's sequence and the cotangents of its outputs.
struct Sequence {
    h0: Vec<f32>,
    obs: Vec<f32>,
    starts: Vec<u32>,
    d_out: Vec<f32>,
}

/// T steps with random starts (probability 0.2) besides those in `forced`.
fn sequence(rng: &mut TestRng, t: usize, forced: &[usize], not_at_zero: bool) -> Sequence {
    let mut starts: Vec<u32> = (0..t).map(|_| (rng.unit() < 0.2) as u32).collect();
    for &s in forced {
        starts[s] = 1;
    }
    if not_at_zero {
        starts[0] = 0;
    }
    Sequence {
        h0: values(rng, H2),
        obs: values(rng, t * OBS),
        starts,
        d_out: values(rng, t * OUT),
    }
}

/// The f32 twin's outputs, hidden states and gradient (from zeros).
fn twin(l: &GruLayout, params: &[f32], s: &Sequence) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let t = s.starts.len();
    let mut out = vec![0.0f32; t * l.out];
    let mut hs = vec![0.0f32; t * l.h2];
    sequence_forward(l, params, &s.h0, &s.obs, &s.starts, &mut out, &mut hs).unwrap();
    let mut grad = vec![0.0f32; l.n_params()];
    sequence_backward(
        l, params, &s.h0, &s.obs, &s.starts, &hs, &s.d_out, &mut grad,
    )
    .unwrap();
    (out, hs, grad)
}

/// The network in f64, written from its definition (torch.nn.GRU's gate
/// equations, the parameters tensor after tensor in torch's layout), sharing
/// nothing with the twin. Returns the outputs [T][OUT] and hidden states [T][H2].
fn forward64(p: &[f64], h0: &[f64], obs: &[f64], starts: &[u32]) -> (Vec<f64>, Vec<f64>) {
    let mut at = 0;
    let mut take = |n: usize| {
        let s = &p[at..at + n];
        at += n;
        s
    };
    let enc_w = take(H1 * OBS);
    let enc_b = take(H1);
    let w_ih = take(3 * H2 * H1);
    let w_hh = take(3 * H2 * H2);
    let b_ih = take(3 * H2);
    let b_hh = take(3 * H2);
    let head_w = take(OUT * H2);
    let head_b = take(OUT);
    assert_eq!(at, p.len());
    let sigma = |v: f64| 1.0 / (1.0 + (-v).exp());
    let mut h = h0.to_vec();
    let (mut outs, mut hs) = (Vec::new(), Vec::new());
    for (t, &start) in starts.iter().enumerate() {
        if start != 0 {
            h = vec![0.0; H2];
        }
        let o = &obs[t * OBS..(t + 1) * OBS];
        let x: Vec<f64> = (0..H1)
            .map(|k| (enc_b[k] + (0..OBS).map(|i| enc_w[k * OBS + i] * o[i]).sum::<f64>()).max(0.0))
            .collect();
        let wx = |row: usize| b_ih[row] + (0..H1).map(|i| w_ih[row * H1 + i] * x[i]).sum::<f64>();
        let wh = |row: usize| b_hh[row] + (0..H2).map(|i| w_hh[row * H2 + i] * h[i]).sum::<f64>();
        let next: Vec<f64> = (0..H2)
            .map(|j| {
                let r = sigma(wx(j) + wh(j));
                let z = sigma(wx(H2 + j) + wh(H2 + j));
                let n = (wx(2 * H2 + j) + r * wh(2 * H2 + j)).tanh();
                (1.0 - z) * n + z * h[j]
            })
            .collect();
        h = next;
        for k in 0..OUT {
            outs.push(head_b[k] + (0..H2).map(|i| head_w[k * H2 + i] * h[i]).sum::<f64>());
        }
        hs.extend_from_slice(&h);
    }
    (outs, hs)
}

fn to64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// |got - want| / max(floor, |want|), the largest over the pairs.
fn worst_relative(got: &[f32], want: &[f64], floor: f64) -> f64 {
    assert_eq!(got.len(), want.len());
    got.iter()
        .zip(want)
        .map(|(&g, &w)| (g as f64 - w).abs() / w.abs().max(floor))
        .fold(0.0, f64::max)
}

/// Every parameter's gradient, by central differences of the f64 network's
/// loss L = Σ_t Σ_j d_out[t][j] out[t][j] (eps 1e-6), within 1e-4 relative
/// to max(1e-2, |g|); the outputs and hidden states within 1e-5 of f64's.
/// Two sequences of 13 steps with a start at t = 2, 3 (consecutive) and
/// random ones: one that also starts at t = 0, one that enters from h0.
#[test]
fn gradient_matches_finite_differences_through_time() {
    let l = layout();
    let mut rng = TestRng::new(7);
    let params = values(&mut rng, l.n_params());
    let cases = [
        sequence(&mut rng, 13, &[0, 2, 3], false),
        sequence(&mut rng, 13, &[7, 8], true),
    ];
    let p64 = to64(&params);
    let (mut worst_fwd, mut worst_grad) = (0.0f64, 0.0f64);
    for s in &cases {
        let (out, hs, grad) = twin(&l, &params, s);
        let (h0, obs, c) = (to64(&s.h0), to64(&s.obs), to64(&s.d_out));
        let (out64, hs64) = forward64(&p64, &h0, &obs, &s.starts);
        worst_fwd = worst_fwd
            .max(worst_relative(&out, &out64, 1.0))
            .max(worst_relative(&hs, &hs64, 1.0));

        let loss = |p: &[f64]| -> f64 {
            let (o, _) = forward64(p, &h0, &obs, &s.starts);
            o.iter().zip(&c).map(|(a, b)| a * b).sum()
        };
        let eps = 1e-6;
        let fd: Vec<f64> = (0..p64.len())
            .map(|i| {
                let (mut plus, mut minus) = (p64.clone(), p64.clone());
                plus[i] += eps;
                minus[i] -= eps;
                (loss(&plus) - loss(&minus)) / (2.0 * eps)
            })
            .collect();
        // h0 must matter to the second case, or its half of the test is void.
        if s.starts[0] == 0 {
            let mut other = h0.clone();
            other[0] += 0.5;
            let (o2, _) = forward64(&p64, &other, &obs, &s.starts);
            assert_ne!(o2, out64, "h0 does not reach the outputs");
        }
        for (i, (&g, &f)) in grad.iter().zip(&fd).enumerate() {
            let e = (g as f64 - f).abs() / f.abs().max(1e-2);
            assert!(
                e < 1e-4,
                "parameter {i}: twin {g:e}, finite differences {f:e}"
            );
        }
        worst_grad = worst_grad.max(worst_relative(&grad, &fd, 1e-2));
    }
    println!("forward vs f64: {worst_fwd:.3e} (relative to max(1, |x|)); gradient vs finite differences: {worst_grad:.3e} (relative to max(1e-2, |g|))");
    assert!(worst_fwd < 1e-5, "forward off by {worst_fwd:e}");
}

/// BPTT in chunks of 1, 4 and 5 steps, last chunk first with the carry passed
/// on, gives the whole sequence's bits, added into a gradient that was not
/// zero; the carry left is the same as one chunk of all steps leaves.
#[test]
fn chunked_backward_is_bit_identical_to_the_whole_sequence() {
    let l = layout();
    let mut rng = TestRng::new(11);
    let params = values(&mut rng, l.n_params());
    let s = sequence(&mut rng, 23, &[9, 10], true);
    let t = s.starts.len();
    let mut out = vec![0.0f32; t * OUT];
    let mut hs = vec![0.0f32; t * H2];
    sequence_forward(&l, &params, &s.h0, &s.obs, &s.starts, &mut out, &mut hs).unwrap();
    let before = values(&mut rng, l.n_params());

    let mut whole = before.clone();
    sequence_backward(
        &l, &params, &s.h0, &s.obs, &s.starts, &hs, &s.d_out, &mut whole,
    )
    .unwrap();
    let chunked = |size: usize| {
        let mut grad = before.clone();
        let mut carry = vec![0.0f32; H2];
        let mut scratch = vec![0.0f32; l.backward_scratch_len()];
        let mut end = t;
        while end > 0 {
            let start = (end - 1) / size * size;
            sequence_backward_chunk(
                &l,
                &params,
                &s.h0,
                &s.obs,
                &s.starts,
                &hs,
                &s.d_out,
                start..end,
                &mut carry,
                &mut scratch,
                &mut grad,
            )
            .unwrap();
            end = start;
        }
        (grad, carry)
    };
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let (_, carry_whole) = chunked(t);
    for size in [1, 4, 5] {
        let (grad, carry) = chunked(size);
        assert_eq!(bits(&grad), bits(&whole), "chunks of {size}");
        assert_eq!(bits(&carry), bits(&carry_whole), "chunks of {size}");
    }

    // Added in, not written: the sum over a nonzero start is that start plus
    // the gradient from zeros.
    let (_, _, from_zero) = twin(&l, &params, &s);
    for i in 0..l.n_params() {
        let sum = before[i] + from_zero[i];
        assert!((whole[i] - sum).abs() <= 1e-5 * sum.abs().max(1.0), "{i}");
    }
    assert!(from_zero.iter().any(|&g| g != 0.0));
}

/// The same inputs give the same bits, twice; one step equals the
/// sequence's first step.
#[test]
fn identical_inputs_give_identical_bits() {
    let l = layout();
    let mut rng = TestRng::new(3);
    let params = values(&mut rng, l.n_params());
    let s = sequence(&mut rng, 17, &[4, 5], true);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let (o1, h1, g1) = twin(&l, &params, &s);
    let (o2, h2, g2) = twin(&l, &params, &s);
    assert_eq!(bits(&o1), bits(&o2));
    assert_eq!(bits(&h1), bits(&h2));
    assert_eq!(bits(&g1), bits(&g2));

    let (mut h, mut out, mut encoded) = (vec![0.0; H2], vec![0.0; OUT], vec![0.0; H1]);
    gru_step(
        &l,
        &params,
        &s.obs[..OBS],
        &s.h0,
        &mut h,
        &mut out,
        &mut encoded,
    )
    .unwrap();
    assert_eq!(bits(&h), bits(&h1[..H2]));
    assert_eq!(bits(&out), bits(&o1[..OUT]));
}

/// σ and tanh stay finite and in range out to |v| = 1e30 and at infinity,
/// within 1e-6 of f64 on [-30, 30], and their clamps change no value in the
/// ranges their docs say: tanh's none at all, σ's none above -80.
#[test]
fn activations_are_finite_and_accurate() {
    for v in [
        1e30f32,
        -1e30,
        f32::MAX,
        -f32::MAX,
        f32::INFINITY,
        f32::NEG_INFINITY,
        1e4,
        -1e4,
        100.0,
        -100.0,
    ] {
        let (s, t) = (sigmoid(v), tanh(v));
        assert!(s.is_finite() && (0.0..=1.0).contains(&s), "σ({v}) = {s}");
        assert!(
            t.is_finite() && (-1.0..=1.0).contains(&t),
            "tanh({v}) = {t}"
        );
    }
    assert_eq!((sigmoid(1e30), sigmoid(-1e30)), (1.0, sigmoid(-80.0)));
    assert_eq!((tanh(1e30), tanh(-1e30)), (1.0, -1.0));
    assert!(sigmoid(f32::NAN).is_nan() && tanh(f32::NAN).is_nan());

    let mut v = -200.0f32;
    while v < 200.0 {
        let t_free = 1.0 - 2.0 / (exp(2.0 * v) + 1.0);
        assert_eq!(tanh(v).to_bits(), t_free.to_bits(), "tanh({v})");
        if v >= -80.0 {
            let s_free = 1.0 / (1.0 + exp(-v));
            assert_eq!(sigmoid(v).to_bits(), s_free.to_bits(), "σ({v})");
        }
        if v.abs() <= 30.0 {
            let x = v as f64;
            assert!(
                (sigmoid(v) as f64 - 1.0 / (1.0 + (-x).exp())).abs() < 1e-6,
                "σ({v})"
            );
            assert!((tanh(v) as f64 - x.tanh()).abs() < 1e-6, "tanh({v})");
        }
        v += 0.013_7;
    }
}

/// The tensors tile the flat parameters in torch's order, under torch's names.
#[test]
fn tensors_tile_the_parameters_in_torch_order() {
    let l = layout();
    let names: Vec<&str> = l.tensors().iter().map(|t| t.name).collect();
    assert_eq!(
        names,
        [
            "encoder.weight",
            "encoder.bias",
            "gru.weight_ih_l0",
            "gru.weight_hh_l0",
            "gru.bias_ih_l0",
            "gru.bias_hh_l0",
            "head.weight",
            "head.bias",
        ]
    );
    let mut at = 0;
    for t in l.tensors() {
        assert_eq!(t.offset, at, "{}", t.name);
        at += t.numel();
    }
    assert_eq!(at, l.n_params());
    assert_eq!(l.tensors()[2].shape, [3 * H2, H1]);
    assert_eq!(l.tensors()[3].shape, [3 * H2, H2]);
}

/// Wrong shapes, a bad step range and zero sizes are the caller's input
/// errors, not panics.
#[test]
fn shape_errors_are_input_errors() {
    let l = layout();
    let mut rng = TestRng::new(5);
    let params = values(&mut rng, l.n_params());
    let s = sequence(&mut rng, 6, &[], false);
    let (mut out, mut hs) = (vec![0.0f32; 6 * OUT], vec![0.0f32; 6 * H2]);
    let kind = |r: gridnav::Result<()>| r.unwrap_err().kind();
    let short = &s.obs[..s.obs.len() - 1];
    assert_eq!(
        kind(sequence_forward(
            &l, &params, &s.h0, short, &s.starts, &mut out, &mut hs
        )),
        ErrorKind::Input
    );
    assert_eq!(
        kind(sequence_forward(
            &l,
            &params[1..],
            &s.h0,
            &s.obs,
            &s.starts,
            &mut out,
            &mut hs
        )),
        ErrorKind::Input
    );
    sequence_forward(&l, &params, &s.h0, &s.obs, &s.starts, &mut out, &mut hs).unwrap();
    let mut grad = vec![0.0f32; l.n_params()];
    assert_eq!(
        kind(sequence_backward(
            &l,
            &params,
            &s.h0,
            &s.obs,
            &s.starts,
            &hs,
            &s.d_out[1..],
            &mut grad
        )),
        ErrorKind::Input
    );
    let (mut carry, mut scratch) = (vec![0.0f32; H2], vec![0.0f32; l.backward_scratch_len()]);
    assert_eq!(
        kind(sequence_backward_chunk(
            &l,
            &params,
            &s.h0,
            &s.obs,
            &s.starts,
            &hs,
            &s.d_out,
            2..7,
            &mut carry,
            &mut scratch,
            &mut grad
        )),
        ErrorKind::Input
    );
    let (mut h, mut o, mut e) = (vec![0.0; H2], vec![0.0; OUT], vec![0.0; H1 - 1]);
    assert_eq!(
        kind(gru_step(
            &l,
            &params,
            &s.obs[..OBS],
            &s.h0,
            &mut h,
            &mut o,
            &mut e
        )),
        ErrorKind::Input
    );
    assert_eq!(
        GruLayout::new(0, 5, 3, 4).unwrap_err().kind(),
        ErrorKind::Input
    );
    assert_eq!(
        GruLayout::new(1 << 20, 1 << 20, 3, 4).unwrap_err().kind(),
        ErrorKind::Input
    );
    assert_eq!(
        GruLayout::new(usize::MAX, 2, 3, 4).unwrap_err().kind(),
        ErrorKind::Input
    );
}

/// The Python of the Python package's venv, which has torch.
fn torch_python() -> PathBuf {
    match std::env::var_os("GRIDNAV_TORCH_PYTHON") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => panic!(
            "GRIDNAV_TORCH_PYTHON is not set: this test checks the GRU against torch.nn.GRU. \
             Set it to the venv that has torch, \
             GRIDNAV_TORCH_PYTHON=$(bash scripts/test-venv.sh scripts/requirements-python.txt), \
             or run the tests through `bash scripts/test.sh`, which sets it"
        ),
    }
}

/// A batch of 3 envs of 11 steps through `torch.nn.GRU` in float64, one step
/// at a time with h * (1 - start) as CleanRL's ppo_atari_lstm feeds it, the
/// parameters loaded by name with strict=True: the twin's outputs, and its
/// gradient summed over the envs in order, within 1e-5 relative to
/// max(1, |x|) of torch's.
#[test]
fn outputs_and_gradient_match_torch() {
    let py = torch_python();
    let l = layout();
    let mut rng = TestRng::new(19);
    let params = values(&mut rng, l.n_params());
    let (b, t) = (3, 11);
    let envs = [
        sequence(&mut rng, t, &[0, 6], false),
        sequence(&mut rng, t, &[3, 4], true),
        sequence(&mut rng, t, &[], true),
    ];
    let mut outs = Vec::new();
    let mut grad = vec![0.0f32; l.n_params()];
    for s in &envs {
        let mut out = vec![0.0f32; t * OUT];
        let mut hs = vec![0.0f32; t * H2];
        sequence_forward(&l, &params, &s.h0, &s.obs, &s.starts, &mut out, &mut hs).unwrap();
        sequence_backward(
            &l, &params, &s.h0, &s.obs, &s.starts, &hs, &s.d_out, &mut grad,
        )
        .unwrap();
        outs.extend(out);
    }

    // f32 values widened to f64 print as decimals that read back exactly.
    let all = |f: fn(&Sequence) -> &Vec<f32>| -> Vec<f64> {
        envs.iter().flat_map(|s| to64(f(s))).collect()
    };
    let tensors = l.tensors();
    let named: serde_json::Map<String, serde_json::Value> = tensors
        .iter()
        .map(|x| {
            let values = to64(&params[x.offset..x.offset + x.numel()]);
            (
                x.name.to_string(),
                serde_json::json!({ "shape": x.shape, "values": values }),
            )
        })
        .collect();
    let case = serde_json::json!({
        "sizes": { "obs": OBS, "h1": H1, "h2": H2, "out": OUT },
        "batch": b,
        "steps": t,
        "params": named,
        "h0": all(|s| &s.h0),
        "obs": all(|s| &s.obs),
        "starts": envs.iter().flat_map(|s| s.starts.clone()).collect::<Vec<u32>>(),
        "cotangents": all(|s| &s.d_out),
    });
    let file = std::env::temp_dir().join(format!("gridnav-gru-torch-{}.json", std::process::id()));
    std::fs::write(&file, case.to_string()).unwrap();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/gru_torch_check.py");
    let o = Command::new(&py)
        .arg(&script)
        .arg(&file)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", py.display()));
    let _ = std::fs::remove_file(&file);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let reply: serde_json::Value = serde_json::from_str(&stdout).expect("the checker's JSON");
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .expect("a list")
            .iter()
            .map(|x| x.as_f64().expect("a number"))
            .collect()
    };

    let worst_out = worst_relative(&outs, &floats(&reply["out"]), 1.0);
    let torch_grads = reply["grad"].as_object().expect("grads by name");
    assert_eq!(torch_grads.len(), tensors.len(), "{:?}", torch_grads.keys());
    let mut worst_grad = 0.0f64;
    for x in &tensors {
        let theirs = floats(
            torch_grads
                .get(x.name)
                .unwrap_or_else(|| panic!("no grad of {}", x.name)),
        );
        let ours = &grad[x.offset..x.offset + x.numel()];
        let e = worst_relative(ours, &theirs, 1.0);
        assert!(
            e < 1e-5,
            "{}: off by {e:e}\nours  {ours:?}\ntorch {theirs:?}",
            x.name
        );
        worst_grad = worst_grad.max(e);
    }
    println!("vs torch (float64): outputs {worst_out:.3e}, gradient {worst_grad:.3e} (relative to max(1, |x|))");
    assert!(worst_out < 1e-5, "outputs off by {worst_out:e}");
}
