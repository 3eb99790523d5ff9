//! The library's `Run` driven as a library user would, through start,
//! steps, a stop (what Ctrl-C sets), resume and finish, against the run
//! directory `gridnav train` writes for the same config.

mod common;
use common::bin::*;
use gridnav::config::Config;
use gridnav::device::{self, Opened};
use gridnav::gpu::adapter::{AdapterRequest, BackendChoice};
use gridnav::learn::checkpoint::Checkpoint;
use gridnav::run::dir::RunDir;
use gridnav::run::{Plan, Run, RunSummary, Status};
use gridnav::Error;
use std::path::Path;
use std::sync::atomic::Ordering;

fn cpu() -> Opened {
    let req = AdapterRequest {
        backend: BackendChoice::Cpu,
        ..Default::default()
    };
    device::open(&req).expect("the CPU backend")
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
    assert!(matches!(run.step(), Err(Error::Input(_))));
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
    // A bad config does not become a checked one, so it never reaches a plan.
    let mut bad = Config::preset("smoke").unwrap().into_config();
    bad.train.num_envs = 0;
    assert_eq!(bad.check().unwrap_err().kind(), gridnav::ErrorKind::Input);
    // A map file that is not there is refused before the directory is made.
    let cfg = Config::preset("smoke")
        .unwrap()
        .with_overrides(&[
            "env.map=\"file\"".into(),
            format!(
                "env.map_file=\"{}\"",
                dir.join("no-such-maps.txt").display()
            ),
        ])
        .unwrap();
    assert!(matches!(
        Plan::new(cfg, "smoke", Some(dir.clone())),
        Err(Error::Input(_))
    ));
    // A resume of nothing is the caller's input too.
    assert!(matches!(
        Plan::resume(&dir, None, None),
        Err(Error::Input(_))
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

/// Runs `plan` to its end; its metrics without the wall-clock `sps`.
fn run_to_end(plan: Plan) -> (Vec<gridnav::out::metrics::Metrics>, Run) {
    let mut run = Run::start(plan, cpu()).unwrap();
    let mut rows = Vec::new();
    while !run.is_finished() {
        let mut m = run.step().unwrap().metrics;
        m.sps = 0.0;
        rows.push(m);
    }
    (rows, run)
}

fn last_params(dir: &Path) -> Vec<f32> {
    let (_, path) = RunDir {
        path: dir.to_path_buf(),
    }
    .checkpoints()
    .pop()
    .unwrap();
    Checkpoint::load(&path).unwrap().params
}

#[test]
fn a_forced_checkpoint_between_cadence_updates_resumes_bit_for_bit() {
    let (whole_dir, cut_dir, more_dir) = (
        tmp("run-lib-now-whole"),
        tmp("run-lib-now-cut"),
        tmp("run-lib-now-more"),
    );
    // checkpoint_every = 2 over 7 updates: update 3 has no checkpoint of its own.
    let cfg = Config::preset("smoke")
        .unwrap()
        .with_overrides(&["train.updates=7".into()])
        .unwrap();
    assert_eq!(cfg.run.checkpoint_every, 2);
    let (whole, done) =
        run_to_end(Plan::new(cfg.clone(), "smoke", Some(whole_dir.clone())).unwrap());
    done.finish().unwrap();

    let mut run = Run::start(
        Plan::new(cfg, "smoke", Some(cut_dir.clone())).unwrap(),
        cpu(),
    )
    .unwrap();
    assert!(matches!(run.checkpoint_now(), Err(Error::Input(_))));
    for _ in 0..3 {
        run.step().unwrap();
    }
    let path = run.checkpoint_now().unwrap();
    assert!(
        path.ends_with("checkpoints/update-000003.safetensors"),
        "{path}"
    );
    // Asking again at the same update gives the same file, not a second write.
    assert_eq!(run.checkpoint_now().unwrap(), path);
    let forced = Checkpoint::load(Path::new(&path)).unwrap();
    assert_eq!(forced.update, 3);
    // keep_checkpoints = 3 prunes it by the end: keep a copy.
    let kept = tmp("run-lib-now-kept.safetensors");
    std::fs::copy(&path, &kept).unwrap();
    // The forced checkpoint does not disturb the run that wrote it.
    let mut rest = Vec::new();
    while !run.is_finished() {
        let mut m = run.step().unwrap().metrics;
        m.sps = 0.0;
        rest.push(m);
    }
    run.finish().unwrap();
    assert_eq!(rest, whole[3..]);
    assert_eq!(last_params(&cut_dir), last_params(&whole_dir));

    // A resume from it, into a new directory, gives the uninterrupted bits.
    let plan = Plan::resume(&kept, Some(more_dir.clone()), None).unwrap();
    let mut run = Run::start(plan, cpu()).unwrap();
    // Forced before any update of its own, it lands in its own directory.
    let own = run.checkpoint_now().unwrap();
    assert_eq!(
        Path::new(&own),
        more_dir.join("checkpoints/update-000003.safetensors")
    );
    assert!(Checkpoint::load(Path::new(&own)).unwrap() == forced);
    drop(run);
    let plan = Plan::resume(&more_dir, None, None).unwrap();
    let (resumed, run) = run_to_end(plan);
    assert_eq!(run.start_update(), 3);
    run.finish().unwrap();
    assert_eq!(resumed, whole[3..]);
    assert_eq!(last_params(&more_dir), last_params(&whole_dir));
}

#[test]
fn a_population_forces_every_agents_checkpoint() {
    let (whole_dir, cut_dir, more_dir) = (
        tmp("run-lib-now-pop-whole"),
        tmp("run-lib-now-pop-cut"),
        tmp("run-lib-now-pop-more"),
    );
    let cfg = Config::preset("smoke")
        .unwrap()
        .with_overrides(&[
            "train.updates=5".into(),
            "population.agents=3".into(),
            "train.num_envs=33".into(),
            "population.sweep=[\"train.lr=0.01,0.003,0.001\"]".into(),
        ])
        .unwrap();
    let (whole, done) = run_to_end(Plan::new(cfg.clone(), "pop", Some(whole_dir.clone())).unwrap());
    done.finish().unwrap();
    let mut run = Run::start(Plan::new(cfg, "pop", Some(cut_dir.clone())).unwrap(), cpu()).unwrap();
    run.step().unwrap();
    let glob = run.checkpoint_now().unwrap();
    assert!(
        glob.ends_with("agents/agent-*/checkpoints/update-000001.safetensors"),
        "{glob}"
    );
    for k in 0..3 {
        let p = cut_dir.join(format!(
            "agents/agent-{k:04}/checkpoints/update-000001.safetensors"
        ));
        assert_eq!(Checkpoint::load(&p).unwrap().update, 1, "{}", p.display());
    }
    drop(run);
    // The population resumes from update 1, its newest common checkpoint.
    let plan = Plan::resume(&cut_dir, Some(more_dir.clone()), None).unwrap();
    let (resumed, run) = run_to_end(plan);
    run.finish().unwrap();
    assert_eq!(resumed, whole[1..]);
    for k in 0..3 {
        let agent = |d: &Path| d.join(format!("agents/agent-{k:04}"));
        assert_eq!(
            last_params(&agent(&more_dir)),
            last_params(&agent(&whole_dir))
        );
    }
}

#[test]
fn a_resume_changes_only_the_learning_settings() {
    let (src, same_dir, changed_dir) = (
        tmp("run-lib-change-src"),
        tmp("run-lib-change-same"),
        tmp("run-lib-change-new"),
    );
    let cfg = Config::preset("smoke").unwrap();
    let mut run = Run::start(
        Plan::new(cfg.clone(), "smoke", Some(src.clone())).unwrap(),
        cpu(),
    )
    .unwrap();
    for _ in 0..2 {
        run.step().unwrap();
    }
    let ck = run.checkpoint_now().unwrap();
    drop(run);
    let ck = Path::new(&ck);

    // Setting a key to the value it has changes nothing.
    let plan = Plan::resume(ck, Some(same_dir.clone()), None)
        .unwrap()
        .with_changes(&[format!("train.lr={}", cfg.train.lr)])
        .unwrap();
    let (same, _) = run_to_end(plan);
    let plan = Plan::resume(ck, Some(tmp("run-lib-change-plain")), None).unwrap();
    let (plain, _) = run_to_end(plan);
    assert_eq!(same, plain);

    let sets = [
        "train.lr=0.003".to_string(),
        "train.ent_coef=0.05".into(),
        "train.clip_coef=0.1".into(),
    ];
    let plan = Plan::resume(ck, Some(changed_dir.clone()), None)
        .unwrap()
        .with_changes(&sets)
        .unwrap();
    assert_eq!(plan.config().train.lr, 0.003);
    let (changed, run) = run_to_end(plan);
    let c = &run.config().train;
    assert_eq!((c.lr, c.ent_coef, c.clip_coef), (0.003, 0.05, 0.1));
    // Update 3 of 6 with linear annealing: lr (1 - 2/6).
    assert_eq!(changed[0].update, 3);
    assert!(
        (changed[0].lr - 0.003 * (1.0 - 2.0 / 6.0)).abs() < 1e-12,
        "{}",
        changed[0].lr
    );
    assert_eq!(changed[0].env_steps, plain[0].env_steps);
    assert_ne!(changed[0].actor_loss, plain[0].actor_loss);
    run.finish().unwrap();
    let saved =
        Checkpoint::load(&changed_dir.join("checkpoints/update-000006.safetensors")).unwrap();
    assert_eq!(saved.config.train.lr, 0.003);

    let refused = |sets: &[&str], needle: &str| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        match Plan::resume(ck, Some(tmp("run-lib-change-bad")), None)
            .unwrap()
            .with_changes(&sets)
        {
            Err(Error::Input(e)) => assert!(format!("{e:#}").contains(needle), "{e:#}"),
            Err(e) => panic!("{e} is not the caller's input"),
            Ok(_) => panic!("{sets:?} was taken"),
        }
    };
    refused(&["env.width=9"], "'env.width' cannot change on a resume");
    refused(&["train.num_envs=32"], "only train.lr, train.ent_coef");
    refused(&["train.lr=-1"], "train.lr");
    let new_run = Plan::new(cfg, "smoke", None).unwrap().with_changes(&sets);
    assert!(matches!(new_run, Err(Error::Input(_))));
}
