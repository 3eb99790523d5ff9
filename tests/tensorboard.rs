//! `run.tensorboard`: the event files `gridnav train` writes, read back with
//! TensorBoard's own reader (`tests/tensorboard_check.py`, in the venv of
//! `scripts/test-venv.sh`) and compared with `metrics.jsonl`, for a run, a
//! population and its agents, and runs resumed past a crash.

mod common;

use common::bin::{ok, smoke_args, tmp};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The Python with the `tensorboard` package that `scripts/test.sh` sets up.
fn python() -> PathBuf {
    match std::env::var_os("GRIDNAV_TEST_PYTHON") {
        Some(p) if !p.is_empty() => PathBuf::from(p),
        _ => panic!(
            "GRIDNAV_TEST_PYTHON is not set: these tests read the event files with TensorBoard's \
             Python reader; run them through `bash scripts/test.sh`, which makes the venv \
             (scripts/test-venv.sh) and sets it"
        ),
    }
}

/// Runs the checker on `dirs`; asserts it passed and checked scalars in each.
fn check(dirs: &[&Path]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tensorboard_check.py");
    let py = python();
    let o = Command::new(&py)
        .arg(&script)
        .args(dirs)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", py.display()));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(lines.len(), dirs.len(), "{stdout}");
    for line in lines {
        let n: usize = line
            .split(": ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("unexpected checker line: {line}"));
        assert!(n > 0, "{line}");
    }
}

fn event_files(dir: &Path) -> Vec<PathBuf> {
    gridnav::out::tensorboard::event_files(dir).expect("readable run directory")
}

/// Removes a run directory's checkpoints after `update`, as a crash after
/// that checkpoint would have left it (metrics rows and events go on past it).
fn crash_after(dir: &Path, update: u32) {
    for e in std::fs::read_dir(dir.join("checkpoints"))
        .unwrap()
        .flatten()
    {
        let name = e.file_name().to_string_lossy().into_owned();
        let u: u32 = name[7..13].parse().unwrap();
        if u > update {
            std::fs::remove_file(e.path()).unwrap();
        }
    }
}

#[test]
fn a_run_logs_every_metric_of_every_update() {
    let out = tmp("tb-single");
    ok(&smoke_args(&out, &[]));
    let files = event_files(&out);
    assert_eq!(files.len(), 1, "{files:?}");
    let name = files[0].file_name().unwrap().to_string_lossy().into_owned();
    assert!(
        name.starts_with("events.out.tfevents.") && name.ends_with(".gridnav"),
        "{name}"
    );
    check(&[&out]);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_population_and_each_agent_are_runs_of_their_own() {
    let out = tmp("tb-population");
    ok(&smoke_args(&out, &["--agents", "2"]));
    let agents = [out.join("agents/agent-0000"), out.join("agents/agent-0001")];
    for d in [&out, &agents[0], &agents[1]] {
        assert_eq!(event_files(d).len(), 1, "{}", d.display());
    }
    // A crash after update 2's checkpoint, then a resume: the events past it go.
    for a in &agents {
        crash_after(a, 2);
    }
    ok(&["train", "--resume", out.to_str().unwrap(), "--quiet"]);
    for d in [&out, &agents[0], &agents[1]] {
        assert_eq!(event_files(d).len(), 2, "{}", d.display());
    }
    check(&[&out, &agents[0], &agents[1]]);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn a_resume_replaces_the_events_past_its_checkpoint() {
    let out = tmp("tb-resume");
    ok(&smoke_args(&out, &[]));
    let ck = out.join("checkpoints/update-000004.safetensors");
    // Into a new directory: it starts with the events so far, the old run keeps all of its.
    let new = tmp("tb-resume-new");
    let (ck_s, new_s) = (ck.to_str().unwrap(), new.to_str().unwrap());
    ok(&["train", "--resume", ck_s, "--out", new_s, "--quiet"]);
    assert_eq!(event_files(&new).len(), 2);
    // In place, from update 4 of 6: updates 5 and 6 of the first session go.
    ok(&["train", "--resume", ck_s, "--quiet"]);
    assert_eq!(event_files(&out).len(), 2);
    check(&[&out, &new]);
    for d in [out, new] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn run_tensorboard_false_writes_no_event_files() {
    let out = tmp("tb-off");
    ok(&smoke_args(&out, &["--set", "run.tensorboard=false"]));
    assert!(out.join("metrics.jsonl").is_file());
    assert!(event_files(&out).is_empty());
    std::fs::remove_dir_all(&out).unwrap();
}
