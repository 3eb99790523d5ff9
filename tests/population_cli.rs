//! A population through the real binary: `train --agents --sweep` writes the
//! population's files and one run directory per agent, eval and render take
//! `--agent`, a resume goes on exactly, and bad input gets one line.

mod common;
use common::bin::*;
use std::path::Path;

/// `eval` of agent `k` of the population in `dir`, on the CPU backend.
fn eval_agent(dir: &str, k: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "eval",
        "--checkpoint",
        dir,
        "--agent",
        k,
        "--backend",
        "cpu",
    ];
    args.extend(extra);
    ok(&args)
}

#[test]
fn a_population_run_writes_every_agent_and_resumes_exactly() {
    let dir = tmp("population");
    let d = dir.to_str().unwrap();
    ok(&smoke_args(
        &dir,
        &["--agents", "4", "--sweep", "lr=3e-3,1e-2", "--updates", "8"],
    ));
    let s = summary(&dir);
    assert_eq!(s["population"]["agents"], 4);
    assert_eq!(s["population"]["envs_per_agent"], 16);
    let agents = s["agents"].as_array().unwrap();
    assert_eq!(agents.len(), 4);
    // Ranked by final return, each with its own swept value and seed.
    let returns: Vec<f64> = agents
        .iter()
        .map(|a| a["final_return"].as_f64().unwrap())
        .collect();
    assert!(returns.windows(2).all(|w| w[0] >= w[1]), "{returns:?}");
    for a in agents {
        let k = a["agent"].as_u64().unwrap();
        assert_eq!(a["seed"], 1 + k);
        assert_eq!(a["values"]["train.lr"], [0.003, 0.01][k as usize % 2]);
        let own = dir.join("agents").join(format!("agent-{k:04}"));
        let cfg = gridnav::config::Config::from_toml(
            &std::fs::read_to_string(own.join("config.toml")).unwrap(),
        )
        .unwrap();
        assert_eq!(cfg.train.lr, [0.003, 0.01][k as usize % 2]);
        assert_eq!((cfg.train.num_envs, cfg.population.agents), (16, 1));
        assert_eq!(metric_rows(&own).len(), 8);
        assert!(own.join("checkpoints/update-000008.safetensors").exists());
        assert_eq!(summary(&own)["agent"], k);
    }
    // The population's rows are the agents' means.
    let (pop, a0, a1) = (
        metric_rows(&dir),
        metric_rows(&dir.join("agents/agent-0000")),
        metric_rows(&dir.join("agents/agent-0001")),
    );
    assert_eq!(pop.len(), 8);
    assert_eq!(pop[7]["env_steps"], 8 * 64 * 32);
    let mean_entropy = (0..4)
        .map(|k| {
            metric_rows(&dir.join(format!("agents/agent-{k:04}")))[7]["entropy"]
                .as_f64()
                .unwrap()
        })
        .sum::<f64>()
        / 4.0;
    assert!((pop[7]["entropy"].as_f64().unwrap() - mean_entropy).abs() < 1e-12);
    assert_ne!(a0[7]["entropy"], a1[7]["entropy"]);
    assert!(dir.join("curve.png").exists());

    // eval and render pick an agent.
    let o = eval_agent(d, "1", &["--episodes", "4", "--json"]);
    let e = stdout_json(&o);
    assert!(
        e["checkpoint"].as_str().unwrap().contains("agent-0001"),
        "{e}"
    );
    ok(&[
        "render",
        "--checkpoint",
        d,
        "--agent",
        "2",
        "--ascii",
        "--steps",
        "3",
        "--backend",
        "cpu",
    ]);
    input_error(
        &["eval", "--checkpoint", d, "--backend", "cpu"],
        "holds a population of 4 agents: pick one with --agent K (0..=3)",
    );
    input_error(
        &[
            "eval",
            "--checkpoint",
            d,
            "--agent",
            "4",
            "--backend",
            "cpu",
        ],
        "--agent 4 is out of range",
    );

    // A resume from update 4 ends exactly where the uninterrupted run did.
    let again = tmp("population-resumed");
    let copy = Command::new("cp")
        .args(["-r", d, again.to_str().unwrap()])
        .status()
        .unwrap();
    assert!(copy.success());
    for k in 0..4 {
        for u in [6, 8] {
            let p = again.join(format!(
                "agents/agent-{k:04}/checkpoints/update-{u:06}.safetensors"
            ));
            std::fs::remove_file(p).unwrap();
        }
    }
    ok(&[
        "train",
        "--resume",
        again.to_str().unwrap(),
        "--backend",
        "cpu",
        "--quiet",
    ]);
    assert_eq!(metric_rows(&again), pop);
    for k in 0..4 {
        let a = format!("agents/agent-{k:04}");
        assert_eq!(
            metric_rows(&again.join(&a)),
            metric_rows(&dir.join(&a)),
            "agent {k}"
        );
        let ck = |root: &Path| {
            gridnav::learn::checkpoint::Checkpoint::load(
                &root.join(&a).join("checkpoints/update-000008.safetensors"),
            )
            .unwrap()
        };
        assert_eq!(ck(&again), ck(&dir), "agent {k} checkpoint");
    }
    let _ = std::fs::remove_dir_all(&again);
    let _ = std::fs::remove_dir_all(&dir);
}

