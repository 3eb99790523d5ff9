//! A training run as a library object: it starts from a config (or resumes
//! from a run directory or checkpoint file) on an engine, writes its run
//! directory ([`crate::run::dir`]), steps one update at a time, checkpoints on
//! its cadence and prunes, stops cleanly when asked (Ctrl-C), and ends with a
//! typed [`RunSummary`]. The CLI's `train`, and every other face, is a thin
//! layer over it:
//!
//! ```no_run
//! use gridnav::{device, config::Config, gpu::adapter::AdapterRequest, run::{Plan, Run}};
//! let cfg = Config::preset("smoke")?;
//! let device = device::open(&AdapterRequest::from_flags_and_env(None, None, None)?)?;
//! let mut run = Run::start(Plan::new(cfg, "smoke", Some("runs/smoke".into()))?, device)?;
//! while !run.is_finished() {
//!     let step = run.step()?;
//!     println!("{}", step.metrics.line());
//! }
//! let summary = run.finish()?;
//! println!("{:?}", summary.status);
//! # Ok::<(), gridnav::Error>(())
//! ```

mod curve;
pub mod dir;
mod follower;
mod population;
mod resume;
pub mod summary;
mod trained;

pub use curve::{curve_points, curve_title, write_curve};
pub use follower::follow;
pub use population::sweep_values;
pub use summary::{RunSummary, Status, SCHEMA_VERSION};
pub use trained::{held_out_maps, Trained, EVAL_SEED_OFFSET};

use crate::config::{value_name, Checked};
use crate::device::Opened;
use crate::dist::Transport;
use crate::error::{Error, Result};
use crate::learn::checkpoint::Checkpoint;
use crate::learn::trainer::{check_fits, Trainer};
use crate::out::metrics::Metrics;
use crate::out::tensorboard::TensorBoardLog;
use crate::run::dir::{MetricsLog, RunDir};
use population::Population;
use resume::Resume;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// The caller's input: whatever fails before a run starts (a layer still on
/// `anyhow` included), as the CLI's exit code 2 has always meant.
/// That includes the directory and the files a start writes.
fn input<T, E: Into<Error>>(r: std::result::Result<T, E>) -> Result<T> {
    r.map_err(|e| e.into().as_input())
}

/// A failure of the run: a device error keeps its class, anything else
/// (a layer still on `anyhow` included) is [`Error::Failed`].
fn failed<T, E: Into<Error>>(r: std::result::Result<T, E>) -> Result<T> {
    r.map_err(|e| e.into().as_failure())
}

/// A run resolved and checked before any engine starts: its config, and
/// where it starts from and writes to.
pub struct Plan {
    cfg: Checked,
    /// The run's name (default paths, `preset` in the summary).
    name: String,
    out: Option<PathBuf>,
    resume: Option<Resume>,
    /// The map file's maps (a new run with `env.map = "file"`).
    bank: Vec<u32>,
}

impl Plan {
    /// A new run of `cfg`, named `name` (the preset or config file), into
    /// `out` (default `runs/<name>-<UTC timestamp>`). A bad config or map
    /// file is refused here, before any engine starts.
    pub fn new(cfg: Checked, name: &str, out: Option<PathBuf>) -> Result<Plan> {
        let bank = crate::env::map_file::load(&cfg)?;
        Ok(Plan {
            cfg,
            name: name.to_string(),
            out,
            resume: None,
            bank,
        })
    }

    /// A resume of the run in directory `from` (its newest checkpoint; a
    /// population's newest update all agents have) or of checkpoint file
    /// `from`; `out` writes the continued run into a new directory (with the
    /// metrics so far), `updates` sets a new total.
    pub fn resume(from: &Path, out: Option<PathBuf>, updates: Option<u32>) -> Result<Plan> {
        let r = Resume::resolve(from, out.as_deref(), updates)?;
        Ok(Plan {
            cfg: r.cfg.clone(),
            name: "resumed".into(),
            out: Some(r.out.clone()),
            resume: Some(r),
            bank: Vec::new(),
        })
    }

