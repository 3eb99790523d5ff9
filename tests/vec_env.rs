//! `vec_env::VecEnv` against `kernels::env_step`: the same seed and actions
//! give the same observations, rewards and episode ends, across resets, on
//! the CPU backend and on the test adapter.

mod common;

use common::{config_with, cpu, gpu, TestRng};
use gridnav::config::Checked;
use gridnav::engine::kernels;
use gridnav::engine::recording::Engine;
use gridnav::env::vec_env::VecEnv;

const N: usize = 70;
const T: usize = 45;
const MAX_STEPS: u32 = 20;

fn cfg(extra: &[&str]) -> Checked {
    let max = format!("env.max_steps={MAX_STEPS}");
    config_with(
        &[
            "env.width=8",
            "env.height=8",
            "env.rays=4",
            "env.density=0.2",
            &max,
        ],
        extra,
    )
}

/// `kernels::env_step` over T + 1 steps from the envs `env_reset` starts,
/// moved to step 0 of a counted episode as the vector env starts them.
fn kernel_path(
    cfg: &Checked,
    max_steps: u32,
    seed: u32,
    actions: &[u32],
    engine: &mut dyn Engine,
) -> kernels::Rollout {
    let d = cfg.shader_dims();
    let mut p = cfg.env_params(N as u32, N as u32);
    p.max_steps = max_steps;
    p.rollout_len = T as u32 + 1;
    let agent = gridnav::engine::layout::AgentParams {
        seed,
        ..cfg.agent_params()
    };
    let mut envs = kernels::env_reset(engine, &d, &p, &[agent], &[]).unwrap();
    for s in &mut envs.states {
        s.step = 0;
        s.counted = 1;
    }
    kernels::env_step(engine, &d, &p, &[agent], &envs, actions).unwrap()
}

fn parity(cfg: &Checked, make: &dyn Fn() -> Box<dyn Engine>) {
    let d = cfg.shader_dims();
    let od = d.obs_dim() as usize;
    let mut rng = TestRng::new(5);
    // One step more in the kernel path, for the observation after step T.
    let actions: Vec<u32> = (0..(T + 1) * N).map(|_| rng.below(d.n_actions)).collect();
    let seed = 1234;
    let want = kernel_path(cfg, MAX_STEPS, seed, &actions, &mut *make());
    // With no step limit the kernel never resets: its observation after a
    // truncating step is the episode's final one.
    let unlimited = kernel_path(cfg, u32::MAX, seed, &actions, &mut *make());
    let obs_at = |r: &kernels::Rollout, t: usize| r.obs[t * N * od..(t + 1) * N * od].to_vec();

    for next_step in [false, true] {
        let mut v = VecEnv::new(cfg, N as u32, make()).unwrap();
        assert_eq!(
            v.reset(seed).unwrap(),
            obs_at(&want, 0),
            "first observation"
        );
        let mut ends = vec![Vec::new(); N];
        let mut pending: Option<Vec<bool>> = None;
        for t in 0..T {
            if next_step {
                if let Some(mask) = pending.take() {
                    // Gymnasium's next-step autoreset: a step whose actions
                    // are thrown away and whose observation is the reset's.
                    let out = v.step(&vec![0; N], Some(&mask)).unwrap();
                    assert_eq!(out.obs, obs_at(&want, t), "reset step before {t}");
                }
            }
            let out = v.step(&actions[t * N..(t + 1) * N], None).unwrap();
            let rewards: Vec<f32> = want.transitions[t * N..(t + 1) * N]
                .iter()
                .map(|tr| tr.reward)
                .collect();
            assert_eq!(out.rewards, rewards, "rewards at step {t}");
            let done = (t as u32 + 1) % MAX_STEPS == 0;
            assert_eq!(out.truncated, vec![done; N], "truncation at step {t}");
            for e in &out.episodes {
                ends[e.env].push(*e);
            }
            if done {
                assert_eq!(out.episodes.len(), N, "every env ended at step {t}");
                if t == MAX_STEPS as usize - 1 {
                    assert_eq!(out.obs, obs_at(&unlimited, t + 1), "final observation");
                }
                if next_step {
                    pending = Some(out.truncated.clone());
                } else {
                    let first = v.reset_envs(&out.truncated).unwrap();
                    assert_eq!(first, obs_at(&want, t + 1), "reset after step {t}");
                }
            } else {
                assert_eq!(out.obs, obs_at(&want, t + 1), "observation after step {t}");
            }
        }
        for (i, e) in ends.iter().enumerate() {
            let stats = want.ep_stats[i];
            assert_eq!(e.len() as u32, stats.episodes, "env {i} episodes");
            assert_eq!(
                e.iter().map(|e| e.ret).sum::<f32>(),
                stats.ret,
                "env {i} return"
            );
            assert_eq!(e.iter().map(|e| e.targets).sum::<u32>(), stats.targets);
            assert_eq!(
                e.iter().map(|e| e.collisions).sum::<u32>(),
                stats.collisions
            );
            assert!(e.iter().all(|e| e.length == MAX_STEPS));
        }
        assert!(
            ends.iter()
                .flatten()
                .any(|e| e.targets > 0 || e.collisions > 0),
            "the episodes did something"
        );
    }
}

