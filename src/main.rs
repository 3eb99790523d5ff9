//! The `gridnav` command line.

use anyhow::Context;
use clap::{Parser, Subcommand};
use gridnav::backend;
use gridnav::config::Config;
use gridnav::gpu::adapter::{self, AdapterRequest, BackendChoice};
use gridnav::trainer::Trainer;
use std::io::Write;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "gridnav",
    version,
    about = "Massively parallel actor-critic (GAE) training on grid-navigation environments, on any GPU or the CPU"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Clone)]
struct DeviceArgs {
    /// Backend to run on [default: the best adapter, the CPU backend if there is none; also WGPU_BACKEND]
    #[arg(long, value_enum)]
    backend: Option<BackendChoice>,
    /// Adapter whose name contains NAME, case-insensitive [also WGPU_ADAPTER_NAME]
    #[arg(long, value_name = "NAME")]
    adapter: Option<String>,
}

#[derive(clap::Args, Clone)]
struct ConfigArgs {
    /// TOML config; keys it leaves out keep the embedded default
    #[arg(long, value_name = "FILE")]
    config: Option<std::path::PathBuf>,
    /// Override one setting, e.g. --set train.num_envs=256 (repeatable, applied last)
    #[arg(long = "set", value_name = "SECTION.KEY=VALUE")]
    sets: Vec<String>,
}

#[derive(Subcommand)]
enum Command {
    /// Train an agent (the embedded default config unless --config/--set say otherwise)
    Train {
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        device: DeviceArgs,
        /// Number of updates (overrides train.updates)
        #[arg(long)]
        updates: Option<u32>,
        /// Seed (overrides train.seed)
        #[arg(long)]
        seed: Option<u32>,
        /// One JSON object per update on stdout, keys as the metric names
        #[arg(long)]
        json: bool,
        /// Print only the final update
        #[arg(long)]
        quiet: bool,
    },
    /// List every adapter wgpu can see, with backend, type and driver
    Adapters,
    /// Print the fully resolved config as TOML (accepted back by --config)
    Config {
        #[command(flatten)]
        cfg: ConfigArgs,
    },
}

/// Bad input (exit 2) or a failure while running (exit 1).
enum Failure {
    Input(anyhow::Error),
    Run(anyhow::Error),
}

fn input<T>(r: anyhow::Result<T>) -> Result<T, Failure> {
    r.map_err(Failure::Input)
}

fn run<T>(r: anyhow::Result<T>) -> Result<T, Failure> {
    r.map_err(Failure::Run)
}

fn load_config(args: &ConfigArgs) -> anyhow::Result<Config> {
    let base = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read config {}", path.display()))?;
            Config::from_toml(&text).with_context(|| format!("config {}", path.display()))?
        }
        None => Config::default(),
    };
    base.with_overrides(&args.sets)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Train {
            cfg,
            device,
            updates,
            seed,
            json,
            quiet,
        } => train(&cfg, &device, updates, seed, json, quiet),
        Command::Adapters => {
            list_adapters();
            Ok(())
        }
        Command::Config { cfg } => input(load_config(&cfg)).map(|c| print!("{}", c.to_toml())),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Run(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}

fn list_adapters() {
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

fn train(
    args: &ConfigArgs,
    device: &DeviceArgs,
    updates: Option<u32>,
    seed: Option<u32>,
    json: bool,
    quiet: bool,
) -> Result<(), Failure> {
    let mut sets = args.sets.clone();
    if let Some(u) = updates {
        sets.push(format!("train.updates={u}"));
    }
    if let Some(s) = seed {
        sets.push(format!("train.seed={s}"));
    }
    let cfg = input(load_config(&ConfigArgs {
        config: args.config.clone(),
        sets,
    }))?;
    let req = input(AdapterRequest::from_flags_and_env(
        device.backend,
        device.adapter.clone(),
    ))?;
    let opened = input(backend::open(&req, cfg.shader_dims()))?;
    if let Some(note) = &opened.fallback_note {
        eprintln!("{note}");
    }
    let e = &cfg.env;
    let t = &cfg.train;
    eprintln!(
        "gridnav {}: {:?} on {}, {} envs x {} steps, {}x{} {:?} map, {} updates",
        env!("CARGO_PKG_VERSION"),
        t.algo,
        opened.engine.describe(),
        t.num_envs,
        t.rollout_len,
        e.width,
        e.height,
        e.map,
        t.updates
    );
    let updates = t.updates;
    let mut trainer = run(Trainer::new(cfg, opened.engine))?;
    let mut out = std::io::stdout().lock();
    for u in 0..updates {
        let m = run(trainer.update())?;
        let last = u + 1 == updates;
        if json {
            let _ = writeln!(
                out,
                "{}",
                serde_json::to_string(&m).expect("metrics serialise")
            );
        } else if !quiet || last {
            let _ = writeln!(out, "{}", m.line());
        }
    }
    Ok(())
}
