//! The real binary: happy paths and bad input (one line, exit code 2).

mod common;
use common::bin::*;

#[test]
fn train_json_prints_one_object_per_update_with_the_metric_names() {
    for backend in ["cpu", "vulkan"] {
        let out = tmp(&format!("json-{backend}"));
        let mut args = vec!["train", "--backend", backend, "--updates", "3", "--json"];
        args.extend(["--out", out.to_str().unwrap()]);
        args.extend(SMALL);
        let o = gridnav(&args);
        assert!(o.status.success(), "{backend}: {:?}", stderr_lines(&o));
        let out = String::from_utf8(o.stdout).unwrap();
        let rows: Vec<serde_json::Value> = out
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(rows.len(), 3);
        for (i, r) in rows.iter().enumerate() {
            let keys: Vec<&String> = r.as_object().unwrap().keys().collect();
            assert_eq!(keys.len(), gridnav::out::metrics::Metrics::NAMES.len());
            for name in gridnav::out::metrics::Metrics::NAMES {
                assert!(r.get(name).is_some(), "missing {name}");
            }
            assert_eq!(r["update"], i as u64 + 1);
            assert_eq!(r["env_steps"], 64 * 16 * (i as u64 + 1));
        }
    }
}

#[test]
fn train_prints_a_line_per_update() {
    let out = tmp("lines");
    let mut args = vec!["train", "--backend", "cpu", "--updates", "2"];
    args.extend(["--out", out.to_str().unwrap()]);
    args.extend(SMALL);
    let o = gridnav(&args);
    assert!(o.status.success());
    let out = String::from_utf8(o.stdout).unwrap();
    assert_eq!(
        out.lines().filter(|l| l.starts_with("update")).count(),
        2,
        "{out}"
    );
}

#[test]
fn bad_input_gets_one_line_and_exit_code_2() {
    input_error(
        &["train", "--adapter", "no-such-gpu-anywhere"],
        "no adapter matches 'no-such-gpu-anywhere'",
    );
    input_error(&["train", "--set", "train.lr=-1"], "train.lr");
    input_error(
        &["train", "--set", "env.width=100"],
        "env.width = 100 is out of range",
    );
    input_error(
        &["train", "--set", "train.lrr=1e-3"],
        "unknown config key 'train.lrr': did you mean 'train.lr'?",
    );
    input_error(
        &["train", "--set", "env.lr=1e-3"],
        "did you mean 'train.lr'?",
    );
    input_error(
        &["train", "--set", "train.minibatches=7"],
        "does not divide the batch",
    );
    input_error(&["train", "--set", "train.num_envs=\"many\""], "num_envs");
    input_error(
        &["train", "--preset", "fast"],
        "unknown preset 'fast': use one of default, paper, smoke",
    );
    input_error(
        &["train", "--config", "/no/such/file.toml"],
        "cannot read config",
    );
    let dir = tmp("bad-input");
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "[env]\nwidth = 8\nheigth = 8\n").unwrap();
    input_error(
        &["train", "--config", bad.to_str().unwrap()],
        "unknown config key 'env.heigth': did you mean 'env.height'?",
    );
    std::fs::write(&bad, "[train]\nnum_envs = \"lots\"\n").unwrap();
    input_error(&["train", "--config", bad.to_str().unwrap()], "num_envs");
    // A run directory under a regular file cannot be made.
    let file = dir.join("a-file");
    std::fs::write(&file, "x").unwrap();
    let under = file.join("run");
    input_error(&smoke_args(&under, &[]), "cannot create the run directory");
    // Buffers past the adapter's binding limit: the message names the largest N that fits.
    input_error(
        &[
            "train",
            "--backend",
            "vulkan",
            "--set",
            "train.num_envs=4000000",
            "--set",
            "train.rollout_len=128",
        ],
        "the largest train.num_envs that fits",
    );
}

