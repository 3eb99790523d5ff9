//! `env.target_shown`: the observation hides the target k steps after it is
//! drawn, and nothing else changes. A reference written apart from the
//! kernels: the same envs and actions with the target always shown, stepped
//! one step at a time so that each draw (a reach, a reset) is seen in the
//! states, give the expected observations of the run with k; rewards, flags
//! and states must not move. Then the setting's TOML, its errors, and
//! checkpoints trained with it.

mod common;
use common::bin::{input_error, ok, smoke_args, tmp};
use common::*;
use gridnav::config::{Checked, Config, TargetShown};
use gridnav::engine::consts::FLAG_TRUNCATED;
use gridnav::engine::kernels::{self, Envs, Rollout};
use gridnav::engine::layout::EnvState;
use gridnav::learn::checkpoint::Checkpoint;

const N: usize = 7;
const T: usize = 123;

fn cfg(dynamics: &str, shown: &str) -> Checked {
    config_with(
        &[
            &format!("env.dynamics=\"{dynamics}\""),
            &format!("env.target_shown={shown}"),
            "env.width=7",
            "env.height=6",
            "env.rays=3",
            "env.density=0.2",
            "env.max_steps=41",
            "env.goal_radius=1.5",
            "train.num_envs=7",
            "train.minibatches=1",
        ],
        &[],
    )
}

/// The always-shown run, one step per dispatch: each holds the observation
/// before its step, the step's transitions and the states after it.
fn reference(cfg: &Checked, start: &Envs, actions: &[u32]) -> Vec<Rollout> {
    let d = cfg.shader_dims();
    let mut p = cfg.env_params(N as u32, N as u32);
    p.rollout_len = 1;
    let mut engine = cpu();
    let mut steps: Vec<Rollout> = Vec::new();
    for t in 0..T {
        let envs = steps.last().map_or(start, |s| &s.envs);
        let agents = [cfg.agent_params()];
        let row = &actions[t * N..(t + 1) * N];
        steps.push(kernels::env_step(&mut *engine, &d, &p, &agents, envs, row).unwrap());
    }
    steps
}

/// Steps since each env's target was drawn, before each step and after the
/// last (T + 1 rows): 0 at the
/// start (the reset drew it), 0 after a step that reached a target (its
/// count of targets grew) or ended the episode (the reset drew a new one),
/// else one more.
fn ages(start: &[EnvState], steps: &[Rollout]) -> Vec<Vec<u32>> {
    let mut age = vec![0u32; N];
    let mut before = start;
    let mut out = Vec::new();
    for step in steps {
        out.push(age.clone());
        for e in 0..N {
            let truncated = step.transitions[e].flags & FLAG_TRUNCATED != 0;
            let reached = step.envs.states[e].targets > before[e].targets;
            age[e] = if truncated || reached { 0 } else { age[e] + 1 };
        }
        before = &step.envs.states;
    }
    out.push(age);
    out
}

fn random_actions(n_actions: u32, seed: u64) -> Vec<u32> {
    let mut rng = TestRng::new(seed);
    (0..T * N).map(|_| rng.below(n_actions)).collect()
}

