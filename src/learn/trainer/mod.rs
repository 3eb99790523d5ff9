//! One update at a time, in its phases, each a file: ROLLOUT (`rollout.rs`)
//! and ADVANTAGE (`advantages.rs`, GAE) recorded to go out with the first
//! LEARN submission, LEARN (`update.rs`: one submission per minibatch, Adam
//! on the host), then the METRICS and the state carried between updates
//! (`bookkeeping.rs`); the engine buffers they share are set up in
//! `buffers.rs`. Everything runs as recordings on either engine.
//! An update works on a copy of what it changes and keeps it only when it
//! succeeds.

mod advantages;
mod bookkeeping;
mod buffers;
mod rollout;
mod update;

pub use buffers::check_fits;

use crate::config::{Checked, Sizes};
use crate::dist::{Shards, Transport};
use crate::engine::recording::Engine;
use crate::engine::shaders::ShaderDims;
use crate::learn::adam::Adam;
use crate::learn::checkpoint::Checkpoint;
use crate::out::metrics::Metrics;
use crate::{Error, Result};
use bookkeeping::Staged;
use buffers::Buffers;
use std::time::Instant;

/// One agent of the run: the single-agent run it reproduces bit for bit
/// (its own config) and what it carries between updates.
#[derive(Clone, Debug)]
struct Agent {
    cfg: Checked,
    state: AgentState,
}

/// What an agent carries between updates; an update works on a copy
/// ([`Staged`]) and keeps it only when the update succeeds.
#[derive(Clone, Debug)]
struct AgentState {
    adam: Adam,
    episodes: u64,
    last_episode_stats: [Option<f64>; 3],
    /// Why the agent stopped learning, when it did.
    stopped: Option<String>,
}

/// Trains K agents (a population; K = 1 is a plain run) side by side: one
/// rollout, one GAE and one gradient dispatch per minibatch serve them all,
/// and the host runs K Adam steps.
pub struct Trainer {
    cfg: Checked,
    dims: ShaderDims,
    /// Per agent (a sharded run: per shard): every agent has the same sizes.
    sizes: Sizes,
    /// Envs on this engine: all of them, or a sharded run's local shards'.
    n_envs: u32,
    /// The kernels' agent blocks (`dims.agents`): the K agents, or a sharded
    /// run's local shards (one agent's envs, parameters repeated per block).
    blocks: usize,
    /// A sharded run's shards on this process and the exchange between them.
    shards: Option<Shards>,
    engine: Box<dyn Engine>,
    b: Buffers,
    /// `[K][agent_params]`
    params: Vec<f32>,
    agents: Vec<Agent>,
    update: u32,
    use_scan: bool,
    last_timing: UpdateTiming,
    last_agent_metrics: Vec<Option<Metrics>>,
    buffer_bytes: u64,
    /// `[file_maps][map_words]` the map file's maps (empty for other generators).
    bank: Vec<u32>,
}

/// Where the last update's wall time went.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateTiming {
    /// The whole update.
    pub total_s: f64,
    /// Inside the engine: uploads, submits, kernels and readbacks (the CPU
    /// backend: the twins). The rest is the host's: Adam, clipping, shuffles.
    pub engine_s: f64,
}

/// A trainer that could not be set up, and the engine it was given, with
/// whatever buffers the attempt created released: a caller can start
/// another run on it (a benchmark's next size, say). `?` turns it into its
/// [`Error`].
pub struct EngineBack {
    pub error: Error,
    pub engine: Box<dyn Engine>,
}

impl std::fmt::Debug for EngineBack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EngineBack")
            .field("error", &self.error)
            .field("engine", &self.engine.describe())
            .finish()
    }
}

impl std::fmt::Display for EngineBack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.error.fmt(f)
    }
}

impl From<EngineBack> for Error {
    fn from(e: EngineBack) -> Error {
        e.error
    }
}

/// For callers still on `anyhow` (an engine is not `Send`, so `EngineBack`
/// cannot be a std error anyhow takes as it is).
impl From<EngineBack> for anyhow::Error {
    fn from(e: EngineBack) -> anyhow::Error {
        anyhow::Error::new(e.error)
    }
}

/// An engine's failure, its class (a device fault, a recording the
/// contracts refused) as the engine gave it.
fn device(e: Error) -> Error {
    e
}

/// [`device`] with `context` in front.
fn on_device<T>(r: Result<T>, context: &str) -> Result<T> {
    r.map_err(|e| device(e).context(context))
}

