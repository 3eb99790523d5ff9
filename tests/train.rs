//! Whole updates: GPU against the CPU backend, bit-identical reruns, odd
//! sizes, and learning on both backends.

mod common;
use common::*;
use gridnav::config::Checked;
use gridnav::engine::recording::Engine;
use gridnav::learn::trainer::Trainer;

fn small(sets: &[&str]) -> Checked {
    config_with(
        &[
            "env.width=8",
            "env.height=8",
            "env.map=\"open\"",
            "env.rays=4",
            "train.num_envs=67",
            "train.rollout_len=33",
            "train.minibatches=3",
            "train.updates=20",
        ],
        sets,
    )
}

fn trainer(cfg: &Checked, on_gpu: bool) -> Trainer {
    Trainer::new(cfg.clone(), if on_gpu { gpu() } else { cpu() }).unwrap()
}

/// One engine per backend, handed from run to run (`Trainer::into_engine`
/// releases each run's buffers): on lavapipe a fresh engine recompiles every
/// pipeline, which costs more than the small runs these tests make, and
/// configs of the same sizes share the compiled ones.
struct Engines([Option<Box<dyn Engine>>; 2]);

impl Engines {
    fn new() -> Self {
        Engines([Some(cpu()), Some(gpu())])
    }
    fn trainer(&mut self, cfg: &Checked, on_gpu: bool) -> Trainer {
        let engine = self.0[on_gpu as usize].take().expect("engine handed back");
        Trainer::new(cfg.clone(), engine).unwrap()
    }
    fn give_back(&mut self, t: Trainer, on_gpu: bool) {
        self.0[on_gpu as usize] = Some(t.into_engine());
    }
}

#[test]
fn gpu_update_matches_cpu_backend() {
    let mut engines = Engines::new();
    for (algo, dynamics) in [("ppo", "grid"), ("a2c", "grid"), ("ppo", "turtlebot")] {
        let cfg = small(&[
            &format!("train.algo=\"{algo}\""),
            "env.map=\"random\"",
            &format!("env.dynamics=\"{dynamics}\""),
        ]);
        let (mut g, mut c) = (engines.trainer(&cfg, true), trainer(&cfg, false));
        assert_close("initial parameters", g.params(), c.params(), 0.0);
        let (mg, mc) = (g.update().unwrap(), c.update().unwrap());
        assert_close(
            &format!("{algo} parameters after one update"),
            g.params(),
            c.params(),
            1e-4,
        );
        assert!(
            close(mg.actor_loss as f32, mc.actor_loss as f32, 1e-4)
                && close(mg.critic_loss as f32, mc.critic_loss as f32, 1e-4)
        );
        assert_eq!(mg.episodes, mc.episodes);
        // The update moved the parameters.
        let moved: f32 = g
            .params()
            .iter()
            .zip(trainer(&cfg, false).params())
            .map(|(a, b)| (a - b).abs())
            .sum();
        assert!(moved > 1e-3, "{algo}: parameters did not move");
        engines.give_back(g, true);
    }
}

#[test]
fn one_seed_gives_bit_identical_runs() {
    let mut engines = Engines::new();
    for on_gpu in [false, true] {
        let cfg = small(&["env.map=\"random\"", "env.max_steps=40"]);
        // The second run takes the engine the first gave back: whatever the
        // first left on it must not reach the second.
        let mut run = || {
            let mut t = engines.trainer(&cfg, on_gpu);
            let metrics: Vec<_> = (0..3)
                .map(|_| {
                    let mut m = t.update().unwrap();
                    m.sps = 0.0;
                    m
                })
                .collect();
            let params = t.params().to_vec();
            engines.give_back(t, on_gpu);
            (metrics, params)
        };
        let (a, b) = (run(), run());
        assert_eq!(a.0, b.0, "metrics differ (gpu = {on_gpu})");
        assert_eq!(
            a.1.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            b.1.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            "parameters differ"
        );
        assert!(a.0.iter().any(|m| m.episodes > 0));
    }
}

#[test]
fn odd_sizes_train_on_both_backends() {
    // One GPU engine: the three configs have the same kernel sizes, so it
    // compiles them once.
    let mut engines = Engines::new();
    for sets in [
        &[
            "train.num_envs=1",
            "train.rollout_len=1",
            "train.minibatches=1",
        ][..],
        &[
            "train.num_envs=1",
            "train.rollout_len=300",
            "train.gae=\"scan\"",
        ][..],
        &[
            "train.num_envs=65",
            "train.rollout_len=1",
            "train.minibatches=5",
        ][..],
    ] {
        let cfg = small(sets);
        let (mut g, mut c) = (engines.trainer(&cfg, true), trainer(&cfg, false));
        for _ in 0..2 {
            let (mg, mc) = (g.update().unwrap(), c.update().unwrap());
            assert_eq!(mg.env_steps, mc.env_steps);
            assert!(mg.actor_loss.is_finite() && mg.critic_loss.is_finite());
        }
        assert_close(&format!("{sets:?}"), g.params(), c.params(), 1e-4);
        engines.give_back(g, true);
    }
}

