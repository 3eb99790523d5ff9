//! `env_step`'s `obs_after` flag (`StepRange::obs_after`), which the vector
//! env (`vec_env::VecEnv`) steps with: each step's observation slot holds the
//! observation after the step instead of before it. Held to the flag off
//! (the observation after step t is the one before step t + 1, auto-resets
//! included) on the CPU twin and on the adapter, and the adapter to the twin
//! bit for bit, at odd env counts.

mod common;
use common::*;
use gridnav::config::Checked;
use gridnav::engine::bindings::EnvStepBindings;
use gridnav::engine::consts::ENV_THREADS;
use gridnav::engine::kernels::{self, bank_words, Envs};
use gridnav::engine::layout::*;
use gridnav::engine::recording::{BufferKind, Engine, Recording};
use gridnav::engine::shaders::{step_ranges, ShaderDims};

/// What `env_step` over `actions` (`[T][N]`) leaves, run with `obs_after`.
#[derive(Debug, PartialEq)]
struct Stepped {
    obs: Vec<f32>,
    transitions: Vec<Transition>,
    states: Vec<EnvState>,
    maps: Vec<u32>,
    ep_stats: Vec<EpisodeStats>,
}

fn run(
    engine: &mut dyn Engine,
    cfg: &Checked,
    envs: &Envs,
    actions: &[u32],
    obs_after: u32,
) -> anyhow::Result<Stepped> {
    let d: ShaderDims = cfg.shader_dims();
    let n = envs.states.len();
    let t = actions.len() / n;
    let mut p = cfg.env_params(n as u32, n as u32);
    p.rollout_len = t as u32;
    let od = d.obs_dim() as usize;
    let mut rec = Recording::default();
    let mut buffer = |label: &str, bytes: usize, kind| -> gridnav::Result<_> {
        engine.create_buffer(label, bytes as u64, kind)
    };
    let envp = buffer(
        "envp",
        std::mem::size_of::<EnvParams>(),
        BufferKind::Uniform,
    )?;
    let agents = buffer(
        "agents",
        std::mem::size_of::<AgentParams>(),
        BufferKind::Uniform,
    )?;
    let state = buffer(
        "state",
        n * std::mem::size_of::<EnvState>(),
        BufferKind::Storage,
    )?;
    let maps = buffer("maps", envs.maps.len() * 4, BufferKind::Storage)?;
    let bank = buffer(
        "bank",
        bank_words(&envs.bank).len() * 4,
        BufferKind::Storage,
    )?;
    let stats = buffer("stats", n * 32, BufferKind::Storage)?;
    let acts = buffer("actions", actions.len() * 4, BufferKind::Storage)?;
    let obs = buffer("obs", t * n * od * 4, BufferKind::Storage)?;
    let trans = buffer("trans", t * n * 24, BufferKind::Storage)?;
    rec.upload(envp, &[p]);
    rec.upload(agents, &[cfg.agent_params()]);
    rec.upload(state, &envs.states);
    rec.upload(maps, &envs.maps);
    rec.upload(bank, bank_words(&envs.bank));
    rec.upload(acts, actions);
    // Several dispatches, as llvmpipe's loop limit needs: the flag holds
    // across a split.
    for mut r in step_ranges(p.rollout_len, d.rollout_chunk(&p).min(t as u32 / 2).max(1)) {
        r.obs_after = obs_after;
        let range = engine.create_buffer("range", 16, BufferKind::Uniform)?;
        rec.upload(range, &[r]);
        rec.dispatch(
            &d,
            (n as u32).div_ceil(ENV_THREADS),
            EnvStepBindings {
                envp,
                env_state: state,
                maps,
                ep_stats: stats,
                actions: acts,
                obs_buf: obs,
                transitions: trans,
                range,
                map_bank: bank,
                agents,
            },
        );
    }
    let ids = [
        rec.download(obs),
        rec.download(trans),
        rec.download(state),
        rec.download(maps),
        rec.download(stats),
    ];
    let mut out = engine.run(&rec)?;
    Ok(Stepped {
        obs: out.take(ids[0], t * n * od)?,
        transitions: out.take(ids[1], t * n)?,
        states: out.take(ids[2], n)?,
        maps: out.take(ids[3], envs.maps.len())?,
        ep_stats: out.take(ids[4], n)?,
    })
}

