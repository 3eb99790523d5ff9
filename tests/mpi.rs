//! `mpirun -n R gridnav train` (feature `mpi`): R ranks training one agent
//! on `train.shards = 4` give the single-process 4-shard run's bits (final
//! checkpoint and metrics) on the CPU backend and on lavapipe; a rank killed
//! mid-run, then `--resume` on another rank count, ends where an
//! uninterrupted run ends; bad input gets one line from rank 0. Loopback
//! only; every mpirun is bounded in time. Needs `scripts/install-deps.sh --mpi`.
#![cfg(feature = "mpi")]

mod common;
use common::bin::{stderr_lines, tmp};
use gridnav::learn::checkpoint::Checkpoint;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const GRIDNAV: &str = env!("CARGO_BIN_EXE_gridnav");

/// 12 envs in 4 shards of 3 (odd), 16 steps: 48 samples a shard, 4 slices
/// of 12; 8-8 networks, which each lavapipe rank compiles far faster than the
/// default's 32-32.
const CONFIG: &[&str] = &[
    "--set",
    "agent.hidden=[8, 8]",
    "--set",
    "env.width=7",
    "--set",
    "env.height=9",
    "--set",
    "env.map=\"random\"",
    "--set",
    "env.max_steps=20",
    "--set",
    "train.num_envs=12",
    "--set",
    "train.rollout_len=16",
    "--set",
    "train.epochs=2",
    "--set",
    "train.minibatches=4",
    "--set",
    "train.shards=4",
    "--set",
    "run.checkpoint_every=3",
    "--set",
    "run.tensorboard=false",
];

/// mpirun on loopback, as root too, with more ranks than cores allowed.
fn mpirun(ranks: usize) -> Command {
    let mut c = Command::new("mpirun");
    c.env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .args(["--oversubscribe", "--mca", "btl", "self,vader,tcp"])
        .args(["--mca", "btl_tcp_if_include", "lo"])
        .args(["--mca", "oob_tcp_if_include", "lo"])
        .args(["-n", &ranks.to_string(), GRIDNAV]);
    c
}

/// Runs `c` to its end, failing the test after `secs` seconds.
fn bounded(mut c: Command, secs: u64) -> Output {
    let mut child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("mpirun (scripts/install-deps.sh --mpi installs it)");
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(secs) {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!("{c:?} ran past {secs} s: {:?}", stderr_lines(&o));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

/// Bigger, for a run that is still going when a rank is killed: 257 envs a shard.
const LONGER: &[&str] = &[
    "--set",
    "train.num_envs=1028",
    "--set",
    "train.rollout_len=32",
];

fn train_args<'a>(backend: &'a str, updates: &'a str, out: &'a Path) -> Vec<&'a str> {
    let mut a = vec![
        "train",
        "--backend",
        backend,
        "--updates",
        updates,
        "--quiet",
    ];
    a.extend(CONFIG);
    if updates.len() > 1 {
        a.extend(LONGER);
    }
    a.extend(["--out", out.to_str().unwrap()]);
    a
}

fn succeed(c: Command, secs: u64) -> Output {
    let o = bounded(c, secs);
    assert!(o.status.success(), "{:?}", stderr_lines(&o));
    o
}

/// The run directory's checkpoint of `update` and its metrics without `sps`.
fn result(dir: &Path, update: u32) -> (Checkpoint, Vec<String>) {
    let ck = dir.join(format!("checkpoints/update-{update:06}.safetensors"));
    // Compared as loaded: the file's metadata order is a hash map's.
    let ck = Checkpoint::load(&ck).unwrap_or_else(|e| panic!("{}: {e:#}", ck.display()));
    let csv = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    let sps = csv
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "sps")
        .unwrap();
    let rows = csv
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.remove(sps);
            f.join(",")
        })
        .collect();
    (ck, rows)
}

/// The single-process 4-shard run (no MPI).
fn reference(backend: &str, updates: &str, out: &Path) -> (Checkpoint, Vec<String>) {
    let mut c = Command::new(GRIDNAV);
    c.args(train_args(backend, updates, out));
    succeed(c, 300);
    result(out, updates.parse().unwrap())
}

fn ranks_match_the_single_process(backend: &str, secs: u64) {
    let want = reference(backend, "4", &tmp(&format!("{backend}-ref")));
    assert_eq!(want.1.len(), 5, "a header and 4 updates");
    for ranks in [1, 2, 4] {
        let out = tmp(&format!("{backend}-n{ranks}"));
        let mut c = mpirun(ranks);
        c.args(train_args(backend, "4", &out));
        succeed(c, secs);
        let got = result(&out, 4);
        assert!(
            got.1 == want.1,
            "mpirun -n {ranks} metrics: {:?} vs {:?}",
            got.1,
            want.1
        );
        assert!(
            got.0 == want.0,
            "mpirun -n {ranks}: the final checkpoint differs"
        );
    }
}