#[test]
fn config_output_is_accepted_back_unchanged() {
    let o = gridnav(&[
        "config",
        "--set",
        "train.num_envs=512",
        "--set",
        "env.map=open",
    ]);
    assert!(o.status.success());
    let text = String::from_utf8(o.stdout).unwrap();
    let dir = std::env::temp_dir().join(format!("gridnav-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("resolved.toml");
    std::fs::write(&path, &text).unwrap();
    let again = gridnav(&["config", "--config", path.to_str().unwrap()]);
    assert!(again.status.success());
    assert_eq!(String::from_utf8(again.stdout).unwrap(), text);
    assert!(text.contains("num_envs = 512") && text.contains("map = \"open\""));
}

#[test]
fn every_preset_prints_a_config_that_reads_back_the_same() {
    let dir = tmp("presets");
    std::fs::create_dir_all(&dir).unwrap();
    for preset in ["default", "paper", "smoke"] {
        let o = gridnav(&["config", "--preset", preset]);
        assert!(o.status.success(), "{preset}: {:?}", stderr_lines(&o));
        let text = String::from_utf8(o.stdout).unwrap();
        let path = dir.join(format!("{preset}.toml"));
        std::fs::write(&path, &text).unwrap();
        let again = gridnav(&["config", "--config", path.to_str().unwrap()]);
        assert!(again.status.success());
        assert_eq!(String::from_utf8(again.stdout).unwrap(), text, "{preset}");
    }
    let paper = gridnav::config::Config::preset("paper").unwrap();
    let (t, sizes) = (&paper.train, paper.sizes());
    assert_eq!(t.algo, gridnav::config::Algo::A2c);
    assert_eq!(paper.agent.hidden, vec![8, 8]);
    assert_eq!((t.lr, t.gamma, t.gae_lambda), (1e-3, 0.99, 0.95));
    assert_eq!((t.num_envs, sizes.minibatch, t.epochs), (1, 256, 1));
    assert_eq!(paper.env.max_steps, 1000);
    // The paper's 1000 episodes of 1000 steps, to within one rollout.
    let steps = t.updates as u64 * t.rollout_len as u64;
    assert!(
        (1_000_000..1_000_000 + t.rollout_len as u64).contains(&steps),
        "{steps}"
    );
}

#[test]
fn embedded_default_is_the_documented_default() {
    let cfg = gridnav::config::Config::default();
    assert_eq!((cfg.env.width, cfg.env.height, cfg.env.rays), (16, 16, 8));
    assert_eq!((cfg.train.num_envs, cfg.train.rollout_len), (4096, 128));
    assert_eq!(cfg.env.density, 0.1);
    assert_eq!(cfg.train.algo, gridnav::config::Algo::Ppo);
    assert_eq!((cfg.train.lr, cfg.train.clip_vloss), (0.01, false));
}

#[test]
fn adapters_lists_the_cpu_backend_and_any_adapter() {
    let o = gridnav(&["adapters"]);
    assert!(o.status.success());
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.contains("cpu: gridnav CPU backend"));
    assert!(
        out.lines().count() >= 2,
        "an adapter should be listed (CI installs lavapipe): {out}"
    );
}

#[test]
fn bench_json_has_every_figure_for_both_engines() {
    let o = ok(&[
        "bench",
        "--json",
        "--min-envs",
        "64",
        "--max-envs",
        "128",
        "--max-train-envs",
        "64",
        "--rollout-len",
        "16",
        "--reps",
        "2",
        "--warmup",
        "1",
        "--backend",
        "vulkan",
        "--set",
        "env.width=8",
        "--set",
        "env.height=8",
        // The sizes the memory figure below was measured at (the default's
        // 32-32 networks need about 8.3 KB per env at T = 16).
        "--set",
        "agent.hidden=[8,8]",
    ]);
    let v = stdout_json(&o);
    assert_eq!(v["rollout_len"], 16);
    // The arithmetic counted from the 8-8 networks (obs 12, 4 actions):
    // forward 12*8 + 8*8 + 8*4 + 12*8 + 8*8 + 8 = 360 multiply-adds, the
    // deltas 4*8 + 8*8 + 8 + 8*8 = 168, the weight gradients 360 again.
    assert_eq!(v["flops"]["rollout_per_step"], 720.0);
    assert_eq!(v["flops"]["grad_per_sample"], 2.0 * (360.0 + 168.0 + 360.0));
    let m = &v["machine"];
    assert!(m["threads"].as_u64().unwrap() >= 1, "{m}");
    assert!(!m["cpu"].as_str().unwrap().is_empty(), "{m}");
    assert!([8, 16].contains(&m["lanes_f32"].as_u64().unwrap()), "{m}");
    if let Some(peak) = m["peak_gflops"].as_f64() {
        assert!(peak > 0.0, "{m}");
    }
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 2, "the adapter and the CPU backend");
    assert_eq!(results[1]["backend"], "cpu");
    assert_eq!(results[1]["kernel_timing"], "cpu wall clock");
    for r in results {
        let points = r["points"].as_array().unwrap();
        let ns: Vec<u64> = points
            .iter()
            .map(|p| p["num_envs"].as_u64().unwrap())
            .collect();
        assert_eq!(ns, [64, 128]);
        let timed = r["kernel_timing"] != "none";
        for p in points {
            for k in [
                "env_steps_per_s",
                "rollout_steps_per_s",
                "gae_loop_per_s",
                "gae_scan_per_s",
            ] {
                if timed {
                    let s = &p[k];
                    let (lo, med, hi) = (
                        s["min"].as_f64().unwrap(),
                        s["median"].as_f64().unwrap(),
                        s["max"].as_f64().unwrap(),
                    );
                    assert!(0.0 < lo && lo <= med && med <= hi, "{k}: {s}");
                }
            }
        }
        // Training only up to --max-train-envs.
        assert!(points[0]["ppo_sps"]["median"].as_f64().unwrap() > 0.0);
        if timed {
            let grad = points[0]["grad_samples_per_s"]["median"].as_f64().unwrap();
            let gflops = points[0]["grad_gflops"].as_f64().unwrap();
            assert!((gflops - grad * 1776.0 / 1e9).abs() <= 1e-9 * gflops.max(1.0));
        }
        assert!(points[0]["a2c_sps"]["median"].as_f64().unwrap() > 0.0);
        assert!(points[1]["ppo_sps"].is_null());
        let split = &points[0]["ppo_split"];
        if timed {
            let parts: f64 = [
                "rollout_s",
                "advantage_s",
                "learn_s",
                "engine_other_s",
                "host_s",
            ]
            .iter()
            .map(|k| split[k].as_f64().unwrap())
            .sum();
            let total = split["total_s"].as_f64().unwrap();
            assert!((parts - total).abs() <= 0.05 * total + 1e-4, "{split}");
        }
        // 12.6 KB per env at T = 128 scales with T: at T = 16 about 1.6 KB.
        let b = points[0]["bytes_per_env"].as_f64().unwrap();
        assert!((1000.0..3000.0).contains(&b), "{b}");
    }
    // --agents: populations of 1, 2, 3 agents at 8 envs each, on both engines.
    let o = ok(&[
        "bench",
        "--json",
        "--agents",
        "3",
        "--envs-per-agent",
        "8",
        "--rollout-len",
        "16",
        "--reps",
        "1",
        "--warmup",
        "0",
        "--backend",
        "vulkan",
        "--set",
        "env.width=8",
        "--set",
        "env.height=8",
        // 8-8 networks: the population figures do not depend on the
        // network, and the default's 32-32 cost lavapipe 4x as long here.
        "--set",
        "agent.hidden=[8,8]",
    ]);
    let v = stdout_json(&o);
    assert_eq!(v["envs_per_agent"], 8);
    let results = v["results"].as_array().unwrap();
    assert_eq!(results.len(), 2, "the adapter and the CPU backend");
    for r in results {
        let points = r["population"].as_array().unwrap();
        let ks: Vec<u64> = points
            .iter()
            .map(|p| p["agents"].as_u64().unwrap())
            .collect();
        assert_eq!(ks, [1, 2, 3]);
        assert_eq!(points[0]["gain_vs_single_runs"], 1.0);
        let one = points[0]["ppo_sps"]["median"].as_f64().unwrap();
        for p in points {
            let sps = p["ppo_sps"]["median"].as_f64().unwrap();
            let gain = p["gain_vs_single_runs"].as_f64().unwrap();
            assert_eq!(p["envs_per_agent"], 8, "{p}");
            // The gain is over the one-agent row of the same engine.
            assert!(sps > 0.0 && (gain - sps / one).abs() < 1e-9, "{p}");
        }
    }
}

/// A build without MPI that mpirun starts as several processes refuses
/// before any of them writes: each would train the whole run into one
/// directory. One process under a launcher trains as usual.
#[cfg(not(feature = "mpi"))]
#[test]
fn a_build_without_mpi_refuses_a_job_of_several_processes() {
    let dir = tmp("no-mpi");
    let out = dir.join("run");
    let args = smoke_args(&out, &[]);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .args(&args)
        .env("OMPI_COMM_WORLD_SIZE", "2")
        .output()
        .unwrap();
    let lines = stderr_lines(&o);
    assert_eq!(o.status.code(), Some(2), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(lines[0].contains("built without MPI") && lines[0].contains("--features mpi"));
    assert!(!out.exists(), "nothing may be written");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .args(&args)
        .env("PMI_SIZE", "1")
        .output()
        .unwrap();
    assert!(o.status.success(), "{:?}", stderr_lines(&o));
    assert!(out.join("summary.json").exists());
}
