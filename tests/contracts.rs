//! Every public entry point handed sizes that do not fit returns an error, on
//! the CPU engine and on the GPU (lavapipe in CI): trainer constructors and
//! checkpoints, the `kernels` API, the evaluator, the benchmark, and
//! `Engine::run` on hand-built recordings. One engine serves any network size.

mod common;
use common::*;
use gridnav::bench::{measure, measure_population, BenchOptions};
use gridnav::config::Checked;
use gridnav::engine::consts::{LOSS_A2C, LOSS_PPO};
use gridnav::engine::kernels::{self, GradBatch};
use gridnav::engine::layout::*;
use gridnav::engine::recording::{BufferId, BufferKind, Engine, Recording, Step};
use gridnav::engine::shaders::{Kernel, ShaderDims};
use gridnav::env::evaluate::{run_episodes, EvalOptions};
use gridnav::learn::model::init_params;
use gridnav::learn::trainer::Trainer;

fn small(extra: &[&str]) -> Checked {
    config_with(
        &[
            "env.width=8",
            "env.height=8",
            "env.rays=2",
            "env.max_steps=20",
            "train.num_envs=64",
            "train.rollout_len=8",
            "train.minibatches=2",
            "train.epochs=1",
            "train.updates=4",
        ],
        extra,
    )
}

/// Runs `f` on a fresh CPU engine and a fresh GPU engine.
fn on_both(f: impl Fn(Box<dyn Engine>, &str)) {
    f(cpu(), "cpu");
    f(gpu(), "gpu");
}

#[track_caller]
fn err_of<T, E: std::fmt::Display>(r: Result<T, E>, what: &str) -> String {
    match r {
        Ok(_) => panic!("{what}: expected an error"),
        Err(e) => format!("{e:#}"),
    }
}

#[track_caller]
fn must_fail<T, E: std::fmt::Display>(r: Result<T, E>, what: &str, needle: &str) {
    match r {
        Ok(_) => panic!("{what}: expected an error"),
        Err(e) => {
            let msg = format!("{e:#}");
            assert!(
                msg.contains(needle),
                "{what}: the error should say '{needle}': {msg}"
            );
        }
    }
}

#[test]
fn one_engine_trains_networks_of_different_sizes() {
    on_both(|engine, name| {
        // Once a panic in the CPU twins: an engine made for the default
        // network, given another.
        let mut t = Trainer::new(small(&["agent.hidden=[16, 16]"]), engine).unwrap();
        let m = t.update().unwrap();
        assert!(m.actor_loss.is_finite(), "{name}");
        let engine = t.into_engine();
        let mut t = Trainer::new(small(&["agent.hidden=[3, 5]", "env.rays=0"]), engine).unwrap();
        let want = t.config().shader_dims().agent_params() as usize;
        assert_eq!(t.agent_params(0).unwrap().len(), want, "{name}");
        t.update().unwrap();
        let engine = t.into_engine();
        let mut t = Trainer::new(small(&["population.agents=2"]), engine).unwrap();
        t.update().unwrap();
    });
}

#[test]
fn trainers_refuse_checkpoints_of_other_sizes() {
    on_both(|engine, name| {
        let cfg = small(&[]);
        let mut t = Trainer::new(cfg.clone(), engine).unwrap();
        t.update().unwrap();
        let ck = t.checkpoint().unwrap();
        let mut engine = t.into_engine();

        // The checkpoint's config says [16, 16], its parameters are [8, 8]'s.
        let mut other = ck.clone();
        other.config = small(&["agent.hidden=[16, 16]"]);
        let e = err_of(Trainer::from_checkpoint(&other, engine), name);
        assert!(e.contains("parameters"), "{name}: {e}");

        // A population config of other sizes than its agents' checkpoints.
        engine = if name == "cpu" { cpu() } else { gpu() };
        let e = err_of(
            Trainer::from_checkpoints(
                small(&["agent.hidden=[16, 16]"]),
                std::slice::from_ref(&ck),
                engine,
            ),
            name,
        );
        assert!(e.contains("does not belong"), "{name}: {e}");

        for (what, tamper) in [
            (
                "parameters",
                (|c| {
                    c.params.pop();
                }) as fn(&mut gridnav::learn::checkpoint::Checkpoint),
            ),
            ("Adam first moments", |c| c.adam.m.push(0.0)),
            ("Adam second moments", |c| c.adam.v.clear()),
            ("env states", |c| {
                c.env_state.pop();
            }),
            ("map words", |c| c.maps.extend([0, 0])),
        ] {
            let mut bad = ck.clone();
            tamper(&mut bad);
            let engine = if name == "cpu" { cpu() } else { gpu() };
            must_fail(Trainer::from_checkpoint(&bad, engine), name, what);
        }
    });
}

