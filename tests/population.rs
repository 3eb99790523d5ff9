//! Populations: agent k of a K-agent run is bit for bit the single-agent run
//! with agent k's own config (GPU and CPU backends), sweeps hand the right
//! values to the right agents, and an agent whose numbers blow up stops alone.

mod common;
use common::*;
use gridnav::config::{Checked, Config};
use gridnav::engine::recording::Engine;
use gridnav::learn::checkpoint::Checkpoint;
use gridnav::learn::trainer::Trainer;
use gridnav::out::metrics::Metrics;

fn config(sets: &[&str]) -> Checked {
    config_with(
        &[
            "env.width=8",
            "env.height=8",
            "env.map=\"random\"",
            "env.rays=4",
            "env.max_steps=40",
            "train.rollout_len=19",
            "train.minibatches=2",
            "train.epochs=2",
            "train.updates=3",
        ],
        sets,
    )
}

fn trainer(cfg: &Checked, on_gpu: bool) -> Trainer {
    Trainer::new(cfg.clone(), if on_gpu { gpu() } else { cpu() }).unwrap()
}

/// Metrics with the wall-clock rate left out (the rest is deterministic).
fn no_clock(m: &Metrics) -> Metrics {
    Metrics {
        sps: 0.0,
        ..m.clone()
    }
}

/// Runs the population for the config's updates, then every agent's own
/// single run, one after another on the engine the population gave back
/// (`Trainer::into_engine` releases a run's buffers; on lavapipe a fresh
/// engine per run would compile every pipeline again, and the single runs
/// all have the same sizes). Each agent's metrics after every update, its
/// parameters, Adam state and envs must match its single run exactly.
fn check_agents_match_single_runs(
    pop_cfg: &Checked,
    engine: Box<dyn Engine>,
    on_gpu: bool,
) -> Box<dyn Engine> {
    let mut pop = Trainer::new(pop_cfg.clone(), engine).unwrap();
    let k_agents = pop.agent_count();
    let mut per_update = Vec::new();
    for _ in 0..pop_cfg.train.updates {
        pop.update().unwrap();
        per_update.push(pop.agent_metrics().to_vec());
    }
    let cks = pop.agent_checkpoints().unwrap();
    let params: Vec<Vec<f32>> = (0..k_agents)
        .map(|k| pop.agent_params(k).unwrap().to_vec())
        .collect();
    let configs: Vec<Checked> = (0..k_agents)
        .map(|k| pop.agent_config(k).unwrap().clone())
        .collect();
    // The agents really differ from one another.
    assert_ne!(params[0], params[1]);
    let mut engine = pop.into_engine();
    for (k, cfg) in configs.into_iter().enumerate() {
        let mut single = Trainer::new(cfg, engine).unwrap();
        for (u, metrics) in per_update.iter().enumerate() {
            let m = single.update().unwrap();
            let got = metrics[k].as_ref().expect("agent still learning");
            assert_eq!(
                no_clock(got),
                no_clock(&m),
                "gpu {on_gpu}: agent {k} metrics at update {}",
                u + 1
            );
        }
        assert_eq!(
            &params[k][..],
            single.params(),
            "gpu {on_gpu}: agent {k} parameters"
        );
        let want: Checkpoint = single.checkpoint().unwrap();
        assert_eq!(
            cks[k], want,
            "gpu {on_gpu}: agent {k} checkpoint (Adam, envs, counters)"
        );
        engine = single.into_engine();
    }
    engine
}

