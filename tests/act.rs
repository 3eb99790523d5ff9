//! The `act` kernel (batched inference, `gridnav::learn::act`): on the adapter
//! against its CPU twin, both against a forward pass written out here, and
//! bad batches refused.

mod common;
use common::*;
use gridnav::config::Checked;
use gridnav::engine::shaders::ShaderDims;
use gridnav::learn::act::{act_on_host, Actor};

fn setup(extra: &[&str]) -> (ShaderDims, Vec<f32>) {
    let cfg: Checked = config_with(&[], extra);
    let mut d = cfg.shader_dims();
    d.agents = 1;
    let mut rng = TestRng::new(3);
    let params = (0..d.agent_params())
        .map(|_| rng.range(-1.0, 1.0))
        .collect();
    (d, params)
}

/// The actor's log-probabilities for one observation, in f64 by plain loops.
fn reference_logp(d: &ShaderDims, params: &[f32], x: &[f32]) -> Vec<f64> {
    let (od, h1, h2, na) = (
        d.obs_dim() as usize,
        d.h1 as usize,
        d.h2 as usize,
        d.n_actions as usize,
    );
    let dense = |w: usize, b: usize, x: &[f64], n: usize, relu: bool| -> Vec<f64> {
        (0..n)
            .map(|o| {
                let v = params[b + o] as f64
                    + (0..x.len())
                        .map(|i| params[w + o * x.len() + i] as f64 * x[i])
                        .sum::<f64>();
                if relu {
                    v.max(0.0)
                } else {
                    v
                }
            })
            .collect()
    };
    // nn.Sequential order: w1 [h1][od], b1, w2 [h2][h1], b2, head w [na][h2], head b.
    let x: Vec<f64> = x.iter().map(|&v| v as f64).collect();
    let (w1, b1) = (0, h1 * od);
    let (w2, b2) = (b1 + h1, b1 + h1 + h2 * h1);
    let (wh, bh) = (b2 + h2, b2 + h2 + na * h2);
    let a1 = dense(w1, b1, &x, h1, true);
    let a2 = dense(w2, b2, &a1, h2, true);
    let z = dense(wh, bh, &a2, na, false);
    let m = z.iter().cloned().fold(f64::MIN, f64::max);
    let ls = m + z.iter().map(|v| (v - m).exp()).sum::<f64>().ln();
    z.iter().map(|v| v - ls).collect()
}

fn batch(d: &ShaderDims, b: usize, seed: u64) -> (Vec<f32>, Vec<f32>) {
    let mut rng = TestRng::new(seed);
    let obs = (0..b * d.obs_dim() as usize).map(|_| rng.unit()).collect();
    let uniforms = (0..b).map(|_| rng.unit()).collect();
    (obs, uniforms)
}

#[test]
fn act_matches_a_written_out_forward_pass_on_the_cpu_twin() {
    for extra in [
        &["env.rays=8"][..],
        &["env.dynamics=turtlebot", "agent.hidden=[5, 7]"],
    ] {
        let (d, params) = setup(extra);
        let (obs, uniforms) = batch(&d, 131, 9);
        let od = d.obs_dim() as usize;
        let greedy = act_on_host(&d, &params, &obs, &uniforms, true).unwrap();
        let sampled = act_on_host(&d, &params, &obs, &uniforms, false).unwrap();
        let mut drawn = vec![0usize; d.n_actions as usize];
        for i in 0..131 {
            let lp = reference_logp(&d, &params, &obs[i * od..(i + 1) * od]);
            let best = (0..lp.len()).fold(0, |b, j| if lp[j] > lp[b] { j } else { b });
            assert_eq!(greedy.actions[i] as usize, best, "{extra:?} obs {i}");
            // The inverse CDF at the uniform, away from its edges.
            let mut cdf = 0.0;
            let at = lp.iter().position(|l| {
                cdf += l.exp();
                (uniforms[i] as f64) < cdf
            });
            let want = at.unwrap_or(lp.len() - 1);
            let a = sampled.actions[i] as usize;
            assert_eq!(a, want, "{extra:?} obs {i}");
            drawn[a] += 1;
            assert!(
                (sampled.logps[i] as f64 - lp[a]).abs() < 1e-5,
                "{extra:?} obs {i}"
            );
        }
        assert!(drawn.iter().filter(|&&c| c > 0).count() > 1, "{drawn:?}");
    }
}