#[test]
fn trainers_refuse_map_banks_that_do_not_fit() {
    on_both(|engine, name| {
        // Not whole 8x8 maps (8 words each), and maps for a random-map run.
        must_fail(
            Trainer::with_map_bank(small(&[]), engine, vec![0; 5]),
            name,
            "map bank",
        );
        let engine = if name == "cpu" { cpu() } else { gpu() };
        must_fail(
            Trainer::with_map_bank(small(&[]), engine, vec![0; 8]),
            name,
            "map bank",
        );
    });
}

/// A small env setup for the kernels API.
struct Setup {
    d: ShaderDims,
    p: EnvParams,
    agents: Vec<AgentParams>,
    params: Vec<f32>,
}

fn setup(n: u32) -> Setup {
    let cfg = small(&[&format!("train.num_envs={n}")]);
    let d = cfg.shader_dims();
    let mut p = cfg.env_params(n, n);
    p.rollout_len = 8;
    Setup {
        params: init_params(&d, cfg.agent.init, 1),
        agents: vec![cfg.agent_params()],
        d,
        p,
    }
}

#[test]
fn the_kernels_api_refuses_slices_that_do_not_fit() {
    on_both(|mut engine, name| {
        let e = &mut *engine;
        let s = setup(64);
        let (d, p) = (&s.d, &s.p);
        must_fail(
            kernels::env_reset(e, d, p, &[s.agents[0]; 2], &[]),
            name,
            "agents",
        );
        must_fail(
            kernels::env_reset(e, d, p, &s.agents, &[0; 3]),
            name,
            "map bank",
        );
        let bad_dims = ShaderDims { rays: 17, ..*d };
        must_fail(
            kernels::env_reset(e, &bad_dims, p, &s.agents, &[]),
            name,
            "rays",
        );
        let envs = kernels::env_reset(e, d, p, &s.agents, &[]).unwrap();
        let mut short = envs.clone();
        short.states.pop();
        must_fail(
            kernels::rollout(e, d, p, &s.agents, &s.params, &short),
            name,
            "env states",
        );
        must_fail(
            kernels::rollout(e, d, p, &s.agents, &s.params[1..], &envs),
            name,
            "parameters",
        );
        // Sized for the default network, given [16, 16]'s sizes.
        let d16 = small(&["agent.hidden=[16, 16]"]).shader_dims();
        must_fail(
            kernels::rollout(e, &d16, p, &s.agents, &s.params, &envs),
            name,
            "parameters",
        );
        must_fail(
            kernels::env_step(e, d, p, &s.agents, &envs, &vec![0; 64 * 8 - 1]),
            name,
            "actions",
        );
        let r = kernels::rollout(e, d, p, &s.agents, &s.params, &envs).unwrap();

        let gp = GaeParams {
            n_envs: 64,
            envs_per_agent: 64,
            rollout_len: 8,
            bootstrap_truncation: 1,
        };
        must_fail(
            kernels::gae(
                e,
                d,
                false,
                &gp,
                &s.agents,
                &r.transitions[1..],
                &r.last_value,
            ),
            name,
            "transitions",
        );
        must_fail(
            kernels::gae(
                e,
                d,
                true,
                &gp,
                &s.agents,
                &r.transitions,
                &r.last_value[1..],
            ),
            name,
            "last values",
        );
        let d2 = ShaderDims { agents: 2, ..*d };
        must_fail(
            kernels::gae(e, &d2, true, &gp, &s.agents, &r.transitions, &r.last_value),
            name,
            "agents",
        );
        let adv_ret =
            kernels::gae(e, d, false, &gp, &s.agents, &r.transitions, &r.last_value).unwrap();

        // The batch is the rollout's 8 steps of 64 envs.
        let batch = 512u32;
        let keys = [7u32];
        let gradp = GradParams {
            agents: 1,
            mb_start: 0,
            mb_size: 256,
            mb_index: 1,
            n_blocks: 256u32.div_ceil(d.grad_block()),
            loss: LOSS_PPO,
            norm_adv: 1,
            clip_vloss: 1,
            inv_mb: 1.0 / 256.0,
            batch,
            minibatches: 2,
            n_envs: 64,
            envs_per_agent: 64,
            _pad0: 0,
            _pad1: 0,
        };
        must_fail(
            kernels::adv_stats(e, d, &gradp, &[], &adv_ret),
            name,
            "1 agents' keys",
        );
        must_fail(
            kernels::adv_stats(
                e,
                d,
                &GradParams {
                    minibatches: 3,
                    ..gradp
                },
                &keys,
                &adv_ret,
            ),
            name,
            "positions up to 768 of orders of 512",
        );
        // Samples laid out among 65 envs reach past the 64 envs' buffers.
        let wide = GradParams {
            n_envs: 65,
            ..gradp
        };
        must_fail(
            kernels::adv_stats(e, d, &wide, &keys, &adv_ret),
            name,
            "samples among 65 envs",
        );
        must_fail(
            kernels::adv_stats(
                e,
                d,
                &GradParams {
                    envs_per_agent: 0,
                    ..gradp
                },
                &keys,
                &adv_ret,
            ),
            name,
            "agents of 0 envs each",
        );
        let norm = kernels::adv_stats(e, d, &gradp, &keys, &adv_ret).unwrap();
        let good = GradBatch {
            params: &s.params,
            agents: &s.agents,
            obs: &r.obs,
            transitions: &r.transitions,
            adv_ret: &adv_ret,
            shuffle_keys: &keys,
        };
        kernels::grad(e, d, &gradp, &good, &norm).unwrap();
        must_fail(
            kernels::grad(
                e,
                d,
                &gradp,
                &GradBatch {
                    obs: &r.obs[1..],
                    ..good
                },
                &norm,
            ),
            name,
            "observation",
        );
        let mut wild = r.transitions.clone();
        wild[3].action = 9;
        must_fail(
            kernels::grad(
                e,
                d,
                &gradp,
                &GradBatch {
                    transitions: &wild,
                    ..good
                },
                &norm,
            ),
            name,
            "action 9",
        );
        must_fail(
            kernels::grad(
                e,
                d,
                &gradp,
                &GradBatch {
                    shuffle_keys: &[1, 2],
                    ..good
                },
                &norm,
            ),
            name,
            "2 order keys for 1 agents",
        );
        must_fail(
            kernels::grad(e, d, &wide, &good, &norm),
            name,
            "samples among 65 envs",
        );
        must_fail(
            kernels::grad(
                e,
                d,
                &GradParams {
                    mb_start: 257,
                    ..gradp
                },
                &good,
                &norm,
            ),
            name,
            "positions up to 513",
        );
        must_fail(
            kernels::grad(e, d, &gradp, &good, &norm[..1]),
            name,
            "advantage statistics",
        );
        must_fail(
            kernels::grad(
                e,
                d,
                &GradParams {
                    n_blocks: 1,
                    ..gradp
                },
                &good,
                &norm,
            ),
            name,
            "in 1 blocks (it takes",
        );
    });
}