    /// A resume that goes on with new values of the keys in
    /// [`RESUME_CHANGEABLE`] (`section.key=value`, as `--set`), e.g. a
    /// Population Based Training trial that loads another trial's checkpoint
    /// and keeps its own learning rate. Every other key stays the
    /// checkpoint's; a key a population sweeps is refused (each agent has its own).
    pub fn with_changes(mut self, sets: &[String]) -> Result<Plan> {
        let Some(r) = self.resume.as_mut() else {
            return Err(Error::input(
                "only a resume takes changes to its checkpoint's config: a new run takes them in its config",
            ));
        };
        let swept: Vec<String> = input(self.cfg.sweeps())?
            .into_iter()
            .map(|s| s.key)
            .collect();
        for set in sets {
            let key = set.split_once('=').map_or(set.as_str(), |(k, _)| k).trim();
            if !RESUME_CHANGEABLE.contains(&key) {
                return Err(Error::Input(format!(
                    "'{key}' cannot change on a resume (the checkpoint's state depends on it): only {} can",
                    RESUME_CHANGEABLE.join(", ")
                )));
            }
            if swept.iter().any(|k| k == key) {
                return Err(Error::Input(format!(
                    "'{key}' is swept over the population's agents: it cannot change for all of them on a resume"
                )));
            }
        }
        self.cfg = input(self.cfg.with_overrides(sets))?;
        r.cfg = self.cfg.clone();
        // Each agent's checkpoint holds its own config, which the trainer
        // checks against the run's: they change together.
        for (ck, _) in &mut r.cks {
            ck.config = input(ck.config.with_overrides(sets))?;
        }
        Ok(self)
    }

    /// The run's config.
    pub fn config(&self) -> &Checked {
        &self.cfg
    }

    /// The trainer this plan starts (or resumes) on `engine`; `notes` gets a
    /// line when the checkpoint was written on another engine.
    fn trainer(
        &self,
        engine: Box<dyn crate::engine::recording::Engine>,
        mut transport: Option<Box<dyn Transport>>,
        notes: &mut Vec<String>,
    ) -> Result<Trainer> {
        input(check_fits(&self.cfg, &*engine))?;
        if let Some(t) = transport.as_mut() {
            input(crate::dist::check_job(&self.cfg, &mut **t))?;
        }
        let cfg = self.cfg.clone();
        match &self.resume {
            Some(r) => {
                let (ck, path) = &r.cks[0];
                if ck.engine != engine.results_id() {
                    notes.push(format!(
                        "note: {} was written on {}, resuming on {}: the run goes on, but not bit for bit as it would have",
                        path.display(),
                        ck.engine,
                        engine.describe()
                    ));
                }
                let cks: Vec<Checkpoint> = r.cks.iter().map(|c| c.0.clone()).collect();
                failed(Trainer::from_checkpoints_on(cfg, &cks, engine, transport))
            }
            None => failed(Trainer::with_map_bank_on(
                cfg,
                engine,
                self.bank.clone(),
                transport,
            )),
        }
    }
}

/// The config keys a resume may change ([`Plan::with_changes`]): learning
/// settings that only the loss and Adam's step read, so the checkpoint's
/// parameters, Adam moments and env states stay valid under new values, and
/// how the run is recorded.
pub const RESUME_CHANGEABLE: [&str; 8] = [
    "train.lr",
    "train.ent_coef",
    "train.clip_coef",
    "train.vf_coef",
    "train.max_grad_norm",
    "run.checkpoint_every",
    "run.keep_checkpoints",
    "run.tensorboard",
];

/// What every summary of the run shares.
#[derive(Clone, Debug)]
struct Header {
    preset: String,
    adapter: String,
    backend: String,
    engine: String,
}

impl Header {
    fn summary(&self, status: Status, seed: u32, updates: u32) -> RunSummary {
        RunSummary {
            schema_version: SCHEMA_VERSION,
            gridnav_version: env!("CARGO_PKG_VERSION").into(),
            status,
            preset: self.preset.clone(),
            adapter: self.adapter.clone(),
            backend: self.backend.clone(),
            engine: self.engine.clone(),
            seed,
            updates,
            env_steps: None,
            episodes: None,
            resumed_from_update: None,
            wall_time_s: None,
            sps: None,
            final_metrics: None,
            checkpoint: None,
            population: None,
            agents: None,
            population_dir: None,
            agent: None,
            values: None,
            stopped: None,
            generalization: None,
        }
    }
}

