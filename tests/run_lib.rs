//! The library's `Run` driven as a library user would, through start,
//! steps, a stop (what Ctrl-C sets), resume and finish, against the run
//! directory `gridnav train` writes for the same config.

mod common;
use common::bin::*;
use gridnav::backend::{self, Opened};
use gridnav::checkpoint::Checkpoint;
use gridnav::config::Config;
use gridnav::gpu::adapter::{AdapterRequest, BackendChoice};
use gridnav::run::{Plan, Run, RunError, RunSummary, Status};
use std::path::Path;
use std::sync::atomic::Ordering;

fn cpu() -> Opened {
    let req = AdapterRequest {
        backend: BackendChoice::Cpu,
        name: None,
    };
    backend::open(&req).expect("the CPU backend")
}

fn checkpoint_files(dir: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names
}

fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{}/{name}: {e}", dir.display()))
}

/// `metrics.csv` without its wall-clock `sps` column.
fn csv_without_sps(dir: &Path) -> Vec<String> {
    let text = String::from_utf8(read(dir, "metrics.csv")).unwrap();
    let col = text
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "sps")
        .unwrap();
    text.lines()
        .map(|l| {
            let mut cells: Vec<&str> = l.split(',').collect();
            cells.remove(col);
            cells.join(",")
        })
        .collect()
}

/// A summary without what depends on the clock, the directory or the session.
fn comparable(mut s: RunSummary) -> RunSummary {
    s.wall_time_s = None;
    s.sps = None;
    s.checkpoint = None;
    s.resumed_from_update = None;
    if let Some(m) = &mut s.final_metrics {
        m.sps = 0.0;
    }
    s
}

#[test]
fn a_library_run_stopped_and_resumed_writes_what_gridnav_train_writes() {
    let (cli_dir, lib_dir) = (tmp("run-lib-cli"), tmp("run-lib-lib"));
    ok(&smoke_args(&cli_dir, &[]));
    let cfg = Config::preset("smoke").unwrap();
    assert_eq!(cfg.train.updates, 6);
    assert_eq!(cfg.run.checkpoint_every, 2);

    // Start, three updates, then a stop request during the third.
    let plan = Plan::new(cfg.clone(), "smoke", Some(lib_dir.clone())).unwrap();
    let mut run = Run::start(plan, cpu()).unwrap();
    assert_eq!((run.start_update(), run.total_updates()), (0, 6));
    for u in 1..=3 {
        assert!(!run.is_finished());
        if u == 3 {
            run.stop_flag().store(true, Ordering::SeqCst);
        }
        let step = run.step().unwrap();
        assert_eq!(step.metrics.update, u);
        // The cadence checkpoints update 2; the stop checkpoints update 3.
        assert_eq!(step.checkpoint.is_some(), u >= 2, "update {u}");
    }
    assert!(run.is_finished());
    assert!(matches!(run.step(), Err(RunError::Input(_))));
    let stopped = run.finish().unwrap();
    assert_eq!(stopped.status, Status::Interrupted);
    assert_eq!(stopped.updates, 3);
    assert_eq!(summary(&lib_dir)["status"], "interrupted");

    // Resume from the directory and run to the end.
    let plan = Plan::resume(&lib_dir, None, None).unwrap();
    let mut run = Run::start(plan, cpu()).unwrap();
    assert_eq!(run.start_update(), 3);
    let mut updates = Vec::new();
    while !run.is_finished() {
        updates.push(run.step().unwrap().metrics.update);
    }
    assert_eq!(updates, [4, 5, 6]);
    let done = run.finish().unwrap();
    assert_eq!(done.status, Status::Completed);
    assert_eq!(done.resumed_from_update, Some(3));

    // The same directory contents as the uninterrupted CLI run.
    assert_eq!(read(&lib_dir, "config.toml"), read(&cli_dir, "config.toml"));
    assert_eq!(metric_rows(&lib_dir), metric_rows(&cli_dir));
    assert_eq!(csv_without_sps(&lib_dir), csv_without_sps(&cli_dir));
    assert_eq!(read(&lib_dir, "curve.png"), read(&cli_dir, "curve.png"));
    // keep_checkpoints = 3: the stop's update 3 stands in for the cadence's 2.
    assert_eq!(
        checkpoint_files(&cli_dir),
        [
            "update-000002.safetensors",
            "update-000004.safetensors",
            "update-000006.safetensors"
        ]
    );
    assert_eq!(
        checkpoint_files(&lib_dir),
        [
            "update-000003.safetensors",
            "update-000004.safetensors",
            "update-000006.safetensors"
        ]
    );
    // Compared as checkpoints: the safetensors metadata is a map whose order varies.
    for name in ["update-000004.safetensors", "update-000006.safetensors"] {
        let load = |d: &Path| Checkpoint::load(&d.join("checkpoints").join(name)).unwrap();
        assert!(load(&lib_dir) == load(&cli_dir), "{name} differs");
    }
    let lib = RunSummary::read(&lib_dir.join("summary.json")).unwrap();
    let cli = RunSummary::read(&cli_dir.join("summary.json")).unwrap();
    assert_eq!(lib, done);
    assert_eq!(comparable(lib), comparable(cli));
}

#[test]
fn a_run_that_cannot_start_leaves_no_directory() {
    let dir = tmp("run-lib-bad");
    let mut cfg = Config::preset("smoke").unwrap();
    cfg.train.num_envs = 0;
    assert!(matches!(
        Plan::new(cfg, "smoke", Some(dir.clone())),
        Err(RunError::Input(_))
    ));
    // A resume of nothing is the caller's input too.
    assert!(matches!(
        Plan::resume(&dir, None, None),
        Err(RunError::Input(_))
    ));
    assert!(!dir.exists());
}

#[test]
fn summaries_of_another_schema_are_refused() {
    let dir = tmp("run-lib-schema");
    ok(&smoke_args(&dir, &[]));
    let path = dir.join("summary.json");
    let mut v = summary(&dir);
    assert_eq!(v["schema_version"], gridnav::run::SCHEMA_VERSION);
    v["schema_version"] = 99.into();
    std::fs::write(&path, v.to_string()).unwrap();
    let e = RunSummary::read(&path).unwrap_err().to_string();
    assert!(e.contains("schema 99"), "{e}");
}