#[test]
fn the_evaluator_refuses_parameters_and_maps_that_do_not_fit() {
    on_both(|mut engine, name| {
        let cfg = small(&[]);
        let params = init_params(&cfg.shader_dims(), cfg.agent.init, 1);
        let opts = EvalOptions {
            episodes: 3,
            greedy: false,
            seed: 1,
            traced: 0,
            bank: None,
        };
        let other = small(&["agent.hidden=[16, 16]"]);
        must_fail(
            run_episodes(&other, &params, &mut *engine, &opts, |_, _| {}),
            name,
            "parameters",
        );
        let bad_bank = EvalOptions {
            bank: Some(vec![0; 3]),
            ..opts.clone()
        };
        must_fail(
            run_episodes(&cfg, &params, &mut *engine, &bad_bank, |_, _| {}),
            name,
            "map bank",
        );
        // The engine is still good after the refusals, for another size too.
        let (eps, _) = run_episodes(&cfg, &params, &mut *engine, &opts, |_, _| {}).unwrap();
        assert_eq!(eps.len(), 3, "{name}");
        let p16 = init_params(&other.shader_dims(), other.agent.init, 1);
        run_episodes(&other, &p16, &mut *engine, &opts, |_, _| {}).unwrap();
    });
}

#[test]
fn the_benchmark_runs_on_one_engine_and_refuses_bad_sizes() {
    on_both(|engine, name| {
        let o = BenchOptions {
            cfg: small(&[]),
            reps: 1,
            warmup: 0,
            max_train_envs: 64,
        };
        let (point, engine) = measure(engine, &o, 64).unwrap();
        assert!(point.ppo_sps.is_some(), "{name}");
        let (pop, engine) = measure_population(engine, &o, 2, 32).unwrap();
        assert!(pop.ppo_sps.is_some(), "{name}");
        // No envs is no config at all.
        must_fail(measure(engine, &o, 0), name, "num_envs");
    });
}

