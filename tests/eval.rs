//! Evaluation episodes: greedy actions are the policy's argmax, every episode
//! is whole, and the GPU agrees with the CPU backend.

mod common;
use common::*;
use gridnav::config::Checked;
use gridnav::env::evaluate::{run_episodes, EvalOptions};
use gridnav::learn::model::{init_params, tensors};

/// The default config with 8-8 networks (cheap on lavapipe), then `sets`.
fn cfg(sets: &[&str]) -> Checked {
    common::config_with(sets, &[])
}

#[test]
fn greedy_actions_follow_the_largest_logit() {
    // An actor whose last layer ignores its input and prefers action 3 (right).
    let c = cfg(&[
        "env.map=\"open\"",
        "env.width=9",
        "env.height=5",
        "env.max_steps=20",
    ]);
    let d = c.shader_dims();
    let mut params = init_params(&d, c.agent.init, 7);
    for t in tensors(&d) {
        if t.name == "actor.4.weight" {
            params[t.offset..t.offset + t.len()].fill(0.0);
        }
        if t.name == "actor.4.bias" {
            params[t.offset..t.offset + 4].copy_from_slice(&[0.0, 0.0, 0.0, 0.5]);
        }
    }
    for mut engine in [cpu(), gpu()] {
        let opts = EvalOptions {
            episodes: 3,
            greedy: true,
            seed: 11,
            traced: 3,
            bank: None,
        };
        let (eps, traces) = run_episodes(&c, &params, &mut *engine, &opts, |_, _| {}).unwrap();
        assert_eq!(eps.len(), 3);
        for t in &traces {
            // Right along the bottom row until the border, then bumping into it.
            let expected: Vec<(i32, i32)> = (0..20).map(|s| (s.min(8), 0)).collect();
            // A reached target is redrawn; the path itself ignores targets.
            assert_eq!(t.path, expected);
        }
        // 20 steps, 8 of them moves: 12 bumps into the border.
        for e in &eps {
            assert_eq!(e.collisions, 12, "{e:?}");
        }
        // Sampling instead leaves the bottom row.
        let opts = EvalOptions {
            greedy: false,
            ..opts
        };
        let (_, traces) = run_episodes(&c, &params, &mut *engine, &opts, |_, _| {}).unwrap();
        assert!(traces.iter().any(|t| t.path.iter().any(|p| p.1 > 0)));
    }
}

#[test]
fn gpu_evaluation_matches_cpu_backend_and_runs_whole_episodes() {
    // 300 episodes: two batches of the fixed 256, the second partial; 1100
    // steps: two time chunks.
    let c = cfg(&["env.max_steps=1100", "env.width=12", "env.height=9"]);
    let d = c.shader_dims();
    let params = init_params(&d, c.agent.init, 5);
    let opts = EvalOptions {
        episodes: 300,
        greedy: false,
        seed: 99,
        traced: 2,
        bank: None,
    };
    let (ec, tc) = run_episodes(&c, &params, &mut *cpu(), &opts, |_, _| {}).unwrap();
    let mut calls = Vec::new();
    let (eg, tg) = run_episodes(&c, &params, &mut *gpu(), &opts, |done, total| {
        calls.push((done, total))
    })
    .unwrap();
    assert_eq!(calls, vec![(256, 300), (300, 300)]);
    assert_eq!(ec.len(), 300);
    for (a, b) in ec.iter().zip(&eg) {
        assert_eq!((a.targets, a.collisions), (b.targets, b.collisions));
        assert!(close(a.ret as f32, b.ret as f32, 1e-4), "{a:?} {b:?}");
    }
    assert_eq!(tc, tg);
    for t in &tc {
        assert_eq!(t.path.len(), 1100);
        assert_eq!(t.path[0], (0, 0));
        assert!(t.free[0]);
        // Every step moves at most one cell.
        for w in t.path.windows(2) {
            assert!((w[0].0 - w[1].0).abs() + (w[0].1 - w[1].1).abs() <= 1);
        }
    }
    // Another seed, other maps.
    let other = EvalOptions { seed: 100, ..opts };
    let (eo, to) = run_episodes(&c, &params, &mut *cpu(), &other, |_, _| {}).unwrap();
    assert_ne!(to[0].free, tc[0].free);
    assert_ne!(eo, ec);
}
