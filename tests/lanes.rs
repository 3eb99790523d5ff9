//! The lane engine against the scalar twins: `rollout` and `env_step` give
//! the same bits at every lane width this CPU runs, over every dynamics x
//! generator pair, odd env counts that are no multiple of any width, agents
//! whose blocks of envs cut lane chunks short, and step ranges split in two.

mod common;
use common::*;
use gridnav::config::{Checked, Config};
use gridnav::cpu::engine::CpuEngine;
use gridnav::cpu::lanes::width::Width;
use gridnav::engine::kernels::{self, Envs, Rollout};
use gridnav::engine::layout::{AgentParams, EnvParams};
use gridnav::engine::recording::Engine;
use gridnav::engine::shaders::ShaderDims;
use gridnav::env::evaluate::{run_episodes, EvalOptions};
use gridnav::learn::model::init_params;

struct Case {
    cfg: Checked,
    d: ShaderDims,
    p: EnvParams,
    agents: Vec<AgentParams>,
    bank: Vec<u32>,
}

/// `k` agents of `epa` envs each, with their own seeds and rewards.
fn case(sets: &[&str], k: u32, epa: u32) -> Case {
    let maps = format!("{}/tests/data/two-maps.txt", env!("CARGO_MANIFEST_DIR"));
    let mut all: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    if sets.iter().any(|s| s.contains("\"file\"")) {
        all.push(format!("env.map_file=\"{maps}\""));
        all.push("env.width=8".into());
        all.push("env.height=8".into());
    }
    let cfg = Config::default().with_overrides(&all).unwrap();
    let mut d = cfg.shader_dims();
    d.agents = k;
    let bank = gridnav::env::map_file::load(&cfg).unwrap();
    let mut p = cfg.env_params(k * epa, epa);
    p.file_maps = bank.len() as u32 / d.map_words();
    let agents = (0..k)
        .map(|a| AgentParams {
            seed: cfg.train.seed + 17 * a,
            goal: cfg.env.goal + a as f32,
            ..cfg.agent_params()
        })
        .collect();
    Case {
        cfg,
        d,
        p,
        agents,
        bank,
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Every output of a rollout, floats as bits.
fn assert_same(what: &str, a: &Rollout, b: &Rollout) {
    assert_eq!(a.envs.states, b.envs.states, "{what}: env states");
    assert_eq!(a.envs.maps, b.envs.maps, "{what}: maps");
    assert_eq!(a.ep_stats, b.ep_stats, "{what}: episode stats");
    assert_eq!(bits(&a.obs), bits(&b.obs), "{what}: observations");
    let t = |r: &Rollout| {
        r.transitions
            .iter()
            .map(|t| {
                (
                    t.action,
                    t.logp.to_bits(),
                    t.value.to_bits(),
                    t.reward.to_bits(),
                    t.flags,
                    t.boot_value.to_bits(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(t(a), t(b), "{what}: transitions");
    assert_eq!(
        bits(&a.last_value),
        bits(&b.last_value),
        "{what}: last values"
    );
}

fn engines() -> Vec<(String, Box<dyn Engine>)> {
    Width::available()
        .into_iter()
        .map(|w| {
            (
                w.name().to_string(),
                Box::new(CpuEngine::with_lanes(Some(w))) as Box<dyn Engine>,
            )
        })
        .collect()
}

/// Both kernels on the twins and at every width, from the same envs.
fn check(what: &str, c: &Case) {
    let mut twins = CpuEngine::with_lanes(None);
    let envs: Envs = kernels::env_reset(&mut twins, &c.d, &c.p, &c.agents, &c.bank).unwrap();
    let params: Vec<f32> = (0..c.agents.len() as u32)
        .flat_map(|a| init_params(&c.d, c.cfg.agent.init, 3 + a))
        .collect();
    let (n, t) = (c.p.n_envs as usize, c.p.rollout_len as usize);
    let mut rng = TestRng::new(11);
    let actions: Vec<u32> = (0..n * t).map(|_| rng.below(c.d.n_actions)).collect();
    let rt = kernels::rollout(&mut twins, &c.d, &c.p, &c.agents, &params, &envs).unwrap();
    let et = kernels::env_step(&mut twins, &c.d, &c.p, &c.agents, &envs, &actions).unwrap();
    // The test means something only if the rare events happen.
    let flags = rt.transitions.iter().filter(|t| t.flags != 0).count();
    assert!(flags > 0, "{what}: no episode ended in the rollout");
    let reached = rt.transitions.iter().filter(|t| t.reward > 5.0).count();
    assert!(reached > 0, "{what}: no target was reached");
    for (name, mut e) in engines() {
        let rl = kernels::rollout(&mut *e, &c.d, &c.p, &c.agents, &params, &envs).unwrap();
        assert_same(&format!("{what}, rollout, {name}"), &rl, &rt);
        let el = kernels::env_step(&mut *e, &c.d, &c.p, &c.agents, &envs, &actions).unwrap();
        assert_same(&format!("{what}, env_step, {name}"), &el, &et);
    }
}

const GENERATORS: [&str; 5] = ["open", "random", "rooms", "maze", "file"];

#[test]
fn lanes_equal_the_twins_for_every_dynamics_and_generator() {
    for dynamics in ["grid", "turtlebot"] {
        for map in GENERATORS {
            let sets = [
                format!("env.dynamics=\"{dynamics}\""),
                format!("env.map=\"{map}\""),
                "env.rays=5".into(),
                "env.width=9".into(),
                "env.height=8".into(),
                "env.max_steps=23".into(),
                "env.goal_radius=1.5".into(),
                "train.rollout_len=53".into(),
            ];
            let sets: Vec<&str> = sets.iter().map(|s| s.as_str()).collect();
            check(&format!("{dynamics} x {map}"), &case(&sets, 1, 37));
        }
    }
}

#[test]
fn lanes_equal_the_twins_with_the_target_shown_for_k_steps() {
    for dynamics in ["grid", "turtlebot"] {
        for (k, rays) in [(1, 16), (3, 5)] {
            let sets = [
                format!("env.dynamics=\"{dynamics}\""),
                format!("env.target_shown={k}"),
                format!("env.rays={rays}"),
                "env.width=7".into(),
                "env.height=6".into(),
                "env.max_steps=41".into(),
                "env.goal_radius=1.5".into(),
                "train.rollout_len=123".into(),
            ];
            let sets: Vec<&str> = sets.iter().map(|s| s.as_str()).collect();
            // 7 envs: fewer than a chunk at every width; 37: a ragged last chunk.
            for n in [7, 37] {
                let what = format!("{dynamics}, target shown for {k}, {n} envs");
                check(&what, &case(&sets, 1, n));
            }
        }
    }
}

#[test]
fn lanes_equal_the_twins_across_agents_sizes_and_greedy_heads() {
    // Three agents of 19 envs: chunks cut at agent boundaries, 57 envs in all.
    let c = case(
        &["env.rays=16", "env.max_steps=31", "train.rollout_len=40"],
        3,
        19,
    );
    check("3 agents x 19 envs", &c);
    // Wide maps (two words per row), wide odd hidden layers, no rays.
    let c = case(
        &[
            "env.width=41",
            "env.height=7",
            "env.rays=0",
            "env.max_steps=17",
            "agent.hidden=[64, 33]",
            "train.rollout_len=35",
        ],
        1,
        101,
    );
    check("41x7 map, hidden [64, 33]", &c);
    // Fewer envs than one chunk.
    let c = case(
        &[
            "env.dynamics=\"turtlebot\"",
            "env.width=5",
            "env.height=4",
            "env.rays=3",
            "env.max_steps=9",
            "env.goal_radius=2.0",
            "train.rollout_len=30",
        ],
        1,
        3,
    );
    check("3 envs", &c);
    // A shard of a sharded run (train.shards): its envs key their random
    // streams by the run-wide index, env_offset + local index.
    let mut c = case(
        &[
            "env.rays=4",
            "env.max_steps=19",
            "env.width=6",
            "env.height=5",
            "train.rollout_len=45",
        ],
        1,
        21,
    );
    c.p.env_offset = 1000;
    check("a shard at env 1000", &c);
}

#[test]
fn greedy_and_sampled_evaluations_equal_the_twins() {
    let cfg = Config::default()
        .with_overrides(&["env.rays=8".into(), "env.max_steps=41".into()])
        .unwrap();
    let params = init_params(&cfg.shader_dims(), cfg.agent.init, 9);
    for greedy in [true, false] {
        let opts = EvalOptions {
            episodes: 45,
            greedy,
            seed: 5,
            traced: 3,
            bank: None,
        };
        let mut twins = CpuEngine::with_lanes(None);
        let want = run_episodes(&cfg, &params, &mut twins, &opts, |_, _| {}).unwrap();
        for (name, mut e) in engines() {
            let got = run_episodes(&cfg, &params, &mut *e, &opts, |_, _| {}).unwrap();
            assert_eq!(got, want, "greedy {greedy}, {name}");
        }
    }
}

/// Whole updates (rollout, GAE, the gradient with samples in lanes, Adam):
/// the same parameters and metrics, bit for bit, on the twins, at every
/// width, and on one thread or two.
#[test]
fn training_updates_equal_the_twins() {
    for sets in [
        &["train.algo=\"ppo\"", "env.rays=8", "env.max_steps=37"][..],
        &["train.algo=\"a2c\"", "env.rays=3", "agent.hidden=[13, 6]"][..],
        &[
            "train.algo=\"ppo\"",
            "env.dynamics=\"turtlebot\"",
            "env.rays=5",
            "train.clip_vloss=true",
        ][..],
    ] {
        let mut all: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        all.extend(
            [
                "train.num_envs=43",
                "train.rollout_len=48",
                "train.minibatches=3",
                "train.updates=3",
            ]
            .map(String::from),
        );
        let cfg = Config::default().with_overrides(&all).unwrap();
        let train = |e: Box<dyn Engine>| {
            let mut t = gridnav::learn::trainer::Trainer::new(cfg.clone(), e).unwrap();
            let metrics: Vec<String> = (0..3)
                .map(|_| {
                    let mut m = t.update().unwrap();
                    m.sps = 0.0;
                    format!("{m:?}")
                })
                .collect();
            (bits(t.params()), metrics)
        };
        let want = train(Box::new(CpuEngine::with_lanes(None)));
        for (name, e) in engines() {
            assert_eq!(train(e), want, "{sets:?}, {name}");
        }
        let one = CpuEngine::with_threads(1).unwrap();
        assert_eq!(train(Box::new(one)), want, "{sets:?}, one thread");
    }
}

/// `env_step` with `obs_after` (each slot the observation after its step,
/// after the auto-reset), over step ranges split in three: observations,
/// transitions, states, maps and stats equal the twins' at every width.
#[test]
fn obs_after_equals_the_twins() {
    use gridnav::engine::bindings::EnvStepBindings;
    use gridnav::engine::consts::ENV_THREADS;
    use gridnav::engine::kernels::bank_words;
    use gridnav::engine::recording::{BufferKind, Recording};
    use gridnav::engine::shaders::step_ranges;
    for dynamics in ["grid", "turtlebot"] {
        let dyn_set = format!("env.dynamics=\"{dynamics}\"");
        let c = case(
            &[
                &dyn_set,
                "env.map=\"rooms\"",
                "env.rays=6",
                "env.max_steps=13",
                "train.rollout_len=31",
            ],
            1,
            45,
        );
        let (n, t) = (c.p.n_envs as usize, c.p.rollout_len as usize);
        let od = c.d.obs_dim() as usize;
        let mut twins = CpuEngine::with_lanes(None);
        let envs = kernels::env_reset(&mut twins, &c.d, &c.p, &c.agents, &c.bank).unwrap();
        let mut rng = TestRng::new(23);
        let actions: Vec<u32> = (0..n * t).map(|_| rng.below(c.d.n_actions)).collect();
        let run = |e: &mut dyn Engine| {
            let mut rec = Recording::default();
            let mut buf = |bytes: usize, kind| e.create_buffer("b", bytes as u64, kind).unwrap();
            let envp = buf(std::mem::size_of::<EnvParams>(), BufferKind::Uniform);
            let agents = buf(std::mem::size_of::<AgentParams>(), BufferKind::Uniform);
            let state = buf(
                n * std::mem::size_of::<gridnav::engine::layout::EnvState>(),
                BufferKind::Storage,
            );
            let maps = buf(envs.maps.len() * 4, BufferKind::Storage);
            let bank = buf(bank_words(&envs.bank).len() * 4, BufferKind::Storage);
            let stats = buf(n * 32, BufferKind::Storage);
            let acts = buf(actions.len() * 4, BufferKind::Storage);
            let obs = buf(t * n * od * 4, BufferKind::Storage);
            let trans = buf(t * n * 24, BufferKind::Storage);
            let ranges: Vec<_> = step_ranges(t as u32, 11)
                .into_iter()
                .map(|mut r| {
                    r.obs_after = 1;
                    (buf(16, BufferKind::Uniform), r)
                })
                .collect();
            rec.upload(envp, &[c.p]);
            rec.upload(agents, &c.agents);
            rec.upload(state, &envs.states);
            rec.upload(maps, &envs.maps);
            rec.upload(bank, bank_words(&envs.bank));
            rec.upload(acts, &actions);
            for (range, r) in ranges {
                rec.upload(range, &[r]);
                rec.dispatch(
                    &c.d,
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
            let ids = [obs, trans, state, maps, stats].map(|b| rec.download(b));
            let mut out = e.run(&rec).unwrap();
            let obs: Vec<f32> = out.take(ids[0], t * n * od).unwrap();
            let trans: Vec<gridnav::engine::layout::Transition> = out.take(ids[1], t * n).unwrap();
            let states: Vec<gridnav::engine::layout::EnvState> = out.take(ids[2], n).unwrap();
            let maps: Vec<u32> = out.take(ids[3], envs.maps.len()).unwrap();
            let stats: Vec<gridnav::engine::layout::EpisodeStats> = out.take(ids[4], n).unwrap();
            (bits(&obs), trans, states, maps, stats)
        };
        let want = run(&mut twins);
        assert!(
            want.1.iter().any(|t| t.flags != 0),
            "{dynamics}: no episode ended"
        );
        for (name, mut e) in engines() {
            assert!(run(&mut *e) == want, "obs_after, {dynamics}, {name}");
        }
    }
}

/// The gradient kernel and its reduce alone, on minibatches whose blocks end
/// inside a register tile (sizes 1, 7, 13, 67, 129, 200) and on networks whose
/// layers are no multiple of the lane width (1-3, 13-6, 24-40) or fill it
/// (8-8, 32-32, 64-64): rows equal the twins' bit for bit at every width and
/// on one thread, for one agent and for three; so do adv_stats' minibatch
/// statistics, whose sample orders the lanes draw W positions at a time.
#[test]
fn gradient_kernel_equals_the_twins_for_odd_blocks() {
    use gridnav::engine::consts::{LOSS_A2C, LOSS_PPO};
    use gridnav::engine::kernels::GradBatch;
    use gridnav::engine::layout::{GradParams, Transition};
    for (h1, h2, k) in [
        (8u32, 8u32, 1u32),
        (1, 3, 1),
        (13, 6, 3),
        (24, 40, 1),
        (32, 32, 1),
        (64, 64, 2),
    ] {
        let cfg = Config::default().check().unwrap();
        let d = ShaderDims {
            h1,
            h2,
            agents: k,
            ..cfg.shader_dims()
        };
        // Each agent's batch of 211 samples is one step of its own 211 envs.
        let (od, batch) = (d.obs_dim() as usize, 211usize);
        let samples = k as usize * batch;
        let mut rng = TestRng::new(5 + h1 as u64);
        let params: Vec<f32> = (0..k * d.agent_params())
            .map(|_| rng.range(-0.5, 0.5))
            .collect();
        let agents: Vec<AgentParams> = (0..k)
            .map(|a| AgentParams {
                ent_coef: 0.01 * (a + 1) as f32,
                ..cfg.agent_params()
            })
            .collect();
        let obs: Vec<f32> = (0..samples * od).map(|_| rng.range(0.0, 1.0)).collect();
        let transitions: Vec<Transition> = (0..samples)
            .map(|_| Transition {
                action: rng.below(4),
                logp: rng.range(-2.5, -0.5),
                value: rng.range(-1.0, 1.0),
                ..Transition::default()
            })
            .collect();
        let adv_ret: Vec<[f32; 2]> = (0..samples)
            .map(|_| [rng.range(-2.0, 2.0), rng.range(-2.0, 2.0)])
            .collect();
        let keys: Vec<u32> = (0..k).map(|_| rng.below(u32::MAX)).collect();
        let b = GradBatch {
            params: &params,
            agents: &agents,
            obs: &obs,
            transitions: &transitions,
            adv_ret: &adv_ret,
            shuffle_keys: &keys,
        };
        let norm: Vec<[f32; 2]> = (0..k).map(|_| [0.1, 1.3]).collect();
        for (loss, mb_size) in [
            (LOSS_PPO, 1u32),
            (LOSS_A2C, 7),
            (LOSS_PPO, 13),
            (LOSS_PPO, 67),
            (LOSS_A2C, 129),
            (LOSS_PPO, 200),
        ] {
            let g = GradParams {
                agents: k,
                mb_start: 11,
                mb_size,
                mb_index: 0,
                n_blocks: mb_size.div_ceil(d.grad_block()),
                loss,
                norm_adv: 1,
                clip_vloss: (loss == LOSS_PPO) as u32,
                inv_mb: 1.0 / mb_size as f32,
                batch: batch as u32,
                minibatches: 1,
                n_envs: samples as u32,
                envs_per_agent: batch as u32,
                _pad0: 0,
                _pad1: 0,
            };
            let what = format!("hidden {h1}-{h2}, {k} agents, mb {mb_size}");
            let want = kernels::grad(&mut CpuEngine::with_lanes(None), &d, &g, &b, &norm).unwrap();
            assert!(want.iter().any(|x| *x != 0.0), "{what}: a zero gradient");
            let mut all = engines();
            all.push((
                "one thread".into(),
                Box::new(CpuEngine::with_threads(1).unwrap()),
            ));
            // adv_stats over every whole minibatch of this size in the batch.
            let ga = GradParams {
                minibatches: batch as u32 / mb_size,
                ..g
            };
            let flat = |v: Vec<[f32; 2]>| v.into_iter().flatten().collect::<Vec<f32>>();
            let want_norm = flat(
                kernels::adv_stats(&mut CpuEngine::with_lanes(None), &d, &ga, &keys, &adv_ret)
                    .unwrap(),
            );
            for (name, mut e) in all {
                let got = kernels::grad(&mut *e, &d, &g, &b, &norm).unwrap();
                assert_eq!(bits(&got), bits(&want), "{what}, {name}");
                let got = flat(kernels::adv_stats(&mut *e, &d, &ga, &keys, &adv_ret).unwrap());
                assert_eq!(bits(&got), bits(&want_norm), "{what}, adv_stats, {name}");
            }
        }
    }
}
