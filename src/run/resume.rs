//! Where a resumed run starts: the checkpoints it continues from (a run
//! directory's newest, a population's newest common update, or one file),
//! and the run directory it goes on writing.

use super::population;
use crate::bail;
use crate::config::Checked;
use crate::error::{Classify, Error, Result};
use crate::learn::checkpoint::Checkpoint;
use crate::run::dir::RunDir;
use std::path::{Path, PathBuf};

/// A resume, resolved and checked, before any engine starts.
pub(super) struct Resume {
    /// The run's config (with the new total of updates, when one was given).
    pub cfg: Checked,
    /// One checkpoint per agent, all of the same update, with their files.
    pub cks: Vec<(Checkpoint, PathBuf)>,
    /// The run directory the checkpoints sit in, when they sit in one.
    pub source: Option<PathBuf>,
    /// The run directory the resumed run writes.
    pub out: PathBuf,
    /// Whether `out` is a new directory (a resume with `--out` elsewhere).
    pub new_dir: bool,
}

impl Resume {
    /// Resolves `from` (a run directory or a checkpoint file); `out` writes
    /// the resumed run elsewhere, `updates` sets a new total.
    pub fn resolve(from: &Path, out: Option<&Path>, updates: Option<u32>) -> Result<Self> {
        let population = from.is_dir()
            && RunDir {
                path: from.to_path_buf(),
            }
            .is_population();
        let (cfg, cks, source, target) = if population {
            let (cfg, cks) = population::checkpoints(&RunDir {
                path: from.to_path_buf(),
            })?;
            let target = out.unwrap_or(from).to_path_buf();
            (cfg, cks, Some(from.to_path_buf()), target)
        } else {
            let (ck_path, target) = single_source(from, out)?;
            let ck = Checkpoint::load(&ck_path)?;
            let source = RunDir::of_checkpoint(&ck_path);
            (ck.config.clone(), vec![(ck, ck_path)], source, target)
        };
        let cfg = match updates {
            Some(u) => cfg.with_overrides(&[format!("train.updates={u}")])?,
            None => cfg,
        };
        let (ck0, ck0_path) = &cks[0];
        if ck0.update >= cfg.train.updates {
            bail!(
                Input,
                "{} is at update {} of {}: nothing left to run (--updates N sets a new total)",
                ck0_path.display(),
                ck0.update,
                cfg.train.updates
            );
        }
        let new_dir = out.is_some() && source.as_deref() != Some(target.as_path());
        Ok(Resume {
            cfg,
            cks,
            source,
            out: target,
            new_dir,
        })
    }

    /// The update the checkpoints hold.
    pub fn update(&self) -> u32 {
        self.cks[0].0.update
    }

    /// Opens the run directory the resumed run writes: the one it continues,
    /// or a new one carrying the metrics so far. Checkpoints past the one
    /// resumed belong to the run being replaced, and go.
    pub fn open_dir(&self) -> Result<RunDir> {
        let agents = self.cfg.population.agents as usize;
        let population = agents > 1;
        let dir = if self.new_dir {
            let d = RunDir::create(&self.out)?;
            if let Some(src) = &self.source {
                d.copy_metrics_from(src)?;
                crate::out::tensorboard::copy_events(src, &d.path)?;
                let src = RunDir { path: src.clone() };
                for k in (0..agents).filter(|_| population) {
                    let to = RunDir::create(&d.agent_path(k))?;
                    to.copy_metrics_from(&src.agent_path(k))?;
                    crate::out::tensorboard::copy_events(&src.agent_path(k), &to.path)?;
                }
            }
            d
        } else {
            RunDir::open(&self.out)?
        };
        let update = self.update();
        dir.remove_checkpoints_after(update);
        for k in (0..agents).filter(|_| population) {
            RunDir {
                path: dir.agent_path(k),
            }
            .remove_checkpoints_after(update);
        }
        Ok(dir)
    }
}

/// The checkpoint a one-agent resume starts from, and the directory it writes.
fn single_source(from: &Path, out: Option<&Path>) -> Result<(PathBuf, PathBuf)> {
    let agent_of = |what: &str, pop: &Path, k: usize| {
        Error::input(format!(
            "{} is agent {k}'s {what} in the population {}: resume the population with --resume {1}, or continue this agent alone with --out NEW_DIR",
            from.display(),
            pop.display()
        ))
    };
    if from.is_dir() {
        if let (None, Some((pop, k))) = (out, RunDir::population_of(from)) {
            return Err(agent_of("directory", &pop, k));
        }
        let ck = RunDir::open(from)?
            .latest_checkpoint()
            .or_checkpoint_with(|| {
                format!("{} has no checkpoints to resume from", from.display())
            })?;
        return Ok((ck, out.unwrap_or(from).to_path_buf()));
    }
    if !from.exists() {
        bail!(
            Input,
            "--resume {}: no such file or directory",
            from.display()
        );
    }
    let run = RunDir::of_checkpoint(from);
    if let (None, Some((pop, k))) = (out, run.as_deref().and_then(RunDir::population_of)) {
        return Err(agent_of("checkpoint", &pop, k));
    }
    match (out, run) {
        (Some(o), _) => Ok((from.to_path_buf(), o.to_path_buf())),
        (None, Some(run)) => Ok((from.to_path_buf(), run)),
        (None, None) => bail!(
            Input,
            "--resume {}: the checkpoint is not inside a run directory; give --out DIR for the resumed run",
            from.display()
        ),
    }
}
