//! The results matrix: what gridnav computes, held bit for bit.
//!
//! Each entry runs the real binary on a small config and hashes what it
//! computed: every tensor of the final checkpoint (names, shapes and bytes;
//! not the metadata, which names paths and times) and every metric but the
//! wall-clock ones. `tests/data/matrix-*.txt` hold the hashes; a change that
//! moves code without changing results leaves every line as it is. After a
//! change that alters results on purpose, rewrite the file with
//! `GRIDNAV_MATRIX_WRITE=1 cargo test --release --test matrix` and say why in
//! the commit. The MPI test holds `mpirun` to the `shards` entry's run
//! (tests/mpi.rs) and the Python package's first 1000 observations are held
//! the same way (python/tests/test_matrix.py).

mod common;
use common::bin::{ok, stdout_json, tmp};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The golden hashes of one test, `tests/data/matrix-NAME.txt`.
fn golden(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("tests/data/matrix-{name}.txt"))
}

/// FNV-1a, 64 bits: enough to see any change, no dependency.
struct Fnv(u64);

impl Fnv {
    fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }
    fn bytes(&mut self, b: &[u8]) -> &mut Self {
        for &x in b {
            self.0 = (self.0 ^ x as u64).wrapping_mul(0x0100_0000_01b3);
        }
        self
    }
}

/// Every tensor of a safetensors file, in name order: name, dtype, shape, bytes.
fn tensors_hash(file: &Path) -> u64 {
    let raw = std::fs::read(file).expect("checkpoint");
    let n = u64::from_le_bytes(raw[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&raw[8..8 + n]).expect("header");
    let data = &raw[8 + n..];
    let mut h = Fnv::new();
    let map = header.as_object().expect("header object");
    let mut names: Vec<&String> = map.keys().filter(|k| *k != "__metadata__").collect();
    names.sort();
    for name in names {
        let t = &map[name];
        let off = t["data_offsets"].as_array().unwrap();
        let (a, b) = (
            off[0].as_u64().unwrap() as usize,
            off[1].as_u64().unwrap() as usize,
        );
        h.bytes(name.as_bytes())
            .bytes(t["dtype"].to_string().as_bytes())
            .bytes(t["shape"].to_string().as_bytes())
            .bytes(&data[a..b]);
    }
    h.0
}

/// A JSON value without its wall-clock fields, hashed in its canonical text
/// (serde_json sorts object keys).
fn json_hash(mut v: serde_json::Value) -> u64 {
    strip_clock(&mut v);
    Fnv::new().bytes(v.to_string().as_bytes()).0
}

fn strip_clock(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            for k in ["sps", "wall_time_s", "checkpoint", "engine", "elapsed_s"] {
                m.remove(k);
            }
            m.values_mut().for_each(strip_clock);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_clock),
        _ => {}
    }
}

/// A run directory's metrics, every row, without the clock.
fn metrics_hash(dir: &Path) -> u64 {
    let rows: Vec<serde_json::Value> = std::fs::read_to_string(dir.join("metrics.jsonl"))
        .expect("metrics.jsonl")
        .lines()
        .map(|l| serde_json::from_str(l).expect("a JSON row"))
        .collect();
    json_hash(serde_json::Value::Array(rows))
}

/// The newest checkpoint under `dir` (recursively, for a population's agents).
fn checkpoints(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "safetensors") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// Trains `extra` on `backend` into a fresh dir: `name weights metrics`.
fn train(rows: &mut String, name: &str, backend: &str, extra: &[&str]) -> PathBuf {
    let out = tmp(&format!("matrix-{name}"));
    let mut args = vec![
        "train",
        "--preset",
        "smoke",
        "--backend",
        backend,
        "--quiet",
    ];
    args.extend(["--out", out.to_str().unwrap()]);
    args.extend(extra);
    ok(&args);
    record(rows, name, &out);
    out
}

fn record(rows: &mut String, name: &str, out: &Path) {
    let mut w = Fnv::new();
    for c in checkpoints(out) {
        let rel = c.strip_prefix(out).unwrap().to_string_lossy().into_owned();
        w.bytes(rel.as_bytes())
            .bytes(&tensors_hash(&c).to_le_bytes());
    }
    writeln!(
        rows,
        "{name} weights {:016x} metrics {:016x}",
        w.0,
        metrics_hash(out)
    )
    .unwrap();
}

fn eval(rows: &mut String, name: &str, backend: &str, run: &Path) {
    let o = ok(&[
        "eval",
        "--backend",
        backend,
        "--checkpoint",
        run.to_str().unwrap(),
        "--json",
        "--quiet",
    ]);
    writeln!(rows, "{name} result {:016x}", json_hash(stdout_json(&o))).unwrap();
}