#[test]
fn ranks_give_the_single_process_bits_on_the_cpu_backend() {
    ranks_match_the_single_process("cpu", 120);
}

#[test]
fn ranks_give_the_single_process_bits_on_lavapipe() {
    ranks_match_the_single_process("vulkan", 300);
}

/// The pid of rank `rank` of the mpirun writing `out`.
fn rank_pid(out: &Path, rank: usize) -> Option<u32> {
    let want_env = format!("OMPI_COMM_WORLD_RANK={rank}");
    let want_arg = out.to_str().unwrap().to_string();
    for e in std::fs::read_dir("/proc").ok()? {
        let path = e.ok()?.path();
        let Some(pid) = path.file_name()?.to_str()?.parse::<u32>().ok() else {
            continue;
        };
        let (Ok(cmd), Ok(env)) = (
            std::fs::read(path.join("cmdline")),
            std::fs::read(path.join("environ")),
        ) else {
            continue;
        };
        let has = |bytes: &[u8], s: &str| bytes.split(|b| *b == 0).any(|a| a == s.as_bytes());
        if has(&cmd, GRIDNAV) && has(&cmd, &want_arg) && has(&env, &want_env) {
            return Some(pid);
        }
    }
    None
}

#[test]
fn a_killed_rank_then_resume_on_other_ranks_matches_an_uninterrupted_run() {
    // Long enough to be killed mid-run on a loaded 2-core machine.
    let updates = "30";
    let want = reference("cpu", updates, &tmp("kill-ref"));
    let out = tmp("kill");
    let mut c = mpirun(2);
    c.args(train_args("cpu", updates, &out));
    let mut child = c
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let third = out.join("checkpoints/update-000003.safetensors");
    while !third.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "no checkpoint at update 3"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before update 3"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    let pid = rank_pid(&out, 1).expect("rank 1's process");
    assert!(Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap()
        .success());
    let o = child.wait_with_output().unwrap();
    let lines = stderr_lines(&o);
    assert!(!o.status.success(), "{lines:?}");
    assert!(
        lines
            .iter()
            .any(|l| l.contains("rank 1") && l.contains("signal 9")),
        "mpirun names the dead rank: {lines:?}"
    );
    let (ck, _) = result(&out, 3);
    assert_eq!(ck.env_state.len(), 1028, "rank 0 saves every shard's envs");
    assert!(
        !out.join(format!("checkpoints/update-{:06}.safetensors", 30))
            .exists(),
        "the kill came after the run ended"
    );
    // Relaunched on 4 ranks: any rank count dividing train.shards resumes.
    let mut c = mpirun(4);
    c.args(["train", "--resume", out.to_str().unwrap(), "--quiet"]);
    succeed(c, 300);
    let got = result(&out, 30);
    assert!(
        got.0 == want.0,
        "the resumed run's final checkpoint differs"
    );
    assert!(got.1 == want.1, "metrics: {:?} vs {:?}", got.1, want.1);
}

/// Non-zero exit and exactly one `error:` line naming `needle`, and no run directory.
fn one_error(o: &Output, needle: &str, out: &Path) {
    let lines = stderr_lines(o);
    assert!(!o.status.success(), "{lines:?}");
    let errors: Vec<&String> = lines.iter().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(errors.len(), 1, "one error line: {lines:?}");
    assert!(errors[0].contains(needle), "{lines:?}");
    assert!(!lines.iter().any(|l| l.contains("panicked")), "{lines:?}");
    assert!(!out.exists(), "{} was made", out.display());
}

#[test]
fn bad_input_gets_one_line_from_rank_0() {
    // 4 shards do not split over 3 ranks.
    let out = tmp("bad-ranks");
    let mut c = mpirun(3);
    c.args(train_args("cpu", "2", &out));
    one_error(
        &bounded(c, 60),
        "train.shards = 4 does not split over 3 MPI ranks",
        &out,
    );

    // More shards than envs.
    let out = tmp("bad-shards");
    let mut c = mpirun(2);
    c.args(train_args("cpu", "2", &out));
    c.args(["--set", "train.shards=16"]);
    one_error(&bounded(c, 60), "train.shards", &out);

    // Ranks started with other configs (MPMD: rank 1 has another seed).
    let out = tmp("bad-config");
    let mut c = mpirun(1);
    c.args(train_args("cpu", "2", &out));
    c.args([":", "-n", "1", GRIDNAV]);
    c.args(train_args("cpu", "2", &out));
    c.args(["--seed", "7"]);
    one_error(
        &bounded(c, 60),
        "MPI rank 1's config differs from rank 0's",
        &out,
    );
}