/// What one update of a run gave.
#[derive(Clone, Debug)]
pub struct StepReport {
    /// The run's metrics (a population: the mean over its learning agents).
    pub metrics: Metrics,
    /// A population's best agent of the update and its return.
    pub best: Option<(usize, f64)>,
    /// Lines worth showing the user: agents that stopped, a curve that failed to draw.
    pub warnings: Vec<String>,
    /// The checkpoint written after this update, if one was (a population: a glob over its agents).
    pub checkpoint: Option<String>,
}

/// A training run writing its run directory (see the module docs).
pub struct Run {
    trainer: Trainer,
    dir: RunDir,
    log: MetricsLog,
    /// The event files (`run.tensorboard`).
    tb: Option<TensorBoardLog>,
    pop: Option<Population>,
    header: Header,
    resumed_from: Option<u32>,
    notes: Vec<String>,
    started: Instant,
    steps_before: u64,
    last: Option<Metrics>,
    /// The newest checkpoint: its update and (one agent) file.
    last_ck: Option<(u32, PathBuf)>,
    stop: Arc<AtomicBool>,
    interrupted: bool,
}

impl Run {
    /// Starts `plan` on `device`: builds the trainer (or restores it from the
    /// checkpoints), then makes or opens the run directory, so a run that
    /// cannot start leaves no directory behind.
    pub fn start(plan: Plan, device: Opened) -> Result<Run> {
        Self::start_on(plan, device, None)
    }

    /// [`Run::start`] as rank 0 of a sharded run (`train.shards`) whose
    /// other processes run [`follow`] over `transport`: this one alone writes
    /// the run directory; its checkpoints hold every shard's envs.
    pub fn start_on(
        plan: Plan,
        device: Opened,
        transport: Option<Box<dyn Transport>>,
    ) -> Result<Run> {
        let engine_name = device.engine.describe();
        let mut notes = Vec::new();
        let trainer = plan.trainer(device.engine, transport, &mut notes)?;
        let dir = match &plan.resume {
            Some(r) => input(r.open_dir())?,
            None => input(RunDir::create(
                &plan.out.unwrap_or_else(|| RunDir::default_path(&plan.name)),
            ))?,
        };
        // A resumed run keeps the name its first summary gave it.
        let preset = match &plan.resume {
            None => plan.name,
            Some(_) => dir.read_summary().map_or(plan.name, |s| s.preset),
        };
        let start_update = trainer.updates_done();
        input(dir.write_config(&plan.cfg))?;
        let log = input(dir.metrics_log(start_update))?;
        let tb = plan.cfg.run.tensorboard;
        let tb = input(
            tb.then(|| TensorBoardLog::open(&dir.path, start_update))
                .transpose(),
        )?;
        let pop = match trainer.agent_count() > 1 {
            true => Some(input(Population::open(&dir, &trainer, start_update))?),
            false => None,
        };
        let last_ck = plan
            .resume
            .as_ref()
            .map(|r| (r.update(), r.cks[0].1.clone()));
        Ok(Run {
            steps_before: trainer.env_steps_done(),
            trainer,
            dir,
            log,
            tb,
            pop,
            header: Header {
                preset,
                adapter: device.adapter,
                backend: device.backend,
                engine: engine_name,
            },
            resumed_from: plan.resume.as_ref().map(Resume::update),
            notes,
            started: Instant::now(),
            last: None,
            last_ck,
            stop: Arc::new(AtomicBool::new(false)),
            interrupted: false,
        })
    }

    /// Notes for the user from the start (a resume on another engine).
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The run directory.
    pub fn dir(&self) -> &Path {
        &self.dir.path
    }

    pub fn config(&self) -> &Checked {
        self.trainer.config()
    }

    pub fn trainer(&self) -> &Trainer {
        &self.trainer
    }

    /// The trainer, e.g. to switch profiling on.
    pub fn trainer_mut(&mut self) -> &mut Trainer {
        &mut self.trainer
    }

    /// Updates done, this session and the ones it resumed.
    pub fn updates_done(&self) -> u32 {
        self.trainer.updates_done()
    }

    /// The update this session started from (0 for a new run).
    pub fn start_update(&self) -> u32 {
        self.resumed_from.unwrap_or(0)
    }