#[test]
fn population_agents_are_bit_identical_to_their_single_runs() {
    // PPO through the GAE loop, with swept learning rate, gamma, entropy and goal reward.
    let ppo = config(&[
        "population.agents=4",
        "train.num_envs=28",
        "train.minibatches=7",
        "population.sweep=[\"lr=0.003,0.01\", \"train.gamma=0.9,0.99\"]",
    ]);
    // A2C through the GAE scan with one env per agent (the paper's shape), odd agent count.
    let a2c = config(&[
        "train.algo=\"a2c\"",
        "train.epochs=1",
        "train.rollout_len=300",
        "train.minibatch_size=100",
        "population.agents=3",
        "train.num_envs=3",
        "population.sweep=[\"env.goal=5,10,20\"]",
    ]);
    // Two agents of 64-64 networks: 78 KB of parameters, read from storage,
    // not a uniform. Two updates: the second rollout and gradient read the
    // parameters the first update's Adam step wrote back to storage (a third
    // proves nothing more, and costs lavapipe 2 s for the population and as
    // much again for the single runs).
    let big = config(&[
        "agent.hidden=[64, 64]",
        "population.agents=2",
        "train.num_envs=10",
        "train.minibatches=5",
        "train.updates=2",
        "population.sweep=[\"train.clip_coef=0.1,0.3\"]",
    ]);
    assert!(!big.shader_dims().params_in_uniform());
    // 1024 agents of one env: 65536 explained-variance workgroups, past
    // 65535, so the dispatch splits over y and the extra workgroups must idle.
    let many = config(&[
        "population.agents=1024",
        "train.num_envs=1024",
        "train.rollout_len=16",
        "train.minibatches=1",
        "train.epochs=1",
        "train.updates=1",
    ]);
    for on_gpu in [false, true] {
        // One engine for every run of this backend.
        let mut pop = trainer(&many, on_gpu);
        pop.update().unwrap();
        let picked: Vec<(usize, Checked, Option<Metrics>, Vec<f32>)> = [0, 1023]
            .into_iter()
            .map(|k| {
                (
                    k,
                    pop.agent_config(k).unwrap().clone(),
                    pop.agent_metrics()[k].clone(),
                    pop.agent_params(k).unwrap().to_vec(),
                )
            })
            .collect();
        let mut engine = pop.into_engine();
        for (k, cfg, metrics, params) in picked {
            let mut single = Trainer::new(cfg, engine).unwrap();
            let m = single.update().unwrap();
            assert_eq!(no_clock(metrics.as_ref().unwrap()), no_clock(&m));
            assert_eq!(
                &params[..],
                single.params(),
                "gpu {on_gpu}: agent {k} of 1024"
            );
            engine = single.into_engine();
        }
        for cfg in [&ppo, &a2c, &big] {
            engine = check_agents_match_single_runs(cfg, engine, on_gpu);
        }
    }
}

#[test]
fn a_diverging_agent_stops_alone() {
    // lr = 1e38 overflows agent 1's parameters within its first update.
    let cfg = config(&[
        "population.agents=2",
        "train.num_envs=16",
        "train.max_grad_norm=0",
        "population.sweep=[\"train.lr=0.003,1e38\"]",
    ]);
    let mut pop = trainer(&cfg, false);
    let mut alone = trainer(pop.agent_config(0).unwrap(), false);
    for _ in 0..cfg.train.updates {
        let m = pop.update().expect("the population goes on");
        let a = alone.update().unwrap();
        assert_eq!(
            no_clock(pop.agent_metrics()[0].as_ref().unwrap()),
            no_clock(&a)
        );
        // The population's metrics are those of the agents still learning.
        assert_eq!(m.mean_return, a.mean_return);
        assert!(pop.agent_metrics()[1].is_none());
    }
    let why = pop.agent_stopped(1).unwrap().expect("agent 1 stopped");
    assert!(why.starts_with("update 1, epoch "), "{why}");
    assert!(
        why.contains("non-finite") || why.contains("not finite"),
        "{why}"
    );
    assert!(pop.agent_stopped(0).unwrap().is_none());
    assert!(
        pop.agent_params(1).unwrap().iter().all(|p| p.is_finite()),
        "agent 1 keeps its last finite parameters"
    );
    assert_eq!(
        pop.agent_params(0).unwrap(),
        alone.params(),
        "agent 0 is untouched by agent 1"
    );
}