impl Trainer {
    /// Sets up buffers, initial parameters and every env on `engine`; when
    /// that fails, the engine comes back with the error.
    pub fn new(cfg: Checked, engine: Box<dyn Engine>) -> Result<Self, EngineBack> {
        let bank = match crate::env::map_file::load(&cfg) {
            Ok(bank) => bank,
            Err(e) => {
                // A map file the config names is the caller's input.
                let error = e;
                return Err(EngineBack { error, engine });
            }
        };
        Self::with_map_bank(cfg, engine, bank)
    }

    /// [`Trainer::new`] with the map file's maps already read
    /// ([`crate::env::map_file::load`]; empty unless `env.map = "file"`).
    pub fn with_map_bank(
        cfg: Checked,
        engine: Box<dyn Engine>,
        bank: Vec<u32>,
    ) -> Result<Self, EngineBack> {
        Self::with_map_bank_on(cfg, engine, bank, None)
    }

    /// [`Trainer::with_map_bank`] as one process of a sharded run
    /// (`train.shards`): `transport` reaches the other processes (`None`:
    /// this one holds every shard).
    pub fn with_map_bank_on(
        cfg: Checked,
        engine: Box<dyn Engine>,
        bank: Vec<u32>,
        transport: Option<Box<dyn Transport>>,
    ) -> Result<Self, EngineBack> {
        let mut trainer = Self::with_buffers(cfg, engine, bank, transport)?;
        match trainer.start_envs() {
            Ok(()) => Ok(trainer),
            Err(error) => Err(trainer.give_back(error)),
        }
    }

    /// Continues the run a checkpoint holds, on `engine`; with the engine that
    /// wrote it, the run goes on bit for bit as if it had never stopped.
    pub fn from_checkpoint(ck: &Checkpoint, engine: Box<dyn Engine>) -> Result<Self, EngineBack> {
        Self::from_checkpoints(ck.config.clone(), std::slice::from_ref(ck), engine)
    }

    /// Continues a population from its agents' checkpoints (one per agent, in
    /// agent order, all of the same update); `cfg` is the population's config.
    pub fn from_checkpoints(
        cfg: Checked,
        cks: &[Checkpoint],
        engine: Box<dyn Engine>,
    ) -> Result<Self, EngineBack> {
        Self::from_checkpoints_on(cfg, cks, engine, None)
    }

    /// [`Trainer::from_checkpoints`] as one process of a sharded run: the
    /// checkpoint holds every shard's envs, this process takes its own.
    pub fn from_checkpoints_on(
        cfg: Checked,
        cks: &[Checkpoint],
        engine: Box<dyn Engine>,
        transport: Option<Box<dyn Transport>>,
    ) -> Result<Self, EngineBack> {
        if cks.is_empty() || cks.len() != cfg.population.agents as usize {
            let error = Error::checkpoint(format!(
                "{} agent checkpoints for a population of {}",
                cks.len(),
                cfg.population.agents
            ));
            return Err(EngineBack { error, engine });
        }
        // The maps a file-map run trained on travel with its checkpoints.
        let mut trainer = Self::with_buffers(cfg, engine, cks[0].bank.clone(), transport)?;
        match trainer.restore(cks) {
            Ok(()) => Ok(trainer),
            Err(error) => Err(trainer.give_back(error)),
        }
    }

    /// This trainer's engine, its buffers released, with `error`.
    fn give_back(self, error: Error) -> EngineBack {
        EngineBack {
            error,
            engine: self.into_engine(),
        }
    }

    pub fn config(&self) -> &Checked {
        &self.cfg
    }

    /// Every agent's parameters, `[K][agent_params]` (layout of one agent in
    /// [`crate::learn::model::tensors`]).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Agents in the run.
    pub fn agent_count(&self) -> usize {
        self.agents.len()
    }

    /// Agent `k`, or the caller's error when the run has no such agent.
    fn agent(&self, k: usize) -> Result<&Agent> {
        self.agents.get(k).ok_or_else(|| {
            Error::input(format!(
                "agent {k}: the run has {} agent{} (0..{})",
                self.agents.len(),
                if self.agents.len() == 1 { "" } else { "s" },
                self.agents.len()
            ))
        })
    }