#[test]
fn vec_env_matches_env_step_on_the_cpu_backend() {
    for extra in [
        &[][..],
        &["env.dynamics=\"turtlebot\"", "env.map=\"rooms\""],
        &["env.target_shown=3"],
        &["env.dynamics=\"turtlebot\"", "env.target_shown=1"],
    ] {
        let c = cfg(extra);
        parity(&c, &cpu);
    }
}

#[test]
fn vec_env_matches_env_step_on_the_adapter() {
    let c = cfg(&["env.map=\"maze\""]);
    parity(&c, &gpu);
}

#[test]
fn bad_input_is_refused_and_leaves_the_env_usable() {
    let c = cfg(&[]);
    let mut v = VecEnv::new(&c, 3, cpu()).unwrap();
    let err = v.step(&[0, 0, 0], None).unwrap_err().to_string();
    assert!(err.contains("reset first"), "{err}");
    let first = v.reset(7).unwrap();
    let err = v.step(&[0, 4, 0], None).unwrap_err().to_string();
    assert!(err.contains("action 4 of env 1 is out of range"), "{err}");
    let err = v.step(&[0, 0], None).unwrap_err().to_string();
    assert!(err.contains("2 actions for 3 envs"), "{err}");
    let err = v.reset_envs(&[true]).unwrap_err().to_string();
    assert!(err.contains("reset mask of 1 entries for 3 envs"), "{err}");
    // Nothing moved: the refused calls changed no env.
    let mut fresh = VecEnv::new(&c, 3, cpu()).unwrap();
    assert_eq!(fresh.reset(7).unwrap(), first);
    assert_eq!(
        v.step(&[1, 2, 3], None).unwrap(),
        fresh.step(&[1, 2, 3], None).unwrap()
    );
    assert!(VecEnv::new(&c, 0, cpu()).is_err());
}

#[test]
fn a_seed_per_env_starts_each_env_on_its_own() {
    let c = cfg(&[]);
    let d = c.shader_dims();
    let od = d.obs_dim() as usize;
    let mut v = VecEnv::new(&c, 4, cpu()).unwrap();
    let one = v.reset(40).unwrap();
    assert_eq!(
        v.reset_seeds(&[40, 41, 42, 43]).unwrap(),
        one,
        "Gymnasium's list for 40"
    );
    let steps = |v: &mut VecEnv, first: Vec<f32>| {
        let mut all = first;
        for t in 0..30u32 {
            all.extend(v.step(&[t % 4, (t + 1) % 4, 2, 3], None).unwrap().obs);
        }
        all
    };
    let a0 = v.reset_seeds(&[40, 41, 7, 43]).unwrap();
    let a = steps(&mut v, a0);
    let b0 = v.reset_seeds(&[40, 41, 7, 43]).unwrap();
    assert_eq!(
        steps(&mut v, b0),
        a,
        "the same seeds, the same trajectories"
    );
    let c0 = v.reset(40).unwrap();
    let base = steps(&mut v, c0);
    let env = |all: &[f32], i: usize| -> Vec<f32> {
        all.chunks(4 * od)
            .flat_map(|row| row[i * od..(i + 1) * od].to_vec())
            .collect()
    };
    for i in [0, 1, 3] {
        assert_eq!(
            env(&a, i),
            env(&base, i),
            "env {i} keeps its seed's trajectory"
        );
    }
    assert_ne!(
        env(&a, 2),
        env(&base, 2),
        "env 2 runs from a seed of its own"
    );
    assert!(v.reset_seeds(&[1, 2]).is_err());
}