/// Updates of the learning tests: the fewest that give two windows of three
/// returns apart. The first episodes end in update 4 (the envs start spread
/// over 200-step episodes), so the early mean is updates 4-6 and the late
/// one 7-9. On seed 1 grid dynamics go from 74 to 233 (CPU backend; 74 to
/// 229 on lavapipe) and turtlebot from 52 to 132: far past the 20 the
/// assertion asks for. The 40 updates these tests trained before reached
/// about 515 and 205 and proved nothing more, at 1.7 s an update on lavapipe.
const LEARN_UPDATES: u32 = 9;

fn learns(on_gpu: bool, dynamics: &str) {
    // The small config: N = 256, T = 64, 8x8 open map (8-8 networks, config_with's).
    let cfg = config_with(
        &[
            "env.width=8",
            "env.height=8",
            "env.map=\"open\"",
            "env.max_steps=200",
            "train.num_envs=256",
            "train.rollout_len=64",
        ],
        &[
            &format!("env.dynamics=\"{dynamics}\""),
            &format!("train.updates={LEARN_UPDATES}"),
        ],
    );
    let mut t = trainer(&cfg, on_gpu);
    let returns: Vec<f64> = (0..LEARN_UPDATES)
        .filter_map(|_| t.update().unwrap().mean_return)
        .collect();
    assert!(returns.len() >= 6, "{returns:?}");
    let early = returns[..3].iter().sum::<f64>() / 3.0;
    let late = returns[returns.len() - 3..].iter().sum::<f64>() / 3.0;
    assert!(
        late > early + 20.0,
        "gpu = {on_gpu}, {dynamics}: mean return went from {early:.1} to {late:.1} in {LEARN_UPDATES} updates"
    );
}

#[test]
fn learning_raises_return_on_cpu_backend() {
    learns(false, "grid");
}

#[test]
fn turtlebot_learning_raises_return_on_cpu_backend() {
    learns(false, "turtlebot");
}

#[test]
fn learning_raises_return_on_gpu() {
    learns(true, "grid");
}

#[test]
fn a_run_restored_from_checkpoint_bytes_continues_bit_for_bit() {
    use gridnav::learn::checkpoint::Checkpoint;
    for on_gpu in [false, true] {
        let cfg = small(&["env.map=\"random\"", "train.updates=6"]);
        let mut whole = trainer(&cfg, on_gpu);
        let mut first = trainer(&cfg, on_gpu);
        for _ in 0..3 {
            whole.update().unwrap();
            first.update().unwrap();
        }
        let bytes = first.checkpoint().unwrap().to_bytes().unwrap();
        drop(first);
        let ck = Checkpoint::from_bytes(&bytes).unwrap();
        assert_eq!(ck.update, 3);
        let mut resumed =
            Trainer::from_checkpoint(&ck, if on_gpu { gpu() } else { cpu() }).unwrap();
        for _ in 0..3 {
            let (a, b) = (whole.update().unwrap(), resumed.update().unwrap());
            assert_eq!(
                (a.update, a.env_steps, a.episodes),
                (b.update, b.env_steps, b.episodes)
            );
            assert_eq!(a.mean_return, b.mean_return, "gpu {on_gpu}");
            assert_eq!(a.actor_loss, b.actor_loss, "gpu {on_gpu}");
        }
        assert_eq!(whole.params(), resumed.params(), "gpu {on_gpu}");
        assert_eq!(whole.checkpoint().unwrap(), resumed.checkpoint().unwrap());
    }
}

#[test]
fn every_dynamics_and_generator_trains_and_evaluates_on_both_backends() {
    use gridnav::env::evaluate::{run_episodes, EvalOptions};
    let maps = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/two-maps.txt");
    // One engine per backend for every run and evaluation: the generators
    // other than the maze build the same kernels, so lavapipe compiles 4
    // sets of pipelines rather than 20.
    let mut engines = Engines::new();
    for dynamics in ["grid", "turtlebot"] {
        for map in ["open", "random", "rooms", "maze", "file"] {
            let cfg = config_with(
                &[
                    "env.width=8",
                    "env.height=8",
                    "env.max_steps=40",
                    "train.num_envs=32",
                    "train.rollout_len=16",
                    "train.minibatches=2",
                ],
                &[
                    &format!("env.dynamics=\"{dynamics}\""),
                    &format!("env.map=\"{map}\""),
                    &format!("env.map_file=\"{maps}\""),
                ],
            );
            let mut outcomes = Vec::new();
            for on_gpu in [false, true] {
                let mut t = engines.trainer(&cfg, on_gpu);
                for _ in 0..2 {
                    let m = t.update().unwrap();
                    assert!(m.actor_loss.is_finite() && m.critic_loss.is_finite());
                }
                let opts = EvalOptions {
                    episodes: 3,
                    greedy: false,
                    seed: 9,
                    traced: 1,
                    bank: None,
                };
                let (params, done) = (t.params().to_vec(), t.updates_done());
                // Evaluation on the engine the run gave back, buffers released.
                let mut engine = t.into_engine();
                let (eps, traces) =
                    run_episodes(&cfg, &params, &mut *engine, &opts, |_, _| {}).unwrap();
                assert_eq!(
                    (eps.len(), traces[0].path.len()),
                    (3, 40),
                    "{dynamics} {map}"
                );
                engines.0[on_gpu as usize] = Some(engine);
                outcomes.push(done);
            }
            assert_eq!(outcomes, [2, 2]);
        }
    }
}