/// Buffers of a valid rollout of `n` envs over `t` steps.
struct RolloutBufs {
    ids: [BufferId; 11],
}

fn rollout_bufs(e: &mut dyn Engine, s: &Setup, n: u32, t: u32) -> (RolloutBufs, Recording) {
    let d = &s.d;
    let mut rec = Recording::default();
    let mut make =
        |label: &str, bytes: usize, kind| e.create_buffer(label, bytes as u64, kind).unwrap();
    use BufferKind::*;
    let (nu, tu) = (n as usize, t as usize);
    let ids = [
        make("envp", std::mem::size_of::<EnvParams>(), Uniform),
        make("params", s.params.len() * 4, Storage),
        make("env_state", nu * std::mem::size_of::<EnvState>(), Storage),
        make("maps", nu * 2 * d.map_words() as usize * 4, Storage),
        make(
            "ep_stats",
            nu * std::mem::size_of::<EpisodeStats>(),
            Storage,
        ),
        make("obs", tu * nu * d.obs_dim() as usize * 4, Storage),
        make(
            "transitions",
            tu * nu * std::mem::size_of::<Transition>(),
            Storage,
        ),
        make("last_value", nu * 4, Storage),
        make("range", std::mem::size_of::<StepRange>(), Uniform),
        make("map_bank", 4, Storage),
        make("agents", std::mem::size_of::<AgentParams>(), Uniform),
    ];
    let mut p = s.p;
    p.n_envs = n;
    p.envs_per_agent = n;
    p.rollout_len = t;
    rec.upload(ids[0], &[p]);
    rec.upload(ids[1], &s.params);
    rec.upload(
        ids[8],
        &[StepRange {
            t_begin: 0,
            t_end: t,
            greedy: 0,
            obs_after: 0,
        }],
    );
    rec.upload(ids[10], &s.agents);
    rec.steps.push(Step::Dispatch {
        kernel: Kernel::EnvReset,
        dims: *d,
        workgroups: n.div_ceil(64),
        bindings: vec![ids[0], ids[2], ids[3], ids[9], ids[10]],
    });
    (RolloutBufs { ids }, rec)
}

fn dispatch(kernel: Kernel, d: &ShaderDims, workgroups: u32, bindings: &[BufferId]) -> Step {
    Step::Dispatch {
        kernel,
        dims: *d,
        workgroups,
        bindings: bindings.to_vec(),
    }
}

