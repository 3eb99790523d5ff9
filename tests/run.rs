//! The run directory, checkpoints, resume, Ctrl-C, eval and render, through
//! the real binary on the `smoke` preset.

mod common;
use common::bin::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

fn train_smoke(out: &Path, extra: &[&str]) {
    ok(&smoke_args(out, extra));
}

/// One run of the smoke preset as it is, trained once for the tests that
/// only read it (or add files of their own beside it: render's images) and
/// would otherwise each train the same run again. Tests that change a run's
/// files (eval's table in summary.json, resumes) train their own.
fn shared_smoke() -> &'static Path {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tmp("shared-smoke");
        train_smoke(&dir, &[]);
        dir
    })
}

fn png_size(path: &Path) -> (u32, u32) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    (info.width, info.height)
}

fn ckpt(dir: &Path, update: u32) -> PathBuf {
    dir.join("checkpoints")
        .join(format!("update-{update:06}.safetensors"))
}

#[test]
fn smoke_run_writes_every_artefact() {
    let dir = shared_smoke().to_path_buf();
    let cfg = std::fs::read_to_string(dir.join("config.toml")).unwrap();
    assert_eq!(
        gridnav::config::Config::from_toml(&cfg).unwrap(),
        gridnav::config::Config::preset("smoke").unwrap()
    );
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines[0], gridnav::out::metrics::Metrics::NAMES.join(","));
    assert_eq!(lines.len(), 1 + 6);
    assert!(lines[6].starts_with("6,"));
    assert_eq!(metric_rows(&dir).len(), 6);
    let (w, h) = png_size(&dir.join("curve.png"));
    assert!(w >= 600 && h >= 300, "{w}x{h}");
    let summary = summary(&dir);
    assert_eq!(summary["status"], "completed");
    assert_eq!(summary["updates"], 6);
    assert_eq!(summary["env_steps"], 6 * 64 * 32);
    assert_eq!(summary["backend"], "cpu");
    assert_eq!(summary["seed"], 1);
    assert_eq!(summary["gridnav_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(summary["final"]["update"], 6);
    assert!(summary["sps"].as_f64().unwrap() > 0.0);
    // checkpoint_every = 2, keep_checkpoints = 3.
    let kept: Vec<bool> = [2, 4, 6].iter().map(|&u| ckpt(&dir, u).exists()).collect();
    assert_eq!(kept, [true, true, true]);
    // A second run into the same directory is refused, and the first is untouched.
    input_error(&smoke_args(&dir, &[]), "already holds a run");
    assert_eq!(
        std::fs::read_to_string(dir.join("metrics.csv")).unwrap(),
        csv
    );
}

#[test]
fn checkpoint_tensors_are_named_and_shaped_as_pytorch_sequential() {
    let dir = tmp("names");
    train_smoke(&dir, &["--updates", "2"]);
    let bytes = std::fs::read(ckpt(&dir, 2)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    // smoke: 8 rays -> obs 12, hidden [8, 8], 4 actions.
    let expected = [
        ("actor.0.weight", vec![8, 12]),
        ("actor.0.bias", vec![8]),
        ("actor.2.weight", vec![8, 8]),
        ("actor.2.bias", vec![8]),
        ("actor.4.weight", vec![4, 8]),
        ("actor.4.bias", vec![4]),
        ("critic.0.weight", vec![8, 12]),
        ("critic.0.bias", vec![8]),
        ("critic.2.weight", vec![8, 8]),
        ("critic.2.bias", vec![8]),
        ("critic.4.weight", vec![1, 8]),
        ("critic.4.bias", vec![1]),
    ];
    for (name, shape) in &expected {
        let t = st.tensor(name).unwrap();
        assert_eq!(t.dtype(), safetensors::Dtype::F32, "{name}");
        assert_eq!(t.shape(), &shape[..], "{name}");
        let m = st.tensor(&format!("optim.exp_avg.{name}")).unwrap();
        assert_eq!(m.shape(), &shape[..]);
    }
    let net: Vec<&str> = st
        .names()
        .into_iter()
        .filter(|n| n.starts_with("actor.") || n.starts_with("critic."))
        .collect();
    assert_eq!(net.len(), expected.len());
    let ck = gridnav::learn::checkpoint::Checkpoint::load(&ckpt(&dir, 2)).unwrap();
    assert_eq!(ck.update, 2);
    assert_eq!(ck.adam.step, 2 * 2 * 2);
    // The file's weights are the parameter vector at the model's offsets.
    let w: Vec<f32> = bytemuck::pod_collect_to_vec(st.tensor("actor.2.weight").unwrap().data());
    let t = gridnav::learn::model::tensors(&ck.config.shader_dims());
    let off = t
        .iter()
        .find(|t| t.name == "actor.2.weight")
        .unwrap()
        .offset;
    assert_eq!(&ck.params[off..off + 64], &w[..]);
}

#[test]
fn a_resumed_run_ends_bit_identical_to_an_uninterrupted_one() {
    let whole = shared_smoke();
    // The same run, resumed from its update-2 checkpoint: rows 3..6 are
    // dropped and written again, not duplicated.
    let resumed = tmp("resumed");
    train_smoke(&resumed, &[]);
    let from = ckpt(&resumed, 2);
    ok(&[
        "train",
        "--backend",
        "cpu",
        "--quiet",
        "--resume",
        from.to_str().unwrap(),
    ]);
    assert_eq!(metric_rows(&resumed), metric_rows(whole));
    let final_params =
        |d: &Path| gridnav::learn::checkpoint::Checkpoint::load(&ckpt(d, 6)).unwrap();
    let (a, b) = (final_params(whole), final_params(&resumed));
    assert_eq!(a.params, b.params);
    assert_eq!(a.adam, b.adam);
    assert_eq!(a.env_state, b.env_state);
    assert_eq!(a.maps, b.maps);
    // Resuming a finished run has nothing to do; --set is refused with --resume.
    input_error(
        &[
            "train",
            "--backend",
            "cpu",
            "--resume",
            whole.to_str().unwrap(),
        ],
        "nothing left to run",
    );
    input_error(
        &[
            "train",
            "--backend",
            "cpu",
            "--resume",
            whole.to_str().unwrap(),
            "--set",
            "train.lr=0.1",
        ],
        "--resume continues the checkpoint's own config",
    );
}

#[test]
fn ctrl_c_checkpoints_exits_130_and_the_run_resumes_to_the_same_result() {
    let dir = tmp("sigint");
    let common = [
        "--preset",
        "smoke",
        "--backend",
        "cpu",
        "--set",
        "train.anneal_lr=false",
        "--set",
        "run.checkpoint_every=0",
    ];
    let mut args = vec![
        "train",
        "--quiet",
        "--updates",
        "100000",
        "--out",
        dir.to_str().unwrap(),
    ];
    args.extend(common);
    let child = Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .args(&args)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for a few updates, then interrupt.
    let started = std::time::Instant::now();
    while std::fs::read_to_string(dir.join("metrics.jsonl")).map_or(0, |t| t.lines().count()) < 3 {
        assert!(started.elapsed().as_secs() < 120, "training did not start");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    let lines = stderr_lines(&o);
    assert_eq!(o.status.code(), Some(130), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].starts_with("interrupted after update "),
        "{lines:?}"
    );
    let summary = summary(&dir);
    assert_eq!(summary["status"], "interrupted");
    let k = summary["updates"].as_u64().unwrap() as u32;
    assert!(ckpt(&dir, k).exists());
    assert_eq!(metric_rows(&dir).len(), k as usize);
    // Resume to k + 2 updates; compare with a run of k + 2 straight.
    let total = (k + 2).to_string();
    ok(&[
        "train",
        "--quiet",
        "--backend",
        "cpu",
        "--resume",
        dir.to_str().unwrap(),
        "--updates",
        &total,
    ]);
    let whole = tmp("sigint-whole");
    let mut args = vec![
        "train",
        "--quiet",
        "--updates",
        &total,
        "--out",
        whole.to_str().unwrap(),
    ];
    args.extend(common);
    ok(&args);
    assert_eq!(metric_rows(&dir), metric_rows(&whole));
    let p = |d: &Path| {
        gridnav::learn::checkpoint::Checkpoint::load(&ckpt(d, k + 2))
            .unwrap()
            .params
    };
    assert_eq!(p(&dir), p(&whole));
}

#[test]
fn eval_reports_full_episodes_on_fresh_seeds() {
    let dir = tmp("eval");
    train_smoke(&dir, &[]);
    for backend in ["cpu", "vulkan"] {
        let o = ok(&[
            "eval",
            "--checkpoint",
            dir.to_str().unwrap(),
            "--episodes",
            "300",
            "--json",
            "--backend",
            backend,
        ]);
        let v = stdout_json(&o);
        let s = &v["summary"];
        assert_eq!(s["episodes"], 300, "{backend}");
        assert_eq!(v["update"], 6);
        assert!(s["mean_return"].as_f64().unwrap().is_finite());
        assert!(s["return_ci95"].as_f64().unwrap() > 0.0);
        // Defaults to a seed the run did not train on.
        assert_ne!(v["seed"], 1);
    }
    // Held-out maps: the training map, other densities, rooms, maze; the run's summary gets the table.
    let o = ok(&[
        "eval",
        "--checkpoint",
        dir.to_str().unwrap(),
        "--generalization",
        "--episodes",
        "20",
        "--json",
        "--backend",
        "cpu",
    ]);
    let v = stdout_json(&o);
    let maps: Vec<&str> = v["maps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["map"].as_str().unwrap())
        .collect();
    assert_eq!(
        maps,
        [
            "random (trained), density 0.1",
            "random, density 0",
            "random, density 0.05",
            "random, density 0.2",
            "random, density 0.3",
            "rooms",
            "maze"
        ]
    );
    for m in v["maps"].as_array().unwrap() {
        assert_eq!(m["summary"]["episodes"], 20);
    }
    let summary = summary(&dir);
    assert_eq!(summary["generalization"], v);
    assert_eq!(summary["status"], "completed");
    // Human output is one line on stdout.
    let o = ok(&[
        "eval",
        "--checkpoint",
        dir.to_str().unwrap(),
        "--episodes",
        "5",
        "--greedy",
        "--backend",
        "cpu",
    ]);
    let out = String::from_utf8(o.stdout).unwrap();
    assert_eq!(out.lines().count(), 1);
    assert!(
        out.contains("mean return") && out.contains("95% CI"),
        "{out}"
    );
    // Bad checkpoints: missing, truncated, foreign, wrong network.
    let bad = tmp("bad-ckpt");
    std::fs::create_dir_all(&bad).unwrap();
    input_error(
        &[
            "eval",
            "--checkpoint",
            bad.join("none.safetensors").to_str().unwrap(),
        ],
        "cannot read checkpoint",
    );
    let good = std::fs::read(ckpt(&dir, 6)).unwrap();
    let cut = bad.join("cut.safetensors");
    std::fs::write(&cut, &good[..good.len() / 2]).unwrap();
    input_error(
        &["eval", "--checkpoint", cut.to_str().unwrap()],
        "truncated or not a checkpoint",
    );
    let foreign = bad.join("foreign.safetensors");
    std::fs::write(&foreign, b"PK\x03\x04 this is a zip file, not a checkpoint").unwrap();
    input_error(
        &["eval", "--checkpoint", foreign.to_str().unwrap()],
        "not a readable safetensors file",
    );
    input_error(
        &[
            "eval",
            "--checkpoint",
            dir.to_str().unwrap(),
            "--set",
            "agent.hidden=[16, 16]",
        ],
        "does not match the config's",
    );
}

#[test]
fn render_writes_png_gif_and_ascii() {
    let dir = shared_smoke();
    let d = dir.to_str().unwrap();
    let png = dir.join("paths.png");
    ok(&[
        "render",
        "--checkpoint",
        d,
        "--out",
        png.to_str().unwrap(),
        "--episodes",
        "2",
        "--backend",
        "cpu",
    ]);
    let (w, h) = png_size(&png);
    assert!(w >= 256 && h >= 128, "{w}x{h}");
    let gif_path = dir.join("robot.gif");
    let o = ok(&[
        "render",
        "--checkpoint",
        d,
        "--out",
        gif_path.to_str().unwrap(),
        "--steps",
        "40",
        "--json",
        "--backend",
        "cpu",
    ]);
    let v = stdout_json(&o);
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::Indexed);
    let mut decoder = opts
        .read_info(std::fs::File::open(&gif_path).unwrap())
        .unwrap();
    assert_eq!(
        (decoder.width() as u64, decoder.height() as u64),
        (v["width"].as_u64().unwrap(), v["height"].as_u64().unwrap())
    );
    let mut frames = 0;
    while decoder.read_next_frame().unwrap().is_some() {
        frames += 1;
    }
    assert_eq!(frames, v["frames"].as_u64().unwrap());
    assert!(frames >= 2);
    let o = ok(&[
        "render",
        "--checkpoint",
        d,
        "--ascii",
        "--steps",
        "30",
        "--backend",
        "cpu",
    ]);
    let out = String::from_utf8(o.stdout).unwrap();
    let grid: Vec<&str> = out
        .lines()
        .filter(|l| l.len() == 8 && l.chars().all(|c| "#.S*tTR".contains(c)))
        .collect();
    assert_eq!(grid.len(), 8, "{out}");
    assert!(out.contains('S') && out.contains('R'), "{out}");
    input_error(
        &[
            "render",
            "--checkpoint",
            d,
            "--out",
            dir.join("x.jpg").to_str().unwrap(),
        ],
        "must end in .png or .gif",
    );
    input_error(
        &["render", "--checkpoint", d],
        "give --out FILE.png or FILE.gif, or --ascii",
    );
}

#[test]
fn a_diverging_run_stops_naming_the_update_and_a_diverged_checkpoint_is_refused() {
    let dir = tmp("nan");
    let o = gridnav(&smoke_args(
        &dir,
        &["--set", "train.lr=1e30", "--set", "run.checkpoint_every=1"],
    ));
    let lines = stderr_lines(&o);
    assert_eq!(o.status.code(), Some(1), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(
        lines[0].contains("update 1, epoch 1, minibatch ") && lines[0].contains("not finite"),
        "{lines:?}"
    );
    assert!(
        lines[0].contains("no checkpoint was written yet"),
        "{lines:?}"
    );
    let summary = summary(&dir);
    assert_eq!(summary["status"], "failed");

    // A checkpoint whose weights hold a NaN is refused with the tensor's name.
    let good = tmp("nan-good");
    train_smoke(&good, &["--updates", "2"]);
    let bytes = std::fs::read(ckpt(&good, 2)).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut tensors: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(n, t)| (n, t.dtype(), t.shape().to_vec(), t.data().to_vec()))
        .collect();
    let w = tensors
        .iter_mut()
        .find(|t| t.0 == "critic.2.weight")
        .unwrap();
    w.3[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
    let views: Vec<(String, safetensors::tensor::TensorView)> = tensors
        .iter()
        .map(|(n, d, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(*d, s.clone(), b).unwrap(),
            )
        })
        .collect();
    let bad = good.join("diverged.safetensors");
    std::fs::write(
        &bad,
        safetensors::serialize(views, header.metadata().clone()).unwrap(),
    )
    .unwrap();
    input_error(
        &["eval", "--checkpoint", bad.to_str().unwrap()],
        "tensor 'critic.2.weight' holds a non-finite value at index 1",
    );
}

#[test]
fn map_files_train_and_bad_ones_name_the_line() {
    // A copy of the example maps, deleted after training: the checkpoints
    // carry the maps, so eval and resume still work and give the same result.
    let work = tmp("file-maps-src");
    std::fs::create_dir_all(&work).unwrap();
    let maps = work.join("maps.txt");
    std::fs::copy(
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/two-maps.txt"),
        &maps,
    )
    .unwrap();
    let dir = tmp("file-maps");
    let file = format!("env.map_file=\"{}\"", maps.display());
    train_smoke(&dir, &["--set", "env.map=\"file\"", "--set", &file]);
    let eval = || {
        let o = ok(&[
            "eval",
            "--checkpoint",
            dir.to_str().unwrap(),
            "--episodes",
            "10",
            "--json",
            "--backend",
            "cpu",
        ]);
        let v = stdout_json(&o);
        assert_eq!(v["summary"]["episodes"], 10);
        v["summary"].clone()
    };
    let before = eval();
    std::fs::remove_file(&maps).unwrap();
    assert_eq!(eval(), before);
    ok(&[
        "train",
        "--backend",
        "cpu",
        "--quiet",
        "--resume",
        dir.to_str().unwrap(),
        "--updates",
        "8",
    ]);
    assert!(ckpt(&dir, 8).exists());
    let bad = tmp("bad-maps");
    std::fs::create_dir_all(&bad).unwrap();
    let path = bad.join("maps.txt");
    std::fs::write(&path, "........\n....x...\n").unwrap();
    let set = format!("env.map_file=\"{}\"", path.display());
    input_error(
        &smoke_args(
            &bad.join("run"),
            &["--set", "env.map=\"file\"", "--set", &set],
        ),
        "maps.txt: line 2: 'x' in map 1",
    );
    assert!(!bad.join("run").exists(), "no run directory for bad input");
    input_error(
        &smoke_args(&bad.join("run"), &["--set", "env.map=\"file\""]),
        "env.map = \"file\" needs env.map_file",
    );
    input_error(
        &smoke_args(
            &bad.join("run"),
            &[
                "--set",
                "env.map=\"file\"",
                "--set",
                "env.map_file=\"/no/such/maps.txt\"",
            ],
        ),
        "cannot read env.map_file /no/such/maps.txt",
    );
}

#[test]
fn a_resume_into_a_new_directory_carries_the_metrics_and_leaves_the_source_alone() {
    let src = shared_smoke();
    let before = std::fs::read_to_string(src.join("metrics.csv")).unwrap();
    let new = tmp("resume-new");
    let from = ckpt(src, 4);
    ok(&[
        "train",
        "--backend",
        "cpu",
        "--quiet",
        "--resume",
        from.to_str().unwrap(),
        "--out",
        new.to_str().unwrap(),
        "--updates",
        "8",
    ]);
    // Rows 1..4 from the source, 5..8 from the continued run.
    let rows = metric_rows(&new);
    let updates: Vec<u64> = rows.iter().map(|r| r["update"].as_u64().unwrap()).collect();
    assert_eq!(updates, (1..=8).collect::<Vec<u64>>());
    assert_eq!(&rows[..4], &metric_rows(src)[..4]);
    assert!(ckpt(&new, 8).exists());
    assert_eq!(
        std::fs::read_to_string(src.join("metrics.csv")).unwrap(),
        before
    );
    let summary = summary(&new);
    assert_eq!(
        (summary["preset"].as_str(), summary["updates"].as_u64()),
        (Some("smoke"), Some(8))
    );
    // A new directory that already holds a run is refused.
    input_error(
        &[
            "train",
            "--backend",
            "cpu",
            "--resume",
            from.to_str().unwrap(),
            "--out",
            new.to_str().unwrap(),
            "--updates",
            "9",
        ],
        "already holds a run",
    );
}

#[test]
fn out_of_range_counts_and_ascii_json() {
    let dir = tmp("counts");
    input_error(
        &smoke_args(&dir, &["--updates", "0"]),
        "train.updates = 0 is out of range",
    );
    train_smoke(&dir, &["--updates", "2"]);
    let d = dir.to_str().unwrap();
    input_error(
        &["eval", "--checkpoint", d, "--episodes", "0"],
        "--episodes 0: use 1..=1000000",
    );
    input_error(
        &["eval", "--checkpoint", d, "--episodes", "4000000000"],
        "use 1..=1000000",
    );
    let o = ok(&[
        "render",
        "--checkpoint",
        d,
        "--ascii",
        "--json",
        "--steps",
        "5",
        "--backend",
        "cpu",
    ]);
    let v = stdout_json(&o);
    let text = v["ascii"][0].as_str().unwrap();
    assert_eq!(text.lines().filter(|l| l.len() == 8).count(), 8, "{text}");
}