#[test]
fn the_observation_hides_the_target_k_steps_after_each_draw() {
    for dynamics in ["grid", "turtlebot"] {
        let always = cfg(dynamics, "\"always\"");
        let da = always.shader_dims();
        let start = kernels::env_reset(
            &mut *cpu(),
            &da,
            &always.env_params(N as u32, N as u32),
            &[always.agent_params()],
            &[],
        )
        .unwrap();
        let actions = random_actions(da.n_actions, 3);
        let r = reference(&always, &start, &actions);
        let ages = ages(&start.states, &r);
        // The target's coordinates: the grid's position, the turtlebot's offset.
        let at = if dynamics == "grid" { 2 } else { 0 };
        let reached = r
            .iter()
            .flat_map(|s| &s.transitions)
            .filter(|t| t.reward > 5.0)
            .count();
        assert!(reached > 5, "{dynamics}: {reached} targets reached");
        for k in [1u32, 3] {
            let with_k = cfg(dynamics, &k.to_string());
            let d = with_k.shader_dims();
            assert_eq!(d.obs_dim(), da.obs_dim() + 1);
            let od = d.obs_dim() as usize;
            let mut p = with_k.env_params(N as u32, N as u32);
            p.rollout_len = T as u32;
            // The run with k: one dispatch group for all T steps, from the same envs.
            let run = kernels::env_step(
                &mut *cpu(),
                &d,
                &p,
                &[with_k.agent_params()],
                &start,
                &actions,
            )
            .unwrap();
            let (mut hidden, mut shown_later) = (0, 0);
            for (t, age_t) in ages[..T].iter().enumerate() {
                for (e, &age) in age_t.iter().enumerate() {
                    let mut want = r[t].obs[e * (od - 1)..(e + 1) * (od - 1)].to_vec();
                    let shown = age < k;
                    if !shown {
                        want[at] = -1.0;
                        want[at + 1] = -1.0;
                        hidden += 1;
                    } else if t > 0 && age == 0 && r[t - 1].transitions[e].flags == 0 {
                        shown_later += 1;
                    }
                    want.push(if shown { 1.0 } else { 0.0 });
                    let got = &run.obs[(t * N + e) * od..(t * N + e + 1) * od];
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(
                        bits(got),
                        bits(&want),
                        "{dynamics}, k = {k}, step {t}, env {e} (age {age}): {got:?} vs {want:?}"
                    );
                }
            }
            assert!(
                hidden > 0,
                "{dynamics}, k = {k}: no observation hid the target"
            );
            assert!(
                shown_later > 0,
                "{dynamics}, k = {k}: no target drawn after a reach was shown"
            );
            let always_transitions: Vec<_> = r.iter().flat_map(|s| s.transitions.clone()).collect();
            assert_eq!(
                run.transitions, always_transitions,
                "{dynamics}, k = {k}: rewards and flags"
            );
            // The states but the age counter are the always-shown run's; the
            // counter is the steps since the last draw.
            let last = &r[T - 1].envs.states;
            for e in 0..N {
                let age = run.envs.states[e].target_age;
                assert_eq!(age, ages[T][e], "{dynamics}, k = {k}: env {e}'s age");
                assert_eq!(
                    EnvState {
                        target_age: 0,
                        ..run.envs.states[e]
                    },
                    last[e],
                    "{dynamics}, k = {k}: env {e}'s state"
                );
            }
            assert_eq!(run.envs.maps, r[T - 1].envs.maps);
        }
        // Always shown, the counter is never kept: the states are what they
        // were before the setting existed.
        assert!(r
            .iter()
            .flat_map(|s| &s.envs.states)
            .all(|s| s.target_age == 0));
    }
}

#[test]
fn the_setting_reads_always_or_a_step_count() {
    let default = Config::default();
    assert_eq!(default.env.target_shown, TargetShown::Always);
    assert!(default.to_toml().contains("target_shown = \"always\""));
    let three = default
        .with_overrides(&["env.target_shown=3".into()])
        .unwrap();
    assert_eq!(three.env.target_shown, TargetShown::Steps(3));
    assert!(three.to_toml().contains("target_shown = 3"));
    assert_eq!(
        Config::from_toml(&three.to_toml())
            .unwrap()
            .env
            .target_shown,
        TargetShown::Steps(3)
    );
    let back = three
        .with_overrides(&["env.target_shown=always".into()])
        .unwrap();
    assert_eq!(back.env.target_shown, TargetShown::Always);
    assert_eq!(back.shader_dims(), default.check().unwrap().shader_dims());
    // A config saved before the setting existed showed the target always.
    let old = Config::default()
        .to_toml()
        .replace("target_shown = \"always\"\n", "");
    assert!(!old.contains("target_shown"));
    assert_eq!(
        Config::from_saved_toml(&old).unwrap().env.target_shown,
        TargetShown::Always
    );
}