    pub fn total_updates(&self) -> u32 {
        self.config().train.updates
    }

    /// Setting this flag (from another thread or a signal handler) makes the
    /// run checkpoint after the update in progress and finish as interrupted.
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    /// Ctrl-C sets [`Run::stop_flag`]; a second Ctrl-C exits the process at
    /// once (exit code 130). For command-line faces: it installs process-wide handlers.
    pub fn stop_on_ctrl_c(&self) -> anyhow::Result<()> {
        use signal_hook::{consts::SIGINT, flag};
        flag::register_conditional_shutdown(SIGINT, 130, self.stop.clone())?;
        flag::register(SIGINT, self.stop.clone())?;
        Ok(())
    }

    /// Whether every update ran, or a stop was asked for and checkpointed.
    pub fn is_finished(&self) -> bool {
        self.interrupted || self.updates_done() >= self.total_updates()
    }

    /// One line naming what runs where: algorithm, engine, envs, map, updates, directory.
    pub fn start_line(&self) -> String {
        let cfg = self.config();
        let (t, e) = (&cfg.train, &cfg.env);
        let k_agents = self.trainer.agent_count();
        let who = match k_agents > 1 {
            true => format!("{k_agents} agents x {} envs", t.num_envs / k_agents as u32),
            false => format!("{} envs", t.num_envs),
        };
        format!(
            "gridnav {}: {} on {}, {who} x {} steps, {}x{} {} map, updates {}..{} -> {}",
            env!("CARGO_PKG_VERSION"),
            value_name(&t.algo),
            self.header.engine,
            t.rollout_len,
            e.width,
            e.height,
            value_name(&e.map),
            self.start_update() + 1,
            t.updates,
            self.dir.path.display()
        )
    }

    /// Runs one update: appends its metrics, checkpoints when the cadence,
    /// the last update or a stop asks for it. A failed update writes a
    /// `failed` summary and names the last good checkpoint.
    pub fn step(&mut self) -> Result<StepReport> {
        if self.is_finished() {
            return Err(Error::Input(format!(
                "the run in {} is finished: resume it with a new total of updates",
                self.dir.path.display()
            )));
        }
        let report = self.step_inner();
        if let Err(e) = &report {
            let _ = self.write_summaries(Status::Failed);
            let kept = self
                .checkpoint_name()
                .map_or("no checkpoint was written yet".into(), |p| {
                    format!("the last good checkpoint is {p}")
                });
            return Err(Error::Failed(format!("{e}; {kept}")));
        }
        report
    }

    fn step_inner(&mut self) -> Result<StepReport> {
        let m = failed(self.trainer.update())?;
        self.log.append(&m)?;
        if let Some(tb) = &mut self.tb {
            tb.append(&m)?;
        }
        let mut warnings = match &mut self.pop {
            Some(p) => p.record(&self.trainer)?,
            None => Vec::new(),
        };
        let done = self.trainer.updates_done();
        // A stop asked during the last update just lets the run complete.
        self.interrupted = self.stop.load(Ordering::SeqCst) && done < self.total_updates();
        let every = self.config().run.checkpoint_every;
        let due =
            self.interrupted || done == self.total_updates() || (every > 0 && done % every == 0);
        if due {
            failed(self.checkpoint(&mut warnings))?;
        }
        self.last = Some(m.clone());
        Ok(StepReport {
            metrics: m,
            best: self.best_of_update(),
            warnings,
            checkpoint: due.then(|| self.checkpoint_name()).flatten(),
        })
    }

    /// Writes a checkpoint of the run as it is now, between updates: the
    /// same files as the cadence writes (a population: every agent's), pruned
    /// the same way, and returns [`Run::checkpoint_name`]. A resume from it
    /// goes on bit for bit as this run does. When this update has one in
    /// this run's directory already, that one is returned; before the first
    /// update there is nothing to save.
    pub fn checkpoint_now(&mut self) -> Result<String> {
        let done = self.updates_done();
        // A run resumed into a new directory names its source's file until it writes its own.
        let have = self
            .last_ck
            .as_ref()
            .is_some_and(|(u, p)| *u == done && p.starts_with(&self.dir.path));
        if !have {
            if done == 0 {
                return Err(Error::input(
                    "no update has run yet: there is nothing to checkpoint",
                ));
            }
            // The curve is redrawn on the cadence and at the end; a caller
            // that checkpoints every update need not pay for it each time.
            failed(self.save_checkpoints())?;
        }
        Ok(self
            .checkpoint_name()
            .expect("a checkpoint was just written"))
    }

