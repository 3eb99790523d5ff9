//! One adapter numbering: `gridnav adapters` (text and `--json`) lists
//! every adapter at the index `--adapter-index` and `GRIDNAV_ADAPTER_INDEX`
//! open, and the library's list (`gridnav::gpu::adapter::list`, which
//! Python's `gridnav.adapters()` gives) is the same list. Each listed index
//! is opened through the CLI and the run's summary names that adapter.

mod common;
use common::bin::*;
use gridnav::device::{self, AdapterRequest, BackendChoice};
use gridnav::ErrorKind;

/// `train` at its smallest: one update of the smoke preset at [`SMALL`]'s
/// sizes (64 envs x 16 steps on an 8x8 map).
const TINY: [&str; 5] = ["--preset", "smoke", "--updates", "1", "--quiet"];

/// Environment variables of one run.
type Vars<'a> = Vec<(&'a str, &'a str)>;

fn listed() -> Vec<serde_json::Value> {
    let o = ok(&["adapters", "--json"]);
    String::from_utf8(o.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect()
}

fn train_on(
    name: &str,
    extra: &[&str],
    env: &[(&str, &str)],
) -> (std::process::Output, std::path::PathBuf) {
    let out = tmp(name);
    let mut args = vec!["train"];
    args.extend(TINY);
    args.extend(SMALL);
    args.extend(["--out", out.to_str().unwrap()]);
    args.extend(extra);
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_gridnav"))
        .args(&args)
        .envs(env.iter().copied())
        .output()
        .expect("run gridnav");
    (o, out)
}

fn summary(dir: &std::path::Path) -> serde_json::Value {
    let text = std::fs::read_to_string(dir.join("summary.json")).expect("summary.json");
    serde_json::from_str(&text).unwrap()
}

#[test]
fn the_cli_lists_the_librarys_list_in_text_and_json() {
    let json = listed();
    assert!(
        !json.is_empty(),
        "an adapter should be listed (CI installs lavapipe)"
    );
    let lib = gridnav::gpu::adapter::list();
    assert_eq!(json.len(), lib.len());
    for (i, (j, a)) in json.iter().zip(&lib).enumerate() {
        assert_eq!(j["index"], i, "{j}");
        assert_eq!(j, &a.json());
        for key in ["name", "backend", "type", "pci_bus_id", "driver"] {
            assert!(j[key].is_string(), "{key} in {j}");
        }
    }
    let o = ok(&["adapters"]);
    let text = String::from_utf8(o.stdout).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), json.len() + 1, "{text}");
    for (line, j) in lines.iter().zip(&json) {
        let backend = j["backend"].as_str().unwrap();
        let want = format!("{}: {} (", j["index"], j["name"].as_str().unwrap());
        assert!(line.starts_with(&want), "{line} for {j}");
        assert!(
            line.to_lowercase().contains(&format!("({backend}, ")),
            "{line} for {j}"
        );
    }
    assert!(lines
        .last()
        .unwrap()
        .starts_with("cpu: gridnav CPU backend"));
}

#[test]
fn each_listed_index_opens_that_adapter() {
    for j in listed() {
        let i = j["index"].as_u64().unwrap().to_string();
        let backend = j["backend"].as_str().unwrap();
        let name = j["name"].as_str().unwrap();
        // By index alone (auto: an index names the adapter, a software
        // rasterizer included), with its backend, and by the variable.
        let ways: [(Vec<&str>, Vars); 3] = [
            (vec!["--adapter-index", &i], vec![]),
            (vec!["--backend", backend, "--adapter-index", &i], vec![]),
            (vec![], vec![("GRIDNAV_ADAPTER_INDEX", i.as_str())]),
        ];
        for (k, (flags, env)) in ways.iter().enumerate() {
            let (o, dir) = train_on(&format!("index-{i}-{k}"), flags, env);
            assert!(
                o.status.success(),
                "{flags:?} {env:?}: {:?}",
                stderr_lines(&o)
            );
            let s = summary(&dir);
            assert_eq!(s["adapter"], name, "{flags:?} {env:?}: {s}");
            assert_eq!(
                s["backend"].as_str().unwrap().to_lowercase(),
                backend,
                "{flags:?} {env:?}: {s}"
            );
            let _ = std::fs::remove_dir_all(&dir);
        }
        // The library's one open function, from the same request.
        let req = AdapterRequest {
            index: Some(j["index"].as_u64().unwrap() as usize),
            ..Default::default()
        };
        let opened = device::open(&req).expect("the listed adapter opens");
        assert_eq!((opened.adapter.as_str(), opened.index), (name, req.index));
    }
}