use std::process::Command;

#[test]
fn a_diverging_agent_stops_alone_and_stays_stopped_after_a_resume() {
    let dir = tmp("population-nan");
    let d = dir.to_str().unwrap();
    // lr = 1e38 overflows agent 1's parameters in its first update.
    let o = ok(&smoke_args(
        &dir,
        &[
            "--sweep",
            "lr=3e-3,1e38",
            "--set",
            "train.max_grad_norm=0",
            "--updates",
            "4",
        ],
    ));
    let warn: Vec<String> = stderr_lines(&o)
        .into_iter()
        .filter(|l| l.starts_with("warning: agent 1 stopped learning at update 1,"))
        .collect();
    assert_eq!(warn.len(), 1, "{:?}", stderr_lines(&o));
    let s = summary(&dir);
    assert_eq!(s["population"]["stopped"], 1);
    let last = &s["agents"][1];
    assert_eq!(
        (last["agent"].as_u64(), last["status"].as_str()),
        (Some(1), Some("stopped"))
    );
    assert_eq!(s["agents"][0]["status"], "learning");
    // The stopped agent's rows end where it stopped; the other's go on.
    assert_eq!(metric_rows(&dir.join("agents/agent-0000")).len(), 4);
    assert_eq!(metric_rows(&dir.join("agents/agent-0001")).len(), 0);
    // Its checkpoint holds its last finite parameters and loads for eval.
    eval_agent(d, "1", &["--episodes", "2"]);
    // A resume keeps it stopped.
    ok(&[
        "train",
        "--resume",
        d,
        "--updates",
        "6",
        "--backend",
        "cpu",
        "--quiet",
    ]);
    let s = summary(&dir);
    assert_eq!(s["population"]["stopped"], 1);
    assert_eq!(metric_rows(&dir.join("agents/agent-0000")).len(), 6);
    assert_eq!(metric_rows(&dir.join("agents/agent-0001")).len(), 0);
    // An agent's directory is not resumed on its own in place.
    input_error(
        &[
            "train",
            "--resume",
            dir.join("agents/agent-0000").to_str().unwrap(),
        ],
        "is agent 0's directory in the population",
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn population_input_errors_are_one_line() {
    let dir = tmp("population-errors");
    input_error(
        &smoke_args(&dir, &["--sweep", "agent.hidden=8,16"]),
        "cannot sweep 'agent.hidden': it changes buffer shapes",
    );
    input_error(
        &smoke_args(&dir, &["--sweep", "env.width=8,16"]),
        "changes buffer shapes",
    );
    input_error(
        &smoke_args(
            &dir,
            &[
                "--agents",
                "3",
                "--set",
                "train.num_envs=66",
                "--sweep",
                "lr=1e-3,1e-2",
            ],
        ),
        "not a multiple of the sweep's 2 combinations",
    );
    input_error(
        &smoke_args(&dir, &["--agents", "5"]),
        "does not split evenly over population.agents = 5",
    );
    input_error(&smoke_args(&dir, &["--sweep", "lr"]), "expected key=v1,v2");
    input_error(
        &smoke_args(&dir, &["--sweep", "lr=1,2", "--sweep", "train.lr=3"]),
        "'train.lr' is swept twice",
    );
    assert!(!dir.exists(), "no run directory for bad input");
}