    /// Writes every agent's checkpoint of this update, then prunes, then redraws the curve.
    fn checkpoint(&mut self, warnings: &mut Vec<String>) -> anyhow::Result<()> {
        self.save_checkpoints()?;
        let curve = match &self.pop {
            Some(p) => p.write_curve(&self.trainer),
            None => write_curve(&self.dir, self.config()),
        };
        if let Err(e) = curve {
            warnings.push(format!("warning: {e:#}"));
        }
        Ok(())
    }

    /// Writes every agent's checkpoint of this update, then prunes.
    fn save_checkpoints(&mut self) -> anyhow::Result<()> {
        use anyhow::Context;
        let done = self.trainer.updates_done();
        let cks = self.trainer.agent_checkpoints()?;
        let own = |k: usize| self.pop.as_ref().map_or(&self.dir, |p| p.dir(k));
        let mut path = self.dir.checkpoint_path(done);
        for (k, ck) in cks.iter().enumerate() {
            path = own(k).checkpoint_path(done);
            ck.save(&path).context("keeping the previous checkpoint")?;
        }
        // Pruned only once every agent has this update, so a crash in
        // between leaves an update that all agents share.
        for k in 0..cks.len() {
            own(k).prune_checkpoints(self.config().run.keep_checkpoints);
        }
        self.last_ck = Some((done, path));
        Ok(())
    }

    /// The newest checkpoint's path; a population's as a glob over its agents.
    pub fn checkpoint_name(&self) -> Option<String> {
        let (u, p) = self.last_ck.as_ref()?;
        Some(match self.pop.is_some() {
            true => format!(
                "{}/agents/agent-*/checkpoints/update-{u:06}.safetensors",
                self.dir.path.display()
            ),
            false => p.display().to_string(),
        })
    }

    fn best_of_update(&self) -> Option<(usize, f64)> {
        self.pop.as_ref()?;
        self.trainer
            .agent_metrics()
            .iter()
            .enumerate()
            .filter_map(|(k, m)| Some((k, m.as_ref()?.mean_return?)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// Ends the run: `completed` when every update ran, else `interrupted`
    /// (checkpointing first when the last update has none). Writes and returns the summary.
    pub fn finish(mut self) -> Result<RunSummary> {
        let done = self.updates_done();
        let status = match done >= self.total_updates() {
            true => Status::Completed,
            false => Status::Interrupted,
        };
        if done > self.start_update() && self.last_ck.as_ref().map(|c| c.0) != Some(done) {
            let mut warnings = Vec::new();
            failed(self.checkpoint(&mut warnings))?;
        }
        failed(self.write_summaries(status))
    }

    /// The run's summary now.
    fn summary(&self, status: Status) -> RunSummary {
        let wall = self.started.elapsed().as_secs_f64();
        let steps = self.trainer.env_steps_done() - self.steps_before;
        let t = &self.trainer;
        let mut s = self
            .header
            .summary(status, t.config().train.seed, t.updates_done());
        s.env_steps = Some(t.env_steps_done());
        s.episodes = Some(t.episodes_done());
        s.resumed_from_update = self.resumed_from;
        s.wall_time_s = Some(wall);
        s.sps = Some(steps as f64 / wall.max(1e-9));
        s.final_metrics = self.last.clone();
        s.checkpoint = self.checkpoint_name();
        if let Some(p) = &self.pop {
            let (info, rows) = p.table(t, self.last_ck.as_ref().map(|c| c.0));
            s.population = Some(info);
            s.agents = Some(rows);
        }
        s
    }

    /// The run's `summary.json` and, in a population, every agent's.
    fn write_summaries(&self, status: Status) -> anyhow::Result<RunSummary> {
        let s = self.summary(status);
        self.dir.write_summary(&s)?;
        if let Some(p) = &self.pop {
            p.write_summaries(
                &self.trainer,
                &self.header,
                status,
                self.last_ck.as_ref().map(|c| c.0),
            )?;
        }
        Ok(s)
    }
}
