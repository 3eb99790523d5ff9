//! `gridnav eval` and `gridnav render`: full episodes of a checkpoint's agent
//! on seeds it never trained on.

use super::{input, open_device, run, CheckpointArgs, DeviceArgs, Failure, Output};
use anyhow::bail;
use gridnav::env::evaluate::{summarise, Trace};
use gridnav::out::render::{render_ascii, render_gif, render_png, EpisodeTrace};
use gridnav::run::Trained;
use gridnav::Error;
use std::path::{Path, PathBuf};

/// The checkpoint's agent the flags name, under the flags' env changes.
fn trained(ck: &CheckpointArgs) -> Result<Trained, Failure> {
    Trained::load(&ck.checkpoint, ck.agent, &ck.sets)
}

pub fn eval(
    ck: &CheckpointArgs,
    device: &DeviceArgs,
    episodes: u32,
    out: Output,
) -> Result<(), Failure> {
    let t = trained(ck)?;
    let (checkpoint, path, cfg) = (&t.checkpoint, &t.path, &t.cfg);
    let opts = t.options(cfg, episodes, ck.greedy, ck.seed, 0)?;
    let mut opened = open_device(device, out)?;
    let pb = out.progress(episodes as u64, "episodes");
    let (eps, _) = t.run_episodes(cfg, &mut *opened.engine, &opts, |done, _| {
        pb.set_position(done as u64)
    })?;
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

pub fn generalization(
    ck: &CheckpointArgs,
    device: &DeviceArgs,
    episodes: u32,
    out: Output,
) -> Result<(), Failure> {
    let t = trained(ck)?;
    let maps = gridnav::run::held_out_maps(&t.cfg).len();
    let pb = out.progress(maps as u64, "maps");
    // One device serves every held-out map's kernels.
    let mut opened = open_device(device, out)?;
    let table = t.generalization(episodes, ck.greedy, ck.seed, &mut *opened.engine, |done| {
        pb.set_position(done as u64)
    });
    let table = table?;
    pb.finish_and_clear();
    t.record_generalization(&table)?;
    if out.json {
        println!(
            "{}",
            serde_json::to_string(&table).expect("a table serialises")
        );
        return Ok(());
    }
    println!(
        "{} (update {}), {episodes} episodes per map:",
        t.path.display(),
        t.checkpoint.update
    );
    println!(
        "{:<28} {:>18} {:>10} {:>12}",
        "map", "mean return (95%)", "targets", "collisions"
    );
    for r in &table.maps {
        let s = &r.summary;
        println!(
            "{:<28} {:>18} {:>10.2} {:>12.2}",
            r.map,
            format!("{:.2} ± {:.2}", s.mean_return, s.return_ci95),
            s.targets_per_episode,
            s.collisions_per_episode
        );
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

/// What `render` draws: FILE.png or FILE.gif, text, or both.
fn render_target(file: &Option<PathBuf>, ascii: bool) -> Result<Option<&'static str>, Failure> {
    match file {
        Some(f) => Ok(Some(input(image_kind(f))?)),
        None if ascii => Ok(None),
        None => Err(Error::input("give --out FILE.png or FILE.gif, or --ascii")),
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
        return Err(Error::input("--episodes {episodes}: draw 1..=16 episodes"));
    }
    if steps == Some(0) {
        return Err(Error::input("--steps must be at least 1"));
    }
    let kind = render_target(&file, ascii)?;
    let t = trained(ck)?;
    let opts = t.options(&t.cfg, episodes, ck.greedy, ck.seed, episodes)?;
    let mut opened = open_device(device, out)?;
    let (_, traces) = t.run_episodes(&t.cfg, &mut *opened.engine, &opts, |_, _| {})?;
    let steps = steps.unwrap_or(t.cfg.env.max_steps) as usize;
    let pictures: Vec<EpisodeTrace> = traces
        .iter()
        .enumerate()
        .map(|(i, t)| to_picture(t, i, steps))
        .collect();
    let talk = !out.quiet && !out.json;
    for (i, t) in traces.iter().enumerate().filter(|_| talk) {
        eprintln!(
            "episode {}: return {:.2}, {} targets, {} collisions in {} steps",
            i + 1,
            t.episode.ret,
            t.episode.targets,
            t.episode.collisions,
            t.path.len()
        );
    }
    let mut result = serde_json::json!({
        "checkpoint": t.path.display().to_string(),
        "episodes": episodes,
    });
    if ascii {
        let texts: Vec<String> = pictures.iter().map(render_ascii).collect();
        if !out.json {
            texts.iter().for_each(|t| println!("{t}"));
        }
        result["ascii"] = serde_json::json!(texts);
    }
    if let (Some(file), Some(kind)) = (&file, kind) {
        let (w, h, frames) = run(draw(file, kind, &pictures, steps))?;
        result["out"] = serde_json::json!(file.display().to_string());
        result["width"] = serde_json::json!(w);
        result["height"] = serde_json::json!(h);
        result["frames"] = serde_json::json!(frames);
        if talk {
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

/// Writes the pictures as a PNG of the paths or an animated GIF: (width, height, frames).
fn draw(
    file: &Path,
    kind: &str,
    pictures: &[EpisodeTrace],
    steps: usize,
) -> anyhow::Result<(u32, u32, u32)> {
    if kind == "png" {
        let (w, h) = render_png(file, pictures, 0)?;
        return Ok((w, h, 1));
    }
    // About 200 frames whatever the episode length.
    let stride = (steps as u32).div_ceil(200).max(1);
    Ok(render_gif(file, pictures, 0, stride)?)
}