fn compare(rows: String, name: &str) {
    if std::env::var_os("GRIDNAV_MATRIX_WRITE").is_some() {
        std::fs::write(golden(name), &rows).expect("write the matrix");
        return;
    }
    let golden = std::fs::read_to_string(golden(name)).expect("the matrix's golden file");
    let want: Vec<&str> = golden.lines().collect();
    let got: Vec<&str> = rows.lines().collect();
    let diff: Vec<String> = want
        .iter()
        .zip(&got)
        .filter(|(a, b)| a != b)
        .map(|(a, b)| format!("  want {a}\n  got  {b}"))
        .collect();
    assert!(
        diff.is_empty() && want.len() == got.len(),
        "results changed:\n{}\nwhole matrix now:\n{rows}",
        diff.join("\n")
    );
}

const MAPS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/two-maps.txt");

/// The CPU backend: train, eval, a population, a resume, a map file,
/// turtlebot, sharded (the MPI reference), a2c, the default 32-32 network.
#[test]
fn cpu_results_are_unchanged() {
    let mut rows = String::new();
    let run = train(&mut rows, "cpu-train", "cpu", &["--updates", "3"]);
    eval(&mut rows, "cpu-eval", "cpu", &run);
    train(
        &mut rows,
        "cpu-population",
        "cpu",
        &[
            "--updates",
            "2",
            "--agents",
            "2",
            "--sweep",
            "train.lr=0.01,0.003",
        ],
    );
    // A resume: 2 updates, then on to 4 from the newest checkpoint.
    let resumed = train(&mut rows, "cpu-resume-first", "cpu", &["--updates", "2"]);
    ok(&[
        "train",
        "--backend",
        "cpu",
        "--quiet",
        "--resume",
        resumed.to_str().unwrap(),
        "--updates",
        "4",
    ]);
    record(&mut rows, "cpu-resume-then", &resumed);
    let map_set = format!("env.map_file=\"{MAPS}\"");
    train(
        &mut rows,
        "cpu-mapfile",
        "cpu",
        &[
            "--updates",
            "2",
            "--set",
            "env.map=\"file\"",
            "--set",
            &map_set,
        ],
    );
    let turtle = train(
        &mut rows,
        "cpu-turtlebot",
        "cpu",
        &["--updates", "2", "--set", "env.dynamics=\"turtlebot\""],
    );
    eval(&mut rows, "cpu-turtlebot-eval", "cpu", &turtle);
    train(
        &mut rows,
        "cpu-shards",
        "cpu",
        &[
            "--updates",
            "2",
            "--set",
            "train.num_envs=12",
            "--set",
            "train.shards=4",
        ],
    );
    train(
        &mut rows,
        "cpu-a2c",
        "cpu",
        &["--updates", "2", "--set", "train.algo=\"a2c\""],
    );
    train(
        &mut rows,
        "cpu-32-32",
        "cpu",
        &["--updates", "2", "--set", "agent.hidden=[32, 32]"],
    );
    compare(rows, "cpu");
}

/// The Vulkan adapter the lavapipe entries were recorded on, as `gridnav
/// adapters` names it. llvmpipe compiles the kernels for its host's vector
/// width (the "256 bits" of its name), so on another width the floats may
/// round otherwise, and its entries are held to this adapter only.
const RECORDED_ON: &str = "llvmpipe (LLVM 15.0.6, 256 bits)";

/// The first Vulkan adapter's name.
fn vulkan_adapter() -> String {
    let o = ok(&["adapters", "--json"]);
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .find(|v| v["backend"] == "vulkan")
        .and_then(|v| v["name"].as_str().map(String::from))
        .expect("a Vulkan adapter (lavapipe): apt-get install mesa-vulkan-drivers")
}

fn lavapipe_rows(tag: &str) -> String {
    let mut rows = String::new();
    let run = train(
        &mut rows,
        &format!("vk-train{tag}"),
        "vulkan",
        &["--updates", "2"],
    );
    eval(&mut rows, &format!("vk-eval{tag}"), "vulkan", &run);
    train(
        &mut rows,
        &format!("vk-population{tag}"),
        "vulkan",
        &["--updates", "1", "--agents", "2"],
    );
    train(
        &mut rows,
        &format!("vk-turtlebot{tag}"),
        "vulkan",
        &["--updates", "1", "--set", "env.dynamics=\"turtlebot\""],
    );
    rows
}

/// lavapipe (Vulkan): train, eval, a population, turtlebot. Its own hashes:
/// the GPU agrees with the CPU twins within a tolerance, not to the bit. On
/// an adapter other than [`RECORDED_ON`] the hashes cannot be the recorded
/// ones; there the entries must at least be the same bits run after run.
#[test]
fn lavapipe_results_are_unchanged() {
    let adapter = vulkan_adapter();
    let rows = lavapipe_rows("");
    if adapter == RECORDED_ON || std::env::var_os("GRIDNAV_MATRIX_WRITE").is_some() {
        compare(rows, "lavapipe");
    } else {
        eprintln!("matrix: {adapter} is not {RECORDED_ON}: checking lavapipe's entries repeat");
        let again = lavapipe_rows("");
        assert_eq!(
            rows, again,
            "lavapipe's results differ between two runs on {adapter}"
        );
    }
}
