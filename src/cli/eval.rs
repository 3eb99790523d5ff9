//! `gridnav eval` and `gridnav render`: full episodes of a checkpoint's agent
//! on seeds it never trained on.

use super::{input, open_engine, run, CheckpointArgs, DeviceArgs, Failure, Output};
use anyhow::{bail, Context};
use gridnav::checkpoint::Checkpoint;
use gridnav::config::{value_name, Config, MapKind};
use gridnav::evaluate::{run_episodes, summarise, EvalOptions, Trace};
use gridnav::render::{render_ascii, render_gif, render_png, EpisodeTrace};
use gridnav::run_dir::RunDir;
use std::path::{Path, PathBuf};

/// Default evaluation seed offset from the training seed: the training envs
/// used seed s, so s + this draws maps and targets the agent never saw.
const EVAL_SEED_OFFSET: u32 = 1_000_003;

/// The run directory `--checkpoint DIR` (with `--agent K`) names: agent K's
/// own directory in a population, else DIR itself.
fn run_dir_of(ck: &CheckpointArgs) -> anyhow::Result<RunDir> {
    let dir = RunDir::open(&ck.checkpoint)?;
    if !dir.is_population() {
        if let Some(k) = ck.agent {
            bail!(
                "--agent {k}: {} is not a population's run directory",
                ck.checkpoint.display()
            );
        }
        return Ok(dir);
    }
    let config = dir.path.join("config.toml");
    let agents = std::fs::read_to_string(&config)
        .ok()
        .and_then(|t| Config::from_toml(&t).ok())
        .map(|c| c.population.agents as usize)
        .with_context(|| format!("cannot read the population's {}", config.display()))?;
    let best = dir
        .read_summary()
        .and_then(|s| s["agents"][0]["agent"].as_u64())
        .map_or(String::new(), |b| {
            format!("; summary.json ranks agent {b} first")
        });
    match ck.agent {
        None => bail!(
            "{} holds a population of {agents} agents: pick one with --agent K (0..={}){best}",
            ck.checkpoint.display(),
            agents.saturating_sub(1)
        ),
        Some(k) if k as usize >= agents => bail!(
            "--agent {k} is out of range: the population in {} has {agents} agents (0..={})",
            ck.checkpoint.display(),
            agents.saturating_sub(1)
        ),
        Some(k) => RunDir::open(&dir.agent_path(k as usize)),
    }
}

/// The checkpoint (a file, or a run directory's newest) and the config to evaluate it under.
fn load(ck: &CheckpointArgs) -> anyhow::Result<(Checkpoint, PathBuf, Config)> {
    let path = if ck.checkpoint.is_dir() {
        let dir = run_dir_of(ck)?;
        dir.latest_checkpoint()
            .with_context(|| format!("{} has no checkpoints", dir.path.display()))?
    } else {
        if let Some(k) = ck.agent {
            bail!(
                "--agent {k} picks an agent of a population's run directory, not of the checkpoint file {}",
                ck.checkpoint.display()
            );
        }
        ck.checkpoint.clone()
    };
    if let Some(set) = ck
        .sets
        .iter()
        .find(|s| s.trim_start().starts_with("population."))
    {
        bail!("--set {set}: evaluation runs one agent (pick a population's with --agent K)");
    }
    let checkpoint = Checkpoint::load(&path)?;
    let cfg = checkpoint
        .config
        .with_overrides(&ck.sets)
        .context("--set")?;
    checkpoint
        .check_network(&cfg)
        .with_context(|| format!("checkpoint {}", path.display()))?;
    Ok((checkpoint, path, cfg))
}

/// The map file's maps for evaluating `checkpoint` under `cfg`: the maps the
/// checkpoint carries when `cfg` keeps its map file and size (the file may
/// have moved or changed since), else `cfg`'s file read now (empty for
/// other generators).
fn map_bank(checkpoint: &Checkpoint, cfg: &Config) -> anyhow::Result<Vec<u32>> {
    let (a, b) = (&checkpoint.config.env, &cfg.env);
    let own = b.map == MapKind::File
        && a.map == MapKind::File
        && b.map_file == a.map_file
        && (b.width, b.height) == (a.width, a.height);
    if own {
        Ok(checkpoint.bank.clone())
    } else {
        gridnav::mapfile::load(cfg)
    }
}

/// [`load`], after checking the episode count.
fn load_for(ck: &CheckpointArgs, episodes: u32) -> anyhow::Result<(Checkpoint, PathBuf, Config)> {
    if !(1..=1_000_000).contains(&episodes) {
        anyhow::bail!("--episodes {episodes}: use 1..=1000000");
    }
    load(ck)
}