fn configs() -> Vec<Checked> {
    let base = ["train.num_envs=1", "train.minibatches=1"];
    [
        &["env.rays=8", "env.max_steps=23"][..],
        &[
            "env.width=9",
            "env.height=7",
            "env.map=rooms",
            "env.rays=3",
            "env.max_steps=17",
        ],
        &["env.dynamics=turtlebot", "env.rays=5", "env.max_steps=19"],
        &["env.rays=4", "env.max_steps=13", "env.target_shown=2"],
        &[
            "env.dynamics=turtlebot",
            "env.rays=3",
            "env.max_steps=11",
            "env.target_shown=1",
        ],
    ]
    .iter()
    .map(|extra| config_with(&base, extra))
    .collect()
}

/// With the flag, slot t holds what slot t + 1 holds without it; everything
/// else is the same.
fn check_against_flag_off(make: &dyn Fn() -> Box<dyn Engine>, name: &str) {
    for (c, cfg) in configs().iter().enumerate() {
        let d = cfg.shader_dims();
        let od = d.obs_dim() as usize;
        for n in [1usize, 67] {
            let t = 41;
            let p = cfg.env_params(n as u32, n as u32);
            let mut engine = make();
            let envs =
                kernels::env_reset(&mut *engine, &d, &p, &[cfg.agent_params()], &[]).unwrap();
            let actions = random_actions((t + 1) * n, 11 + c as u64, d.n_actions);
            let off = run(&mut *engine, cfg, &envs, &actions, 0).unwrap();
            let on = run(&mut *engine, cfg, &envs, &actions[..t * n], 1).unwrap();
            let what = format!("{name}, config {c}, {n} envs");
            assert_eq!(on.obs[..], off.obs[n * od..], "observations after: {what}");
            assert_eq!(on.transitions[..], off.transitions[..t * n], "{what}");
            // The flag-off run took one step more: step the flag-on run's
            // end once more with the flag off and the two meet.
            let end = Envs {
                states: on.states.clone(),
                maps: on.maps.clone(),
                bank: Vec::new(),
            };
            let last = run(&mut *engine, cfg, &end, &actions[t * n..], 0).unwrap();
            assert_eq!(last.states, off.states, "states: {what}");
            assert_eq!(last.maps, off.maps, "maps: {what}");
            assert_eq!(
                last.obs[..],
                on.obs[(t - 1) * n * od..],
                "the last observation after is the next one before: {what}"
            );
            let ended: u32 = on.ep_stats.iter().map(|s| s.episodes).sum();
            assert!(ended > 0, "episodes ended and reset in the run: {what}");
        }
    }
}

fn random_actions(len: usize, seed: u64, n_actions: u32) -> Vec<u32> {
    let mut rng = gridnav::learn::model::HostRng::new(seed, 0xAC7);
    (0..len).map(|_| rng.below(n_actions)).collect()
}

#[test]
fn obs_after_is_the_next_steps_obs_before_on_the_cpu_backend() {
    check_against_flag_off(&cpu, "CPU twin");
}

#[test]
fn obs_after_is_the_next_steps_obs_before_on_the_adapter() {
    check_against_flag_off(&gpu, "adapter");
}

#[test]
fn gpu_obs_after_is_bit_exact_with_cpu_twin() {
    for (c, cfg) in configs().iter().enumerate() {
        let d = cfg.shader_dims();
        let n = 131usize;
        let p = cfg.env_params(n as u32, n as u32);
        let (mut c_eng, mut g_eng) = (cpu(), gpu());
        let envs = kernels::env_reset(&mut *c_eng, &d, &p, &[cfg.agent_params()], &[]).unwrap();
        let actions = random_actions(53 * n, 5 + c as u64, d.n_actions);
        let oc = run(&mut *c_eng, cfg, &envs, &actions, 1).unwrap();
        let og = run(&mut *g_eng, cfg, &envs, &actions, 1).unwrap();
        assert_eq!(og, oc, "config {c}");
    }
}

#[test]
fn engines_refuse_a_flag_other_than_0_or_1() {
    let cfg = &configs()[0];
    let d = cfg.shader_dims();
    let p = cfg.env_params(3, 3);
    for (make, name) in [(cpu as fn() -> Box<dyn Engine>, "CPU"), (gpu, "adapter")] {
        let mut engine = make();
        let envs = kernels::env_reset(&mut *engine, &d, &p, &[cfg.agent_params()], &[]).unwrap();
        let err = run(&mut *engine, cfg, &envs, &[0; 6], 2).unwrap_err();
        assert!(
            format!("{err:#}").contains("obs_after is 2"),
            "{name}: {err:#}"
        );
    }
}
