//! What the subcommands share: config and device flags, exit-code classes,
//! the output mode and the progress bar.

pub mod bench;
pub mod bench_learning;
pub mod eval;
#[cfg(feature = "mpi")]
pub mod ranks;
pub mod train;

use anyhow::Context;
use gridnav::config::{Checked, Config};
use gridnav::device::{self, Opened};
use gridnav::gpu::adapter::{self, AdapterRequest, BackendChoice};
use gridnav::Error;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;

/// `gridnav train`: one process, or one rank of an MPI job that mpirun or
/// srun started.
pub fn train(a: train::TrainArgs) -> Result<(), Failure> {
    #[cfg(feature = "mpi")]
    if gridnav::dist::launched() {
        return ranks::train(a);
    }
    // Without MPI every process of the job would train the whole run into
    // the same directory: refuse before any of them writes.
    #[cfg(not(feature = "mpi"))]
    if let Some(n) = gridnav::dist::launched_processes().filter(|&n| n > 1) {
        return Err(Failure::input(format!(
            "this gridnav was built without MPI, so each of the {n} processes mpirun started would train the whole run: build it with `cargo build --release --features mpi` (docs/distributed.md)"
        )));
    }
    train::local(a)
}

#[derive(clap::Args, Clone)]
pub struct DeviceArgs {
    /// Backend to run on [default: auto; also WGPU_BACKEND]
    #[arg(long, value_enum, global = true)]
    pub backend: Option<BackendChoice>,
    /// Adapter whose name contains NAME, case-insensitive [also WGPU_ADAPTER_NAME]
    #[arg(long, value_name = "NAME", global = true)]
    pub adapter: Option<String>,
    /// Adapter I of `gridnav adapters` (it must match --backend and --adapter when given) [default: the best; under MPI: the rank's local rank-th adapter of the best kind; also GRIDNAV_ADAPTER_INDEX]
    #[arg(long, value_name = "I", global = true)]
    pub adapter_index: Option<usize>,
}

impl DeviceArgs {
    /// The request of the flags and their variables.
    pub fn request(&self) -> Result<AdapterRequest, Failure> {
        AdapterRequest::from_flags_and_env(self.backend, self.adapter.clone(), self.adapter_index)
    }
}

#[derive(clap::Args, Clone, Default)]
pub struct ConfigArgs {
    /// Start from a built-in preset: default, paper, smoke
    #[arg(long, value_name = "NAME")]
    pub preset: Option<String>,
    /// TOML config over the preset; keys it leaves out keep their value
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override one setting, e.g. --set train.num_envs=256 (typed TOML value, repeatable, applied last)
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
}

impl ConfigArgs {
    /// Default, then preset, then file, then the `--set`s.
    pub fn load(&self) -> anyhow::Result<Checked> {
        let text = match &self.config {
            Some(path) => Some(
                std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read config {}", path.display()))?,
            ),
            None => None,
        };
        Config::resolve(self.preset.as_deref(), text.as_deref(), &self.sets).with_context(|| {
            match &self.config {
                Some(p) => format!("config {}", p.display()),
                None => "config".to_string(),
            }
        })
    }

    /// The run's name in default output paths: the preset, the config file's stem, or "default".
    pub fn name(&self) -> String {
        match (&self.preset, &self.config) {
            (_, Some(p)) => p
                .file_stem()
                .map_or("custom".into(), |s| s.to_string_lossy().into_owned()),
            (Some(p), None) => p.clone(),
            (None, None) => "default".into(),
        }
    }
}

#[derive(clap::Args, Clone)]
pub struct CheckpointArgs {
    /// Checkpoint file, or a run directory (its newest checkpoint)
    #[arg(long, value_name = "FILE_OR_DIR")]
    pub checkpoint: PathBuf,
    /// In a population's run directory: the agent to take (summary.json ranks them)
    #[arg(long, value_name = "K")]
    pub agent: Option<u32>,
    /// Take the most likely action instead of sampling
    #[arg(long)]
    pub greedy: bool,
    /// Seed of the evaluation maps and targets [default: one the run did not train on]
    #[arg(long)]
    pub seed: Option<u32>,
    /// Change the env for evaluation, e.g. --set env.density=0.2 (the network must stay the same)
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    pub sets: Vec<String>,
}