#[test]
fn a_bad_index_is_one_line_and_exit_code_2() {
    let n = listed().len();
    let past = n.to_string();
    input_error(
        &["train", "--adapter-index", &past],
        &format!("adapter index {n} is out of range"),
    );
    input_error(
        &["bench", "--adapter-index", &past],
        &format!("adapter index {n} is out of range"),
    );
    let (o, dir) = train_on("index-var", &[], &[("GRIDNAV_ADAPTER_INDEX", &past)]);
    let lines = stderr_lines(&o);
    assert_eq!(o.status.code(), Some(2), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(lines[0].starts_with(&format!("error: adapter index {n} is out of range")));
    assert!(!dir.exists());
    let (o, _) = train_on("index-nan", &[], &[("GRIDNAV_ADAPTER_INDEX", "first")]);
    assert_eq!(o.status.code(), Some(2));
    assert_eq!(
        stderr_lines(&o),
        ["error: GRIDNAV_ADAPTER_INDEX=first is not an adapter index (0, 1, ...: see `gridnav adapters`)"]
    );
    input_error(
        &["train", "--backend", "cpu", "--adapter-index", "0"],
        "the CPU backend opens no adapter",
    );
    // An index of another backend's adapter than --backend names.
    for j in listed() {
        let other = if j["backend"] == "gl" { "vulkan" } else { "gl" };
        let i = j["index"].to_string();
        input_error(
            &["train", "--backend", other, "--adapter-index", &i],
            &format!("adapter {i} is {}", j["name"].as_str().unwrap()),
        );
    }
}

#[test]
fn errors_have_the_class_a_caller_acts_on() {
    let n = listed().len();
    let at = |index, backend| AdapterRequest {
        backend,
        index: Some(index),
        ..Default::default()
    };
    let kind = |req: &AdapterRequest| device::open(req).err().map(|e| e.kind());
    assert_eq!(kind(&at(n, BackendChoice::Auto)), Some(ErrorKind::Input));
    assert_eq!(kind(&at(0, BackendChoice::Cpu)), Some(ErrorKind::Input));
    let name = AdapterRequest {
        name: Some("no-such-gpu-anywhere".into()),
        ..Default::default()
    };
    assert_eq!(kind(&name), Some(ErrorKind::Input));
    // A backend this machine has no adapter of (none here offers all four).
    let missing = [
        BackendChoice::Vulkan,
        BackendChoice::Metal,
        BackendChoice::Dx12,
        BackendChoice::Gl,
    ]
    .into_iter()
    .find(|b| !listed().iter().any(|j| j["backend"] == b.name()))
    .expect("a backend with no adapter");
    let req = AdapterRequest {
        backend: missing,
        ..Default::default()
    };
    assert_eq!(
        kind(&req),
        Some(ErrorKind::Device(gridnav::error::DeviceFault::Unavailable))
    );
    let o = gridnav(&["train", "--backend", missing.name(), "--updates", "1"]);
    let lines = stderr_lines(&o);
    assert_eq!(o.status.code(), Some(1), "{lines:?}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert!(lines[0].starts_with(&format!("error: no {} adapter found", missing.name())));
}