#[test]
fn gpu_act_matches_cpu_twin() {
    for extra in [
        &["env.rays=8"][..],
        &["env.dynamics=turtlebot", "env.rays=3"],
    ] {
        let (d, params) = setup(extra);
        let mut gpu_actor = Actor::new(d, &params, gpu()).unwrap();
        let mut cpu_actor = Actor::new(d, &params, cpu()).unwrap();
        // Odd batches, one smaller than the last (the buffers are kept).
        for (b, seed) in [(203usize, 1u64), (1, 2), (67, 3)] {
            let (obs, uniforms) = batch(&d, b, seed);
            for greedy in [true, false] {
                let host = act_on_host(&d, &params, &obs, &uniforms, greedy).unwrap();
                let c = cpu_actor.act(&obs, &uniforms, greedy).unwrap();
                assert_eq!(c, host, "CPU backend {extra:?} b={b} greedy={greedy}");
                let g = gpu_actor.act(&obs, &uniforms, greedy).unwrap();
                assert_eq!(g.actions, host.actions, "{extra:?} b={b} greedy={greedy}");
                assert_close("log-probs", &g.logps, &host.logps, 1e-5);
            }
        }
    }
}

#[test]
fn bad_batches_and_networks_are_refused() {
    let (d, params) = setup(&["env.rays=8"]);
    for make in [cpu as fn() -> _, gpu] {
        let mut a = Actor::new(d, &params, make()).unwrap();
        let (obs, uniforms) = batch(&d, 3, 1);
        let e = a.act(&obs[..20], &uniforms, true).unwrap_err();
        assert!(
            format!("{e:#}").contains("not whole observations of 12"),
            "{e:#}"
        );
        let e = a.act(&obs, &uniforms[..2], true).unwrap_err();
        assert!(
            format!("{e:#}").contains("2 uniforms for 3 observations"),
            "{e:#}"
        );
        assert!(
            a.act(&obs, &uniforms, true).is_ok(),
            "usable after refusals"
        );
        let e = Actor::new(d, &params[1..], make()).err().unwrap();
        assert!(
            format!("{e:#}").contains("parameters for a network of"),
            "{e:#}"
        );
    }
    let e = act_on_host(&d, &params, &[0.0; 5], &[0.5], true).unwrap_err();
    assert!(format!("{e:#}").contains("not whole observations"), "{e:#}");
}

#[test]
fn engines_refuse_act_dispatches_outside_their_buffers() {
    use gridnav::engine::bindings::ActBindings;
    use gridnav::engine::layout::ActParams;
    use gridnav::engine::recording::{BufferKind, Engine, Recording};
    let (d, params) = setup(&["env.rays=8"]);
    for (make, name) in [(cpu as fn() -> Box<dyn Engine>, "CPU"), (gpu, "adapter")] {
        let mut e = make();
        let od = d.obs_dim() as u64;
        let mut buf = |label: &str, bytes: u64, kind| e.create_buffer(label, bytes, kind).unwrap();
        let b = ActBindings {
            actp: buf("actp", 16, BufferKind::Uniform),
            params: buf("params", params.len() as u64 * 4, BufferKind::Storage),
            obs_in: buf("obs_in", 70 * od * 4, BufferKind::Storage),
            uniforms: buf("uniforms", 70 * 4, BufferKind::Storage),
            actions: buf("actions", 70 * 4, BufferKind::Storage),
            logps: buf("logps", 69 * 4, BufferKind::Storage),
        };
        let run = |e: &mut Box<dyn Engine>, n_obs: u32, workgroups: u32| {
            let mut rec = Recording::default();
            rec.upload(
                b.actp,
                &[ActParams {
                    n_obs,
                    ..Default::default()
                }],
            );
            rec.upload(b.params, &params);
            rec.dispatch(&d, workgroups, b);
            e.run(&rec).map(|_| ()).map_err(|e| format!("{e:#}"))
        };
        run(&mut e, 68, 2).unwrap();
        let err = run(&mut e, 70, 2).unwrap_err();
        assert!(
            err.contains("logps") && err.contains("70 log-probabilities"),
            "{name}: {err}"
        );
        let err = run(&mut e, 68, 1).unwrap_err();
        assert!(err.contains("do not cover"), "{name}: {err}");
    }
}