/// What a subcommand fails with: gridnav's one error, whose class gives the
/// exit code (2 input, 1 failure, 130 interrupted; [`Error::exit_code`]).
pub type Failure = Error;

/// The caller's input (exit 2), whatever its class below.
pub fn input<T, E: Into<Error>>(r: Result<T, E>) -> Result<T, Failure> {
    r.map_err(|e| e.into().as_input())
}

/// A failure while running (exit 1): a device error keeps its class.
pub fn run<T, E: Into<Error>>(r: Result<T, E>) -> Result<T, Failure> {
    r.map_err(|e| e.into().as_failure())
}

/// How results reach the user.
#[derive(Clone, Copy)]
pub struct Output {
    pub quiet: bool,
    pub json: bool,
    /// A progress bar: stdout is a terminal and neither --quiet nor --json.
    pub bar: bool,
}

impl Output {
    pub fn new(quiet: bool, json: bool) -> Self {
        Output {
            quiet,
            json,
            bar: !quiet && !json && std::io::stdout().is_terminal(),
        }
    }

    /// A bar of `total` `unit`s, hidden unless [`Output::bar`].
    pub fn progress(&self, total: u64, unit: &str) -> ProgressBar {
        if !self.bar {
            return ProgressBar::hidden();
        }
        let pb = ProgressBar::new(total);
        pb.set_style(
            ProgressStyle::with_template(&format!(
                "{{bar:30.cyan/blue}} {{pos}}/{{len}} {unit}  {{msg}}  [{{elapsed_precise}}, ETA {{eta}}]"
            ))
            .expect("a valid template")
            .progress_chars("=> "),
        );
        pb
    }
}

/// The engine on the requested adapter (for kernels of any size), saying so on stderr.
pub fn open_device(device: &DeviceArgs, out: Output) -> Result<Opened, Failure> {
    open_device_at(device, out, None)
}

/// [`open_device`] for a process of `local_rank` on its node (an MPI
/// rank): the adapter it takes unless `--adapter-index` or
/// `GRIDNAV_ADAPTER_INDEX` names one ([`AdapterRequest::local_rank`]).
pub fn open_device_at(
    device: &DeviceArgs,
    out: Output,
    local_rank: Option<usize>,
) -> Result<Opened, Failure> {
    let req = AdapterRequest {
        local_rank,
        ..device.request()?
    };
    let opened = device::open(&req)?;
    if let Some(note) = &opened.fallback_note {
        if !out.quiet {
            eprintln!("{note}");
        }
    }
    Ok(opened)
}

/// `gridnav adapters`: [`adapter::list`], numbered as `--adapter-index`
/// takes them, and the CPU backend; with `--json` one object per adapter.
pub fn list_adapters(out: Output) {
    let adapters = adapter::list();
    if out.json {
        for a in &adapters {
            println!("{}", a.json());
        }
        return;
    }
    if adapters.is_empty() {
        println!("no GPU adapters (train runs on the CPU backend)");
    }
    for a in &adapters {
        println!("{}: {}", a.index, adapter::describe(&a.info));
    }
    println!(
        "cpu: gridnav CPU backend ({} threads), --backend cpu",
        rayon::current_num_threads()
    );
}

/// "12.3M", "456k", "789".
pub fn compact(v: f64) -> String {
    match v.abs() {
        a if a >= 1e9 => format!("{:.2}G", v / 1e9),
        a if a >= 1e6 => format!("{:.2}M", v / 1e6),
        a if a >= 1e4 => format!("{:.0}k", v / 1e3),
        _ => format!("{v:.0}"),
    }
}