#[test]
fn engines_refuse_recordings_that_break_a_kernels_contract() {
    on_both(|mut engine, name| {
        let e = &mut *engine;
        let s = setup(70);
        let d = s.d;
        let (b, start) = rollout_bufs(e, &s, 70, 8);
        let ids = b.ids;
        // The valid recording runs.
        let mut ok = Recording::default();
        ok.steps.extend(start.steps.iter().cloned());
        ok.steps.push(dispatch(Kernel::Rollout, &d, 2, &ids));
        let stats_id = ok.download(ids[4]);
        let stats: Vec<EpisodeStats> = e.run(&ok).unwrap().take(stats_id, 70).unwrap();
        assert!(stats.iter().all(|s| s.steps == 8), "{name}");

        let with = |step: Step| {
            let mut rec = Recording::default();
            rec.steps.push(step);
            rec
        };
        // Too few workgroups: 64 invocations for 70 envs.
        let r = e.run(&with(dispatch(Kernel::Rollout, &d, 1, &ids)));
        must_fail(r, name, "do not cover");
        // One binding short, and one too many.
        let r = e.run(&with(dispatch(Kernel::Rollout, &d, 2, &ids[..10])));
        must_fail(r, name, "10 buffers bound");
        let mut more = ids.to_vec();
        more.push(e.create_buffer("spare", 16, BufferKind::Storage).unwrap());
        let r = e.run(&with(dispatch(Kernel::Rollout, &d, 2, &more)));
        must_fail(r, name, "12 buffers bound");
        // A uniform where the kernel binds storage.
        let mut swapped = ids;
        swapped.swap(2, 8);
        let r = e.run(&with(dispatch(Kernel::Rollout, &d, 2, &swapped)));
        must_fail(r, name, "Uniform buffer");
        // One buffer bound twice.
        let mut twice = ids;
        twice[5] = twice[6];
        let r = e.run(&with(dispatch(Kernel::Rollout, &d, 2, &twice)));
        must_fail(r, name, "twice");
        // Kernels built for more rays than the buffers were sized for.
        let wide = ShaderDims { rays: 6, ..d };
        let r = e.run(&with(dispatch(Kernel::Rollout, &wide, 2, &ids)));
        must_fail(r, name, "obs_buf");
        // ...and for a bigger network than the parameters hold.
        let big = ShaderDims { h1: d.h1 + 8, ..d };
        let r = e.run(&with(dispatch(Kernel::Rollout, &big, 2, &ids)));
        must_fail(r, name, "params");
        // Sizes no kernel can be built for.
        let none = ShaderDims { h1: 0, ..d };
        let r = e.run(&with(dispatch(Kernel::Rollout, &none, 2, &ids)));
        must_fail(r, name, "h1");

        // A step range past the observation buffer's 8 steps.
        let mut rec = Recording::default();
        rec.upload(
            ids[8],
            &[StepRange {
                t_begin: 0,
                t_end: 9,
                greedy: 0,
                obs_after: 0,
            }],
        );
        rec.steps.push(dispatch(Kernel::Rollout, &d, 2, &ids));
        must_fail(e.run(&rec), name, "obs_buf");
        // The refused recording ran nothing, its upload included: the
        // range still says 8 steps and the rollout runs.
        let mut again = Recording::default();
        again.steps.push(dispatch(Kernel::Rollout, &d, 2, &ids));
        e.run(&again).unwrap();

        // More envs than the buffers hold, and blocks naming absent agents.
        for (n_envs, epa, needle) in [
            (71, 71, "env_state"),
            (70, 0, "envs_per_agent is 0"),
            (70, 35, "2 agents"),
        ] {
            let mut p = s.p;
            p.n_envs = n_envs;
            p.envs_per_agent = epa;
            let mut rec = Recording::default();
            rec.upload(ids[0], &[p]);
            rec.steps.push(dispatch(Kernel::Rollout, &d, 2, &ids));
            let msg = err_of(e.run(&rec), name);
            assert!(msg.contains(needle), "{name}: '{needle}' in {msg}");
        }

        // An upload larger than its buffer, a released buffer.
        let mut rec = Recording::default();
        rec.upload(ids[7], &[0f32; 71]);
        must_fail(e.run(&rec), name, "upload");
        let gone = e.create_buffer("gone", 64, BufferKind::Storage).unwrap();
        e.release(gone);
        let mut rec = Recording::default();
        rec.download(gone);
        must_fail(e.run(&rec), name, "released");
        let mut dead = ids;
        dead[7] = gone;
        let r = e.run(&with(dispatch(Kernel::Rollout, &d, 2, &dead)));
        must_fail(r, name, "released");

        // GAE: the scan needs a workgroup per env.
        let gaep = e.create_buffer("gaep", 16, BufferKind::Uniform).unwrap();
        let adv_ret = e
            .create_buffer("adv_ret", 8 * 70 * 8, BufferKind::Storage)
            .unwrap();
        let mut rec = Recording::default();
        rec.upload(
            gaep,
            &[GaeParams {
                n_envs: 70,
                rollout_len: 8,
                envs_per_agent: 70,
                bootstrap_truncation: 1,
            }],
        );
        let gae = [gaep, ids[6], ids[7], adv_ret, ids[10]];
        rec.steps.push(dispatch(Kernel::GaeScan, &d, 69, &gae));
        must_fail(e.run(&rec), name, "do not cover");
        rec.steps.pop();
        rec.steps.push(dispatch(Kernel::GaeScan, &d, 70, &gae));
        e.run(&rec).unwrap();
        // GAE over more steps than the transitions hold.
        let mut rec = Recording::default();
        rec.upload(
            gaep,
            &[GaeParams {
                n_envs: 70,
                rollout_len: 9,
                envs_per_agent: 70,
                bootstrap_truncation: 1,
            }],
        );
        rec.steps.push(dispatch(Kernel::GaeLoop, &d, 2, &gae));
        must_fail(e.run(&rec), name, "transitions");

        // The gradient: minibatches laid out past the samples are refused,
        // whatever the uniform's bytes say.
        let row = d.grad_row();
        let gradp = e
            .create_buffer(
                "gradp",
                std::mem::size_of::<GradParams>() as u64,
                BufferKind::Uniform,
            )
            .unwrap();
        let keys = e
            .create_buffer("shuffle_keys", 4, BufferKind::Storage)
            .unwrap();
        let norm = e
            .create_buffer("adv_norm", 16, BufferKind::Storage)
            .unwrap();
        let nb = 560u32.div_ceil(d.grad_block());
        let partials = e
            .create_buffer(
                "partials",
                (nb as usize * row * 4) as u64,
                BufferKind::Storage,
            )
            .unwrap();
        let grad_out = e
            .create_buffer("grad", (row * 4) as u64, BufferKind::Storage)
            .unwrap();
        let gp = GradParams {
            agents: 1,
            mb_start: 0,
            mb_size: 560,
            mb_index: 0,
            n_blocks: nb,
            loss: LOSS_A2C,
            norm_adv: 0,
            clip_vloss: 0,
            inv_mb: 1.0 / 560.0,
            batch: 560,
            minibatches: 1,
            n_envs: 70,
            envs_per_agent: 70,
            _pad0: 0,
            _pad1: 0,
        };
        let grad = [
            gradp, ids[1], ids[5], ids[6], adv_ret, keys, norm, partials, ids[10],
        ];
        let mut rec = Recording::default();
        rec.upload(gradp, &[gp]);
        rec.upload(keys, &[3u32]);
        rec.steps.push(dispatch(Kernel::Grad, &d, nb, &grad));
        rec.steps.push(dispatch(
            Kernel::GradReduce,
            &d,
            row as u32,
            &[gradp, partials, grad_out],
        ));
        e.run(&rec).unwrap();
        let mut rec = Recording::default();
        rec.upload(gradp, &[GradParams { n_envs: 71, ..gp }]);
        rec.steps.push(dispatch(Kernel::Grad, &d, nb, &grad));
        must_fail(e.run(&rec), name, "samples among 71 envs");
        // (that upload was refused with its recording: the uniform is still good)
        e.run(&with(dispatch(Kernel::Grad, &d, nb, &grad))).unwrap();
        let mut rec = Recording::default();
        rec.upload(gradp, &[GradParams { mb_start: 1, ..gp }]);
        rec.steps.push(dispatch(Kernel::Grad, &d, nb, &grad));
        must_fail(e.run(&rec), name, "positions up to 561 of orders of 560");
        // Too few workgroups for the final reduce.
        let r = e.run(&with(dispatch(
            Kernel::GradReduce,
            &d,
            row as u32 - 1,
            &[gradp, partials, grad_out],
        )));
        must_fail(r, name, "do not cover");
    });
}