    /// Every agent's own config, in agent order.
    pub fn agent_configs(&self) -> impl ExactSizeIterator<Item = &Checked> + '_ {
        self.agents.iter().map(|a| &a.cfg)
    }

    /// Agent `k`'s own config: the single-agent run it reproduces.
    pub fn agent_config(&self, k: usize) -> Result<&Checked> {
        Ok(&self.agent(k)?.cfg)
    }

    /// Agent `k`'s parameters.
    pub fn agent_params(&self, k: usize) -> Result<&[f32]> {
        self.agent(k)?;
        let p = self.dims.agent_params() as usize;
        Ok(&self.params[k * p..(k + 1) * p])
    }

    /// Agent `k`'s optimiser state.
    pub fn agent_adam(&self, k: usize) -> Result<&Adam> {
        Ok(&self.agent(k)?.state.adam)
    }

    /// Why agent `k` stopped learning (a non-finite gradient or parameter), if it did.
    pub fn agent_stopped(&self, k: usize) -> Result<Option<&str>> {
        Ok(self.agent(k)?.state.stopped.as_deref())
    }

    /// Each agent's metrics of the last update (`None` for a stopped agent).
    pub fn agent_metrics(&self) -> &[Option<Metrics>] {
        &self.last_agent_metrics
    }

    pub fn engine_name(&self) -> String {
        self.engine.describe()
    }

    /// Updates done so far.
    pub fn updates_done(&self) -> u32 {
        self.update
    }

    /// A sharded run's shards on this process (rank, gradient exchange timings).
    pub fn shards(&self) -> Option<&Shards> {
        self.shards.as_ref()
    }

    /// Where the last update's time went.
    pub fn last_timing(&self) -> UpdateTiming {
        self.last_timing
    }

    /// Gives the engine back with this run's buffers released, e.g. to start
    /// another run (of any network or map size) on the same device.
    pub fn into_engine(mut self) -> Box<dyn Engine> {
        for id in self.b.all() {
            self.engine.release(id);
        }
        self.engine
    }

    /// The engine, e.g. to switch profiling on.
    pub fn engine_mut(&mut self) -> &mut dyn Engine {
        &mut *self.engine
    }

    /// Bytes of every buffer this run allocated on the engine.
    pub fn buffer_bytes(&self) -> u64 {
        self.buffer_bytes
    }

    /// Env steps so far, all envs together.
    pub fn env_steps_done(&self) -> u64 {
        self.cfg.train.num_envs as u64 * self.cfg.train.rollout_len as u64 * self.update as u64
    }

    /// Episodes finished so far, all envs together.
    pub fn episodes_done(&self) -> u64 {
        self.agents.iter().map(|a| a.state.episodes).sum()
    }

    /// Runs one update of every agent and returns the run's metrics: with one
    /// agent its own, with several the mean over the agents still learning
    /// (env steps, SPS and episodes summed); [`Trainer::agent_metrics`] has each.
    /// With several agents, one whose gradient or parameters turn non-finite
    /// stops learning and the others go on; with one, that is an error.
    ///
    /// An update that fails changes nothing the trainer holds: updates done,
    /// parameters, Adam states, episode counts, stopped agents and last
    /// metrics are as before, and the envs on the engine are put back as the
    /// rollout found them (they are copied aside first), so a checkpoint or
    /// another try continues from the state before the failed update. Only
    /// the rollout's scratch (observations, transitions, advantages) and the
    /// parameter buffer differ, and the next update overwrites both before it
    /// reads them. An engine that fails before its first run returns, or mid
    /// first run (a lost device), cannot say what ran: then the envs are left
    /// as they are.
    pub fn update(&mut self) -> Result<Metrics> {
        let start = Instant::now();
        let update = self.update + 1;
        let mut staged = Staged {
            params: self.params.clone(),
            states: self.agents.iter().map(|a| a.state.clone()).collect(),
        };
        // ROLLOUT and ADVANTAGE: recorded here, submitted with LEARN's first minibatch.
        let mut rec = crate::engine::recording::Recording::default();
        let ep_stats = self.record_rollout(&mut rec);
        let (ev, adv) = self.record_advantages(&mut rec);
        let reads = bookkeeping::RolloutReads { ep_stats, ev, adv };
        let mut rolled_out = false;
        // LEARN, then METRICS and the shards' end-of-update checks.
        let result = self
            .learn(update, rec, &reads, &mut staged, &mut rolled_out)
            .and_then(|learned| self.metrics(update, start, reads, learned, &mut staged))
            .and_then(|done| self.check_shards_synced(update, &staged).map(|()| done));
        match result {
            Ok(done) => Ok(self.keep(update, staged, done)),
            Err(e) if rolled_out => match self.restore_envs() {
                Ok(()) => Err(e),
                Err(r) => Err(e.context(format!(
                    "and putting the envs back failed too ({r:#}): this trainer's envs are past its update count"
                ))),
            },
            Err(e) => Err(e),
        }
    }
}