fn options(
    ck: &CheckpointArgs,
    cfg: &Config,
    bank: Vec<u32>,
    episodes: u32,
    traced: u32,
) -> EvalOptions {
    EvalOptions {
        bank: Some(bank),
        episodes,
        greedy: ck.greedy,
        seed: ck
            .seed
            .unwrap_or(cfg.train.seed.wrapping_add(EVAL_SEED_OFFSET)),
        traced,
    }
}

pub fn eval(
    ck: &CheckpointArgs,
    device: &DeviceArgs,
    episodes: u32,
    out: Output,
) -> Result<(), Failure> {
    let (checkpoint, path, cfg) = input(load_for(ck, episodes))?;
    let bank = input(map_bank(&checkpoint, &cfg))?;
    let mut opened = open_engine(device, cfg.shader_dims(), out)?;
    let opts = options(ck, &cfg, bank, episodes, 0);
    let pb = out.progress(episodes as u64, "episodes");
    let (eps, _) = run(run_episodes(
        &cfg,
        &checkpoint.params,
        &mut *opened.engine,
        &opts,
        |done, _| pb.set_position(done as u64),
    ))?;
    pb.finish_and_clear();
    let s = summarise(&eps);
    if out.json {
        let v = serde_json::json!({
            "checkpoint": path.display().to_string(),
            "update": checkpoint.update,
            "engine": opened.engine.describe(),
            "seed": opts.seed,
            "greedy": opts.greedy,
            "map": cfg.env.map,
            "density": cfg.env.density,
            "max_steps": cfg.env.max_steps,
            "summary": s,
        });
        println!("{v}");
    } else {
        if !out.quiet {
            eprintln!(
                "eval: {episodes} episodes of {} steps, {} actions, seed {}, on {}",
                cfg.env.max_steps,
                if opts.greedy { "greedy" } else { "sampled" },
                opts.seed,
                opened.engine.describe()
            );
        }
        println!(
            "{} (update {}): mean return {:.2} ± {:.2} (95% CI, sd {:.2}), targets/episode {:.2}, collisions/episode {:.2}",
            path.display(),
            checkpoint.update,
            s.mean_return,
            s.return_ci95,
            s.std_return,
            s.targets_per_episode,
            s.collisions_per_episode
        );
    }
    Ok(())
}

/// The held-out maps of `eval --generalization`: the training map first, then
/// random obstacles at other densities, rooms and a maze.
fn held_out(cfg: &Config) -> Vec<(String, Vec<String>)> {
    let trained = format!(
        "{} (trained){}",
        value_name(&cfg.env.map),
        if cfg.env.map == MapKind::Random {
            format!(", density {}", cfg.env.density)
        } else {
            String::new()
        }
    );
    let mut out = vec![(trained, Vec::new())];
    for d in [0.0f32, 0.05, 0.1, 0.2, 0.3] {
        if !(cfg.env.map == MapKind::Random && cfg.env.density == d) {
            out.push((
                format!("random, density {d}"),
                vec!["env.map=\"random\"".into(), format!("env.density={d}")],
            ));
        }
    }
    for m in ["rooms", "maze"] {
        if value_name(&cfg.env.map) != m {
            out.push((m.to_string(), vec![format!("env.map=\"{m}\"")]));
        }
    }
    out
}

pub fn generalization(
    ck: &CheckpointArgs,
    device: &DeviceArgs,
    episodes: u32,
    out: Output,
) -> Result<(), Failure> {
    let (checkpoint, path, cfg) = input(load_for(ck, episodes))?;
    let maps = held_out(&cfg);
    let pb = out.progress(maps.len() as u64, "maps");
    let mut rows = Vec::new();
    for (i, (name, sets)) in maps.iter().enumerate() {
        let c = input(cfg.with_overrides(sets))?;
        // The first map notes a software-rasterizer fallback; the rest are quiet.
        let quiet = Output {
            quiet: out.quiet || i > 0,
            ..out
        };
        let bank = input(map_bank(&checkpoint, &c))?;
        let mut opened = open_engine(device, c.shader_dims(), quiet)?;
        let opts = options(ck, &c, bank, episodes, 0);
        let (eps, _) = run(run_episodes(
            &c,
            &checkpoint.params,
            &mut *opened.engine,
            &opts,
            |_, _| {},
        ))?;
        pb.inc(1);
        rows.push(serde_json::json!({"map": name, "summary": summarise(&eps)}));
    }
    pb.finish_and_clear();
    let table = serde_json::json!({
        "checkpoint": path.display().to_string(),
        "update": checkpoint.update,
        "episodes": episodes,
        "greedy": ck.greedy,
        "maps": rows,
    });
    // A checkpoint inside a run directory: its summary.json gets the table.
    if let Some(dir) = RunDir::of_checkpoint(&path) {
        let dir = input(RunDir::open(&dir))?;
        if let Some(mut summary) = dir.read_summary() {
            summary["generalization"] = table.clone();
            run(dir.write_summary(&summary))?;
        }
    }
    if out.json {
        println!("{table}");
    } else {
        println!(
            "{} (update {}), {episodes} episodes per map:",
            path.display(),
            checkpoint.update
        );
        println!(
            "{:<28} {:>18} {:>10} {:>12}",
            "map", "mean return (95%)", "targets", "collisions"
        );
        for r in &rows {
            let s: &serde_json::Value = &r["summary"];
            let f = |k: &str| s[k].as_f64().unwrap_or(f64::NAN);
            println!(
                "{:<28} {:>18} {:>10.2} {:>12.2}",
                r["map"].as_str().unwrap_or(""),
                format!("{:.2} ± {:.2}", f("mean_return"), f("return_ci95")),
                f("targets_per_episode"),
                f("collisions_per_episode")
            );
        }
    }
    Ok(())
}