#[test]
fn a_single_agent_that_diverges_is_an_error() {
    let cfg = config(&[
        "train.num_envs=16",
        "train.lr=1e38",
        "train.max_grad_norm=0",
    ]);
    let mut t = trainer(&cfg, false);
    let err = (0..3).find_map(|_| t.update().err()).expect("an error");
    assert!(err.to_string().starts_with("update 1, epoch "), "{err}");
}

#[test]
fn sweeps_assign_the_cross_product_to_agents_in_turn() {
    let cfg = config(&[
        "population.agents=8",
        "train.num_envs=64",
        "train.seed=7",
        "population.sweep=[\"lr=3e-4,1e-3\", \"train.ent_coef=0,0.01\"]",
    ]);
    let agents = cfg.agents();
    assert_eq!(agents.len(), 8);
    for (k, a) in agents.iter().enumerate() {
        // Combination k mod 4, the first sweep slowest; seed train.seed + k.
        let c = k % 4;
        assert_eq!(a.train.lr, [3e-4, 1e-3][c / 2], "agent {k} lr");
        assert_eq!(a.train.ent_coef, [0.0, 0.01][c % 2], "agent {k} ent_coef");
        assert_eq!(a.train.seed, 7 + k as u32, "agent {k} seed");
        assert_eq!(a.train.num_envs, 8);
        assert_eq!(a.population.agents, 1);
        // Everything else is the population's.
        assert_eq!((&a.env, &a.agent), (&cfg.env, &cfg.agent));
        assert_eq!(a.agent_params().ent_coef, a.train.ent_coef);
    }
    // A swept seed is the agent's seed; replicates move it by 1000003.
    let seeds = config(&[
        "population.agents=4",
        "train.num_envs=4",
        "train.minibatches=1",
        "population.sweep=[\"train.seed=10,20\"]",
    ]);
    let got: Vec<u32> = seeds.agents().iter().map(|a| a.train.seed).collect();
    assert_eq!(got, [10, 20, 1000013, 1000023]);
}

#[test]
fn bad_populations_are_refused_with_one_clear_line() {
    let err = |sets: &[&str]| {
        let mut all: Vec<String> = vec!["train.num_envs=64".into()];
        all.extend(sets.iter().map(|s| s.to_string()));
        let e = Config::default()
            .with_overrides(&all)
            .unwrap_err()
            .to_string();
        assert!(!e.contains('\n'), "one line: {e}");
        e
    };
    let e = err(&["population.sweep=[\"agent.hidden=8,16\"]"]);
    assert!(
        e.starts_with("cannot sweep 'agent.hidden': it changes buffer shapes"),
        "{e}"
    );
    let e = err(&["population.sweep=[\"train.rollout_len=8,16\"]"]);
    assert!(e.contains("changes buffer shapes"), "{e}");
    let e = err(&["population.sweep=[\"train.epochs=1,2\"]"]);
    assert!(
        e.starts_with("cannot sweep 'train.epochs': every agent of a population shares it"),
        "{e}"
    );
    let e = err(&["population.sweep=[\"lrr=1,2\"]"]);
    assert!(e.contains("no config key is called 'lrr'"), "{e}");
    let e = err(&[
        "population.agents=3",
        "train.num_envs=66",
        "population.sweep=[\"lr=1e-3,3e-3\"]",
    ]);
    assert!(
        e.contains("not a multiple of the sweep's 2 combinations"),
        "{e}"
    );
    let e = err(&["population.agents=5"]);
    assert!(
        e.contains("does not split evenly over population.agents = 5"),
        "{e}"
    );
    let e = err(&[
        "population.agents=2",
        "population.sweep=[\"train.lr=1e-3,-1\"]",
    ]);
    assert!(e.contains("agent 1 of the population (train.lr=-1)"), "{e}");
    let e = err(&["population.agents=2000"]);
    assert!(
        e.contains("population.agents = 2000 is out of range: use 1..=1024"),
        "{e}"
    );
}