#[test]
fn a_step_count_out_of_range_is_one_input_error() {
    let d = Config::default();
    for (set, needle) in [
        (
            "env.target_shown=0",
            "env.target_shown = 0 is out of range: use \"always\" or 1..=1000",
        ),
        (
            "env.target_shown=1001",
            "env.target_shown = 1001 is out of range: use \"always\" or 1..=1000",
        ),
        (
            "env.target_shown=-1",
            "expected \"always\" or a number of steps",
        ),
        (
            "env.target_shown=sometimes",
            "expected \"always\" or a number of steps",
        ),
        ("env.target_shown=1.5", "env.target_shown"),
    ] {
        let e = d.with_overrides(&[set.into()]).unwrap_err();
        assert_eq!(e.kind(), gridnav::ErrorKind::Input, "{set}: {e}");
        let msg = e.to_string();
        assert!(msg.contains(needle), "{set}: {msg}");
        assert!(!msg.contains('\n'), "{set}: {msg}");
        input_error(&["config", "--set", set], needle);
    }
    // The bound is the config's own max_steps.
    let short = ["env.max_steps=50".to_string(), "env.target_shown=50".into()];
    assert!(d.with_overrides(&short).is_ok());
    // It fixes the observation's size, which every agent of a population shares.
    let e = gridnav::config::Sweep::parse("env.target_shown=1,2").unwrap_err();
    assert!(
        e.to_string().contains("cannot sweep 'env.target_shown'"),
        "{e}"
    );
}

/// `gridnav eval` of the run in `run` on the CPU backend with `sets`.
fn eval_args<'a>(run: &'a str, sets: &'a [String]) -> Vec<&'a str> {
    let mut args = vec!["eval", "--checkpoint", run, "--backend", "cpu", "--quiet"];
    for s in sets {
        args.extend(["--set", s.as_str()]);
    }
    args
}

#[test]
fn checkpoints_record_the_setting_and_refuse_another_observation() {
    let out = tmp("target-shown-ck");
    ok(&smoke_args(
        &out,
        &["--updates", "1", "--set", "env.target_shown=2"],
    ));
    let newest = |out: &std::path::Path| {
        let files = std::fs::read_dir(out.join("checkpoints")).unwrap();
        let newest = files
            .map(|e| e.unwrap().path())
            .max()
            .expect("a checkpoint");
        Checkpoint::load(&newest).unwrap()
    };
    let ck = newest(&out);
    assert_eq!(ck.config.env.target_shown, TargetShown::Steps(2));
    let d = ck.config.shader_dims();
    // The first layer's inputs: 4, the rays and the flag.
    assert_eq!(d.obs_dim(), 4 + ck.config.env.rays + 1);
    assert_eq!(ck.params.len(), d.agent_params() as usize);
    let run = out.to_str().unwrap();
    // Another number of steps reads the same features.
    ok(&eval_args(run, &["env.target_shown=5".into()]));
    // Without the flag the network's first layer has one input too many.
    input_error(
        &eval_args(run, &["env.target_shown=always".into()]),
        "keep agent.hidden, env.rays and env.target_shown as trained",
    );
    // One ray more in the flag's place: the same size, other features.
    let rays = ck.config.env.rays;
    input_error(
        &eval_args(
            run,
            &[
                "env.target_shown=always".into(),
                format!("env.rays={}", rays + 1),
            ],
        ),
        &format!("its observation ({rays} rays, env.target_shown = 2) does not match"),
    );
    // A resume carries the setting on.
    ok(&[
        "train",
        "--resume",
        run,
        "--updates",
        "2",
        "--backend",
        "cpu",
        "--quiet",
    ]);
    let again = newest(&out);
    assert_eq!(
        (again.update, again.config.env.target_shown),
        (2, TargetShown::Steps(2))
    );
}
