//! The fused rollout on the GPU against its CPU twin: same actions and
//! observations, log-probs and values within 1e-5, truncation bootstraps.

mod common;
use common::*;
use gridnav::config::Config;
use gridnav::engine::consts::FLAG_TRUNCATED;
use gridnav::engine::kernels;
use gridnav::learn::model::init_params;

#[test]
fn gpu_rollout_matches_cpu_twin() {
    // The target shown for k steps: 7 envs over 123 steps, both dynamics,
    // the largest observation (16 rays and the flag) among them.
    let shown = |dynamics: &'static str, k: &'static str| -> [&'static str; 7] {
        [
            dynamics,
            k,
            "env.width=7",
            "env.height=6",
            "env.max_steps=41",
            "env.goal_radius=1.5",
            "env.rays=16",
        ]
    };
    let (grid_1, grid_3) = (
        shown("env.dynamics=\"grid\"", "env.target_shown=1"),
        shown("env.dynamics=\"grid\"", "env.target_shown=3"),
    );
    let (turtle_1, turtle_3) = (
        shown("env.dynamics=\"turtlebot\"", "env.target_shown=1"),
        shown("env.dynamics=\"turtlebot\"", "env.target_shown=3"),
    );
    for (sets, n, t) in [
        (&["env.rays=8", "env.max_steps=50"][..], 67u32, 70u32),
        (
            &[
                "env.width=64",
                "env.height=64",
                "env.rays=16",
                "env.max_steps=30",
                "agent.hidden=[64, 33]",
            ][..],
            9,
            70,
        ),
        (&grid_1[..], 7, 123),
        (&grid_3[..], 7, 123),
        (&turtle_1[..], 7, 123),
        (&turtle_3[..], 7, 123),
    ] {
        let mut all: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        all.push(format!("train.rollout_len={t}"));
        let cfg = Config::default().with_overrides(&all).unwrap();
        let d = cfg.shader_dims();
        let p = cfg.env_params(n, n);
        let params = init_params(&d, cfg.agent.init, 3);
        let (mut g, mut c) = (gpu(), cpu());
        let envs = kernels::env_reset(&mut *c, &d, &p, &[cfg.agent_params()], &[]).unwrap();
        let rc = kernels::rollout(&mut *c, &d, &p, &[cfg.agent_params()], &params, &envs).unwrap();
        let rg = kernels::rollout(&mut *g, &d, &p, &[cfg.agent_params()], &params, &envs).unwrap();
        let actions =
            |r: &kernels::Rollout| r.transitions.iter().map(|t| t.action).collect::<Vec<_>>();
        assert_eq!(actions(&rg), actions(&rc), "sampled actions");
        assert_eq!(rg.obs, rc.obs, "observations");
        assert_eq!(
            rg.envs
                .states
                .iter()
                .map(|s| (s.x, s.y, s.tx, s.ty, s.episode, s.step, s.target_age))
                .collect::<Vec<_>>(),
            rc.envs
                .states
                .iter()
                .map(|s| (s.x, s.y, s.tx, s.ty, s.episode, s.step, s.target_age))
                .collect::<Vec<_>>()
        );
        let field = |r: &kernels::Rollout, f: fn(&gridnav::engine::layout::Transition) -> f32| {
            r.transitions.iter().map(f).collect::<Vec<f32>>()
        };
        assert_close(
            "log-probs",
            &field(&rg, |t| t.logp),
            &field(&rc, |t| t.logp),
            1e-5,
        );
        assert_close(
            "values",
            &field(&rg, |t| t.value),
            &field(&rc, |t| t.value),
            1e-5,
        );
        assert_close(
            "rewards",
            &field(&rg, |t| t.reward),
            &field(&rc, |t| t.reward),
            1e-6,
        );
        assert_close(
            "bootstrap values",
            &field(&rg, |t| t.boot_value),
            &field(&rc, |t| t.boot_value),
            1e-5,
        );
        assert_close("last values", &rg.last_value, &rc.last_value, 1e-5);
        assert!(
            rc.transitions
                .iter()
                .any(|t| t.flags == FLAG_TRUNCATED && t.boot_value != 0.0),
            "truncations carry a bootstrap value"
        );
        assert!(rc
            .transitions
            .iter()
            .all(|t| t.logp <= 0.0 && t.logp.is_finite()));
        assert!(rc.ep_stats.iter().all(|s| s.steps == t));
    }
}

#[test]
fn kernels_without_naga_runtime_checks_compute_what_the_checked_build_does() {
    // The engine builds kernels without bounds checks and loop guards; the
    // checked build must agree bit for bit (rollout, then GAE and gradient
    // through a whole update).
    let cfg = Config::default()
        .with_overrides(&[
            "env.max_steps=40".into(),
            "train.rollout_len=45".into(),
            "train.num_envs=37".into(),
            "train.minibatches=5".into(),
        ])
        .unwrap();
    let d = cfg.shader_dims();
    let p = cfg.env_params(37, 37);
    let params = init_params(&d, cfg.agent.init, 9);
    let mut fast = gpu_engine();
    let mut checked = gpu_engine().with_runtime_checks(true);
    let envs = kernels::env_reset(&mut fast, &d, &p, &[cfg.agent_params()], &[]).unwrap();
    let a = kernels::rollout(&mut fast, &d, &p, &[cfg.agent_params()], &params, &envs).unwrap();
    let b = kernels::rollout(&mut checked, &d, &p, &[cfg.agent_params()], &params, &envs).unwrap();
    assert_eq!(a.obs, b.obs);
    assert_eq!(a.transitions, b.transitions);
    assert_eq!(a.last_value, b.last_value);
    let mut t1 = gridnav::learn::trainer::Trainer::new(cfg.clone(), Box::new(fast)).unwrap();
    let mut t2 = gridnav::learn::trainer::Trainer::new(cfg, Box::new(checked)).unwrap();
    for _ in 0..2 {
        assert_eq!(
            t1.update().unwrap().actor_loss,
            t2.update().unwrap().actor_loss
        );
    }
    assert_eq!(t1.params(), t2.params());
}