fn to_picture(t: &Trace, index: usize, steps: usize) -> EpisodeTrace {
    let n = steps.min(t.path.len()).max(1);
    EpisodeTrace {
        width: t.width,
        height: t.height,
        free: t.free.clone(),
        path: t.path[..n].to_vec(),
        targets: t.targets[..n].to_vec(),
        caption: format!(
            "episode {}: return {:.1}, {} targets{}",
            index + 1,
            t.episode.ret,
            t.episode.targets,
            if n < t.path.len() {
                format!(" (first {n} steps)")
            } else {
                String::new()
            }
        ),
    }
}

fn image_kind(file: &Path) -> anyhow::Result<&'static str> {
    match file
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .as_deref()
    {
        Some("png") => Ok("png"),
        Some("gif") => Ok("gif"),
        _ => bail!(
            "--out {}: the file must end in .png or .gif",
            file.display()
        ),
    }
}

pub fn render(
    ck: &CheckpointArgs,
    device: &DeviceArgs,
    file: Option<PathBuf>,
    episodes: u32,
    steps: Option<u32>,
    ascii: bool,
    out: Output,
) -> Result<(), Failure> {
    if episodes == 0 || episodes > 16 {
        return Err(Failure::Input(anyhow::anyhow!(
            "--episodes {episodes}: draw 1..=16 episodes"
        )));
    }
    if steps == Some(0) {
        return Err(Failure::Input(anyhow::anyhow!(
            "--steps must be at least 1"
        )));
    }
    let kind = match &file {
        Some(f) => Some(input(image_kind(f))?),
        None if ascii => None,
        None => {
            return Err(Failure::Input(anyhow::anyhow!(
                "give --out FILE.png or FILE.gif, or --ascii"
            )))
        }
    };
    let (checkpoint, path, cfg) = input(load(ck))?;
    let bank = input(map_bank(&checkpoint, &cfg))?;
    let mut opened = open_engine(device, cfg.shader_dims(), out)?;
    let opts = options(ck, &cfg, bank, episodes, episodes);
    let (_, traces) = run(run_episodes(
        &cfg,
        &checkpoint.params,
        &mut *opened.engine,
        &opts,
        |_, _| {},
    ))?;
    let steps = steps.unwrap_or(cfg.env.max_steps) as usize;
    let pictures: Vec<EpisodeTrace> = traces
        .iter()
        .enumerate()
        .map(|(i, t)| to_picture(t, i, steps))
        .collect();
    if !out.quiet && !out.json {
        for (i, t) in traces.iter().enumerate() {
            eprintln!(
                "episode {}: return {:.2}, {} targets, {} collisions in {} steps",
                i + 1,
                t.episode.ret,
                t.episode.targets,
                t.episode.collisions,
                t.path.len()
            );
        }
    }
    let texts: Vec<String> = if ascii {
        pictures.iter().map(render_ascii).collect()
    } else {
        Vec::new()
    };
    if ascii && !out.json {
        for t in &texts {
            println!("{t}");
        }
    }
    let mut result = serde_json::json!({
        "checkpoint": path.display().to_string(),
        "episodes": episodes,
    });
    if ascii {
        result["ascii"] = serde_json::json!(texts);
    }
    if let (Some(file), Some(kind)) = (&file, kind) {
        let (w, h, frames) = if kind == "png" {
            let (w, h) = run(render_png(file, &pictures, 0))?;
            (w, h, 1)
        } else {
            // About 200 frames whatever the episode length.
            let stride = (steps as u32).div_ceil(200).max(1);
            run(render_gif(file, &pictures, 0, stride))?
        };
        result["out"] = serde_json::json!(file.display().to_string());
        result["width"] = serde_json::json!(w);
        result["height"] = serde_json::json!(h);
        result["frames"] = serde_json::json!(frames);
        if !out.json && !out.quiet {
            eprintln!(
                "wrote {} ({w}x{h} px, {frames} frame{})",
                file.display(),
                if frames == 1 { "" } else { "s" }
            );
        }
    }
    if out.json {
        println!("{result}");
    }
    Ok(())
}