/// The CPU twins' own entry point checks too.
#[test]
fn the_cpu_dispatch_checks_its_workgroups() {
    let s = setup(70);
    let p = EnvParams {
        n_envs: 70,
        envs_per_agent: 70,
        ..s.p
    };
    let mut envp: Vec<u32> = bytemuck::cast_slice(&[p]).to_vec();
    let mut state = vec![0u32; 70 * std::mem::size_of::<EnvState>() / 4];
    let mut maps = vec![0u32; 70 * 2 * s.d.map_words() as usize];
    let mut bank = vec![0u32; 4];
    let mut agents: Vec<u32> = bytemuck::cast_slice(&s.agents).to_vec();
    let mut b: Vec<&mut [u32]> = vec![&mut envp, &mut state, &mut maps, &mut bank, &mut agents];
    let e = gridnav::cpu::dispatch(Kernel::EnvReset, &s.d, 1, &mut b).unwrap_err();
    assert!(format!("{e:#}").contains("do not cover"), "{e:#}");
    gridnav::cpu::dispatch(Kernel::EnvReset, &s.d, 2, &mut b).unwrap();
    let e = gridnav::cpu::dispatch(Kernel::EnvReset, &s.d, 2, &mut b[..4]).unwrap_err();
    assert!(format!("{e:#}").contains("4 buffers bound"), "{e:#}");
}

