//! Running the real `gridnav` binary: temp directories, captured output,
//! the one-line error contract.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A fresh, empty path under the temp dir, unique to this test process.
pub fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gridnav-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

pub fn gridnav(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .args(args)
        .output()
        .expect("run gridnav")
}

/// stderr without Mesa's harmless XDG_RUNTIME_DIR warnings.
pub fn stderr_lines(o: &Output) -> Vec<String> {
    String::from_utf8_lossy(&o.stderr)
        .lines()
        .filter(|l| !l.contains("XDG_RUNTIME_DIR"))
        .map(String::from)
        .collect()
}

/// Runs and asserts success.
pub fn ok(args: &[&str]) -> Output {
    let o = gridnav(args);
    assert!(o.status.success(), "{args:?}: {:?}", stderr_lines(&o));
    o
}

/// Asserts exit code 2 and exactly one stderr line, `error: ...needle...`.
pub fn input_error(args: &[&str], needle: &str) {
    let o = gridnav(args);
    let lines = stderr_lines(&o);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {lines:?}");
    assert_eq!(lines.len(), 1, "{args:?}: expected one line, got {lines:?}");
    assert!(
        lines[0].starts_with("error: ") && lines[0].contains(needle),
        "{args:?}: {lines:?}"
    );
    assert!(!lines[0].contains("panicked"));
}

/// Small runs, with the paper's 8-8 networks: these tests are about the
/// output, and the default's 32-32 cost lavapipe about 4x per update.
pub const SMALL: [&str; 10] = [
    "--set",
    "train.num_envs=64",
    "--set",
    "train.rollout_len=16",
    "--set",
    "env.width=8",
    "--set",
    "env.height=8",
    "--set",
    "agent.hidden=[8, 8]",
];

/// `train --preset smoke --backend cpu --quiet --out OUT` and `extra`.
pub fn smoke_args<'a>(out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["train", "--preset", "smoke", "--backend", "cpu", "--quiet"];
    args.extend(["--out", out.to_str().expect("utf-8 temp path")]);
    args.extend(extra);
    args
}

/// The one JSON object a `--json` command printed.
pub fn stdout_json(o: &Output) -> serde_json::Value {
    serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim())
        .expect("one JSON object on stdout")
}

/// A run directory's `metrics.jsonl` rows without the wall-clock rate (`sps`).
pub fn metric_rows(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).expect("a JSON row");
            v.as_object_mut().expect("an object").remove("sps");
            v
        })
        .collect()
}

/// A run directory's `summary.json`.
pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"))
        .expect("summary.json is JSON")
}
