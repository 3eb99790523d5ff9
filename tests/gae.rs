//! GAE: both CPU twins against a CleanRL-style reference loop in f64, both GPU
//! kernels against the twins, at odd sizes with random dones and truncations.

mod common;
use common::*;
use gridnav::engine::consts::{FLAG_TERMINATED, FLAG_TRUNCATED};
use gridnav::engine::kernels;
use gridnav::engine::layout::*;
use gridnav::engine::shaders::ShaderDims;

/// Kernels for `agents` agents.
fn dims(agents: u32) -> ShaderDims {
    ShaderDims {
        agents,
        rays: 0,
        h1: 8,
        h2: 8,
        n_actions: 4,
        map_w: 8,
        map_h: 8,
        maze: false,
        turtlebot: false,
        target_shown: 0,
    }
}

struct Case {
    p: GaeParams,
    /// Each agent its own gamma and lambda.
    agents: Vec<AgentParams>,
    transitions: Vec<Transition>,
    last_value: Vec<f32>,
}

/// `n` envs in blocks of `n / agents`, agent k with gamma 0.99 - 0.03 k and lambda 0.95 - 0.1 k.
fn case(n: u32, t: u32, seed: u64, bootstrap: bool, agents: u32) -> Case {
    let mut rng = TestRng::new(seed);
    let transitions = (0..n * t)
        .map(|_| {
            let r = rng.unit();
            let flags = if r < 0.05 {
                FLAG_TERMINATED
            } else if r < 0.10 {
                FLAG_TRUNCATED
            } else {
                0
            };
            Transition {
                action: 0,
                logp: 0.0,
                value: rng.range(-2.0, 2.0),
                reward: rng.range(-1.0, 1.0),
                flags,
                boot_value: if flags == FLAG_TRUNCATED {
                    rng.range(-2.0, 2.0)
                } else {
                    0.0
                },
            }
        })
        .collect();
    let last_value = (0..n).map(|_| rng.range(-2.0, 2.0)).collect();
    let p = GaeParams {
        n_envs: n,
        rollout_len: t,
        envs_per_agent: n / agents,
        bootstrap_truncation: bootstrap as u32,
    };
    let agents = (0..agents)
        .map(|k| AgentParams {
            gamma: 0.99 - 0.03 * k as f32,
            lambda: 0.95 - 0.1 * k as f32,
            ..AgentParams::default()
        })
        .collect();
    Case {
        p,
        agents,
        transitions,
        last_value,
    }
}

/// CleanRL's ppo.py loop, written for [T][N] buffers with a truncation
/// bootstrap: next value is the saved final-observation value on truncation.
fn reference(c: &Case) -> Vec<[f32; 2]> {
    let (n, t) = (c.p.n_envs as usize, c.p.rollout_len as usize);
    let mut out = vec![[0.0f32; 2]; n * t];
    for env in 0..n {
        let agent = &c.agents[env / c.p.envs_per_agent as usize];
        let (gamma, lam) = (agent.gamma as f64, agent.lambda as f64);
        let mut lastgaelam = 0.0f64;
        for step in (0..t).rev() {
            let tr = &c.transitions[step * n + env];
            let terminated = tr.flags & FLAG_TERMINATED != 0;
            let truncated = tr.flags & FLAG_TRUNCATED != 0;
            let done = terminated || truncated;
            let nextvalues = if truncated && c.p.bootstrap_truncation == 1 && !terminated {
                tr.boot_value as f64
            } else if done {
                0.0
            } else if step == t - 1 {
                c.last_value[env] as f64
            } else {
                c.transitions[(step + 1) * n + env].value as f64
            };
            let delta = tr.reward as f64 + gamma * nextvalues - tr.value as f64;
            let nextnonterminal = if done { 0.0 } else { 1.0 };
            lastgaelam = delta + gamma * lam * nextnonterminal * lastgaelam;
            out[step * n + env] = [lastgaelam as f32, (lastgaelam + tr.value as f64) as f32];
        }
    }
    out
}

fn flat(v: &[[f32; 2]]) -> Vec<f32> {
    v.iter().flat_map(|p| *p).collect()
}

fn run(engine: &mut dyn gridnav::engine::recording::Engine, scan: bool, c: &Case) -> Vec<f32> {
    let d = dims(c.agents.len() as u32);
    flat(
        &kernels::gae(
            engine,
            &d,
            scan,
            &c.p,
            &c.agents,
            &c.transitions,
            &c.last_value,
        )
        .unwrap(),
    )
}

#[test]
fn cpu_twins_match_cleanrl_reference() {
    for (n, t, seed, boot, k) in [
        (7, 123, 1, true, 1),
        (7, 123, 2, false, 7),
        (1, 1, 3, true, 1),
        (3, 1000, 4, true, 3),
        (5, 257, 5, true, 1),
        (70, 33, 6, true, 7),
    ] {
        let c = case(n, t, seed, boot, k);
        let want = flat(&reference(&c));
        let mut e = cpu();
        assert_close(
            &format!("loop N={n} T={t}"),
            &run(&mut *e, false, &c),
            &want,
            1e-5,
        );
        assert_close(
            &format!("scan N={n} T={t}"),
            &run(&mut *e, true, &c),
            &want,
            1e-5,
        );
    }
}

#[test]
fn gpu_kernels_match_cpu_twins() {
    // One engine serves every agent count.
    let mut g_engine = gpu();
    let mut c_engine = cpu();
    for (n, t, seed, k) in [
        (7, 123, 11, 1),
        (1, 1000, 12, 1),
        (70, 33, 13, 7),
        (1, 1, 14, 1),
        (7, 300, 15, 7),
    ] {
        let c = case(n, t, seed, true, k);
        let want = flat(&reference(&c));
        for scan in [false, true] {
            let got = run(&mut *g_engine, scan, &c);
            assert_close(
                &format!("gpu scan={scan} N={n} T={t} vs twin"),
                &got,
                &run(&mut *c_engine, scan, &c),
                1e-5,
            );
            assert_close(
                &format!("gpu scan={scan} N={n} T={t} vs reference"),
                &got,
                &want,
                1e-5,
            );
        }
    }
}