/// The recurrent kernels' contracts, on both engines: each buffer a value
/// short is refused by its binding's name, and so are too few workgroups, a
/// range that runs backwards or past the buffers' steps, and one longer than
/// an invocation's loop budget.
#[test]
fn gru_dispatches_refuse_buffers_that_do_not_fit() {
    on_both(|mut engine, name| {
        let e = &mut *engine;
        let d = dims::network(3, 5, 3);
        let (n, t) = (70u32, 6usize);
        let (od, h2, na) = (d.obs_dim() as usize, d.h2 as usize, d.n_actions as usize);
        let (nu, np) = (n as usize, d.gru_params() as usize);
        use BufferKind::*;
        let floats = |what: &str, count: usize| (what.to_string(), count * 4, Storage);
        let common = [
            (
                "grup".to_string(),
                std::mem::size_of::<GruParams>(),
                Uniform,
            ),
            floats("params", np),
            floats("h0", nu * h2),
            floats("obs", t * nu * od),
            floats("starts", t * nu),
        ];
        let forward: Vec<_> = common
            .iter()
            .cloned()
            .chain([floats("outputs", t * nu * na), floats("hs", t * nu * h2)])
            .collect();
        let backward: Vec<_> = common
            .iter()
            .cloned()
            .chain([
                floats("hs", t * nu * h2),
                floats("d_outputs", t * nu * na),
                floats("dh", nu * h2),
                floats("grad", nu * np),
            ])
            .collect();
        for (kernel, table) in [
            (Kernel::GruForward, forward),
            (Kernel::GruBackward, backward),
        ] {
            let mut make = |label: &str, bytes: usize, kind| {
                e.create_buffer(label, bytes as u64, kind).unwrap()
            };
            let ids: Vec<BufferId> = table.iter().map(|(l, b, k)| make(l, *b, *k)).collect();
            let range = |t_begin, t_end| GruParams {
                n_envs: n,
                t_begin,
                t_end,
                _pad0: 0,
            };
            let with = |p: GruParams, workgroups: u32, ids: &[BufferId]| {
                let mut rec = Recording::default();
                rec.upload(ids[0], &[p]);
                rec.steps.push(dispatch(kernel, &d, workgroups, ids));
                rec
            };
            let what = format!("{name} {}", kernel.name());
            e.run(&with(range(0, t as u32), 2, &ids))
                .unwrap_or_else(|err| panic!("{what}: {err:#}"));
            e.run(&with(range(2, 4), 2, &ids)).unwrap();
            for (i, (label, bytes, kind)) in table.iter().enumerate().skip(1) {
                let mut short = ids.clone();
                short[i] = e.create_buffer(label, *bytes as u64 - 4, *kind).unwrap();
                let r = e.run(&with(range(0, t as u32), 2, &short));
                must_fail(r, &what, &format!("binding {i} ({label})"));
            }
            must_fail(e.run(&with(range(0, 6), 1, &ids)), &what, "do not cover");
            must_fail(e.run(&with(range(4, 2), 2, &ids)), &what, "backwards");
            must_fail(e.run(&with(range(0, 7), 2, &ids)), &what, "binding 3 (obs)");
            let budget = match kernel {
                Kernel::GruForward => d.gru_forward_chunk(),
                _ => d.gru_backward_chunk(),
            };
            must_fail(
                e.run(&with(range(0, budget + 1), 2, &ids)),
                &what,
                "loop iterations",
            );
        }
    });
}
