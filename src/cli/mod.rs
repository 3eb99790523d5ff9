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
use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;
use std::path::PathBuf;

/// `gridnav train`: one process, or one rank of an MPI job that mpirun or
/// srun started.
pub fn train(a: train::TrainArgs) -> Result<(), Failure> {
    #[cfg(feature = "mpi")]
    if gridnav::dist::mpi::launched() {
        return ranks::train(a);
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
    /// The I-th adapter of the best kind, e.g. one GPU per MPI rank [default: the best; under MPI: the rank's local rank; also GRIDNAV_ADAPTER_INDEX]
    #[arg(long, value_name = "I", global = true)]
    pub adapter_index: Option<usize>,
}

impl DeviceArgs {
    /// `--adapter-index`, else `GRIDNAV_ADAPTER_INDEX`, else `fallback`.
    pub fn pick(&self, fallback: adapter::Pick) -> anyhow::Result<adapter::Pick> {
        if let Some(i) = self.adapter_index {
            return Ok(adapter::Pick::Index(i));
        }
        match std::env::var("GRIDNAV_ADAPTER_INDEX") {
            Ok(v) if !v.trim().is_empty() => {
                v.trim().parse().map(adapter::Pick::Index).map_err(|_| {
                    anyhow::anyhow!("GRIDNAV_ADAPTER_INDEX={v} is not an adapter index (0, 1, ...)")
                })
            }
            _ => Ok(fallback),
        }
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

/// Bad input (exit 2), a failure while running (exit 1), or Ctrl-C (exit 130).
pub enum Failure {
    Input(anyhow::Error),
    Run(anyhow::Error),
    Interrupted(String),
}

impl From<gridnav::run::RunError> for Failure {
    fn from(e: gridnav::run::RunError) -> Self {
        match e {
            gridnav::run::RunError::Input(e) => Failure::Input(e),
            gridnav::run::RunError::Failed(e) => Failure::Run(e),
        }
    }
}

pub fn input<T, E: Into<anyhow::Error>>(r: Result<T, E>) -> Result<T, Failure> {
    r.map_err(|e| Failure::Input(e.into()))
}

pub fn run<T, E: Into<anyhow::Error>>(r: Result<T, E>) -> Result<T, Failure> {
    r.map_err(|e| Failure::Run(e.into()))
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
    open_device_at(device, out, adapter::Pick::Best)
}

/// [`open_device`], with `fallback` the adapter choice when neither
/// `--adapter-index` nor `GRIDNAV_ADAPTER_INDEX` is given.
pub fn open_device_at(
    device: &DeviceArgs,
    out: Output,
    fallback: adapter::Pick,
) -> Result<Opened, Failure> {
    let req = input(AdapterRequest::from_flags_and_env(
        device.backend,
        device.adapter.clone(),
    ))?;
    let pick = input(device.pick(fallback))?;
    let opened = input(device::open_at(&req, pick))?;
    if let Some(note) = &opened.fallback_note {
        if !out.quiet {
            eprintln!("{note}");
        }
    }
    Ok(opened)
}

pub fn list_adapters() {
    let instance = adapter::instance();
    let adapters = adapter::enumerate(&instance, wgpu::Backends::all());
    if adapters.is_empty() {
        println!("no GPU adapters (train runs on the CPU backend)");
    }
    for (i, a) in adapters.iter().enumerate() {
        println!("{i}: {}", adapter::describe(&a.get_info()));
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
