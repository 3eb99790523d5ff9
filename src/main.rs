//! The `gridnav` command line: `train`, `eval`, `render`, `bench`, `adapters`, `config`.

mod cli;

use clap::{Parser, Subcommand};
use cli::{ConfigArgs, DeviceArgs, Output};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "gridnav",
    version,
    about = "Massively parallel actor-critic (GAE) training on grid-navigation environments, on any GPU or the CPU",
    after_help = "Presets (--preset): default, paper, smoke. `gridnav config --preset NAME` prints one in full."
)]
struct Cli {
    #[command(flatten)]
    device: DeviceArgs,
    /// Print no progress, only the final result
    #[arg(long, global = true)]
    quiet: bool,
    /// Machine-readable output: one JSON object per update (train), one per result (eval, render, bench), one per adapter (adapters)
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train an agent, or a population with --agents/--sweep, and write a run directory (config, metrics, curve, summary, checkpoints)
    Train {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// Number of updates (overrides train.updates; with --resume, the run's new total)
        #[arg(long)]
        updates: Option<u32>,
        /// Seed (overrides train.seed); agent k of a population gets seed + k unless the seed is swept
        #[arg(long)]
        seed: Option<u32>,
        /// Train K agents side by side, each on num_envs / K envs with its own networks, optimiser and seed
        #[arg(long, value_name = "K")]
        agents: Option<u32>,
        /// Give agents their own values of a setting, e.g. --sweep train.lr=3e-4,1e-3 (repeatable: the cross product; one agent per combination unless --agents says more)
        #[arg(long = "sweep", value_name = "KEY=V1,V2,...")]
        sweeps: Vec<String>,
        /// Run directory [default: runs/<preset>-<UTC timestamp>]
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// Continue the run in DIR (from its newest checkpoint) or from checkpoint FILE
        #[arg(long, value_name = "DIR_OR_FILE")]
        resume: Option<PathBuf>,
    },
    /// Run full episodes of a trained agent on fresh seeds and report return, targets and collisions
    Eval {
        #[command(flatten)]
        ck: cli::CheckpointArgs,
        /// Episodes to run
        #[arg(long, default_value_t = 100)]
        episodes: u32,
        /// Evaluate on held-out maps too: random at densities 0 to 0.3, rooms, maze (a run's summary.json gets the table)
        #[arg(long)]
        generalization: bool,
    },
    /// Draw a trained agent's episodes: PNG of the paths, animated GIF, or text
    Render {
        #[command(flatten)]
        ck: cli::CheckpointArgs,
        /// Image to write: FILE.png (paths) or FILE.gif (animation); optional with --ascii
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Episodes to draw, side by side
        #[arg(long, default_value_t = 1)]
        episodes: u32,
        /// Draw only the first S steps of each episode [default: the whole episode]
        #[arg(long, value_name = "S")]
        steps: Option<u32>,
        /// Print the map and path in the terminal
        #[arg(long)]
        ascii: bool,
    },
    /// Measure throughput over a sweep of env counts (or of population sizes, --agents) on the best adapter (software ones included) and the CPU backend
    Bench {
        #[command(flatten)]
        args: cli::bench::BenchArgs,
    },
    /// List every adapter wgpu can see, numbered as --adapter-index takes them, with backend, type and driver (--json: one object per adapter)
    Adapters,
    /// Print the fully resolved config as TOML (accepted back by --config)
    Config {
        #[command(flatten)]
        cfg: ConfigArgs,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let out = Output::new(cli.quiet, cli.json);
    let result = match cli.command {
        Command::Train {
            cfg,
            updates,
            seed,
            agents,
            sweeps,
            out: dir,
            resume,
        } => cli::train(cli::train::TrainArgs {
            cfg,
            device: cli.device,
            updates,
            seed,
            agents,
            sweeps,
            out: dir,
            resume,
            output: out,
        }),
        Command::Eval {
            ck,
            episodes,
            generalization: false,
        } => cli::eval::eval(&ck, &cli.device, episodes, out),
        Command::Eval {
            ck,
            episodes,
            generalization: true,
        } => cli::eval::generalization(&ck, &cli.device, episodes, out),
        Command::Render {
            ck,
            out: file,
            episodes,
            steps,
            ascii,
        } => cli::eval::render(&ck, &cli.device, file, episodes, steps, ascii, out),
        Command::Bench { args } => cli::bench::bench(&args, &cli.device, out),
        Command::Adapters => {
            cli::list_adapters(out);
            Ok(())
        }
        Command::Config { cfg } => cli::input(cfg.load()).map(|c| print!("{}", c.to_toml())),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // An interruption's message is its own line; others are errors.
            match e {
                gridnav::Error::Interrupted(ref msg) => eprintln!("{msg}"),
                _ => eprintln!("error: {e}"),
            }
            ExitCode::from(e.exit_code() as u8)
        }
    }
}
