//! One update at a time (DESIGN section 3), in its phases: ROLLOUT and
//! ADVANTAGE recorded to go out with the first LEARN submission, LEARN (one
//! submission per minibatch, Adam on the host), METRICS; as recordings that
//! run on either engine. An update works on a copy of what it changes and
//! keeps it only when it succeeds.

use crate::config::{Algo, Checked, GaeKernel, Sizes};
use crate::cpu::shuffle::epoch_key;
use crate::dist::{shard_stream, Local, Shards, Transport};
use crate::engine::bindings::*;
use crate::engine::consts::{
    ENV_THREADS, EV_GROUPS, LOSS_A2C, LOSS_PPO, N_STATS, STAT_ACTOR_LOSS, STAT_APPROX_KL,
    STAT_CLIP_FRAC, STAT_CRITIC_LOSS, STAT_ENTROPY,
};
use crate::engine::layout::*;
use crate::engine::recording::{BufferId, BufferKind, DownloadId, Downloads, Engine, Recording};
use crate::engine::shaders::ShaderDims;
use crate::learn::adam::{annealed_lr, clip_grad_norm, Adam};
use crate::learn::checkpoint::Checkpoint;
use crate::learn::model::init_params;
use crate::out::metrics::Metrics;
use anyhow::{bail, Context};
use std::borrow::Cow;
use std::time::Instant;

/// The engine's buffers for one run; shapes in the comments (K agents, N
/// envs in all, B = N / K * T samples per agent).
struct Buffers {
    envp: BufferId,
    /// `[K]` AgentParams
    agents: BufferId,
    /// `[K][agent_params]`
    params: BufferId,
    /// `[N]`
    env_state: BufferId,
    /// `[N][2][map_words]`
    maps: BufferId,
    /// `env_state` and `maps` as the update's rollout found them, to put
    /// back when the update fails.
    env_state_before: BufferId,
    maps_before: BufferId,
    /// `[N]`
    ep_stats: BufferId,
    /// `[T][N][obs_dim]`
    obs: BufferId,
    /// `[T][N]`
    transitions: BufferId,
    /// `[N]`
    last_value: BufferId,
    gaep: BufferId,
    /// `[T][N]` (advantage, return)
    adv_ret: BufferId,
    /// `[K][EV_GROUPS]` partial sums
    ev_out: BufferId,
    /// `[K]` key of each agent's (or shard's) sample order this epoch
    shuffle_keys: BufferId,
    /// `[K][minibatches]` (mean, 1/(std + eps))
    adv_norm: BufferId,
    gradp: BufferId,
    /// `[K][n_blocks][agent_params + N_STATS]`
    partials: BufferId,
    /// One StepRange uniform per rollout dispatch.
    ranges: Vec<BufferId>,
    /// `[K][agent_params + N_STATS]`
    grad: BufferId,
    /// `[file_maps][map_words]` the map file's maps (one word when unused).
    bank: BufferId,
}

impl Buffers {
    fn env_reset(&self) -> EnvResetBindings {
        EnvResetBindings {
            envp: self.envp,
            env_state: self.env_state,
            maps: self.maps,
            map_bank: self.bank,
            agents: self.agents,
        }
    }

    fn rollout(&self, range: BufferId) -> RolloutBindings {
        RolloutBindings {
            envp: self.envp,
            params: self.params,
            env_state: self.env_state,
            maps: self.maps,
            ep_stats: self.ep_stats,
            obs_buf: self.obs,
            transitions: self.transitions,
            last_value: self.last_value,
            range,
            map_bank: self.bank,
            agents: self.agents,
        }
    }

    fn gae(&self) -> GaeBindings {
        GaeBindings {
            gaep: self.gaep,
            transitions: self.transitions,
            last_value: self.last_value,
            adv_ret: self.adv_ret,
            agents: self.agents,
        }
    }

    fn ev_partials(&self) -> EvPartialsBindings {
        EvPartialsBindings {
            gaep: self.gaep,
            transitions: self.transitions,
            adv_ret: self.adv_ret,
            ev_out: self.ev_out,
        }
    }

    fn adv_stats(&self) -> AdvStatsBindings {
        AdvStatsBindings {
            gradp: self.gradp,
            shuffle_keys: self.shuffle_keys,
            adv_ret: self.adv_ret,
            adv_norm: self.adv_norm,
        }
    }

    fn grad(&self) -> GradBindings {
        GradBindings {
            gradp: self.gradp,
            params: self.params,
            obs_buf: self.obs,
            transitions: self.transitions,
            adv_ret: self.adv_ret,
            shuffle_keys: self.shuffle_keys,
            adv_norm: self.adv_norm,
            partials: self.partials,
            agents: self.agents,
        }
    }

    fn grad_reduce(&self) -> GradReduceBindings {
        GradReduceBindings {
            gradp: self.gradp,
            partials: self.partials,
            grad_out: self.grad,
        }
    }

    fn all(&self) -> Vec<BufferId> {
        let mut ids = vec![
            self.envp,
            self.agents,
            self.params,
            self.env_state,
            self.maps,
            self.env_state_before,
            self.maps_before,
            self.ep_stats,
            self.obs,
            self.transitions,
            self.last_value,
            self.gaep,
            self.adv_ret,
            self.ev_out,
            self.shuffle_keys,
            self.adv_norm,
            self.gradp,
            self.partials,
            self.grad,
            self.bank,
        ];
        ids.extend(&self.ranges);
        ids
    }
}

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

impl Trainer {
    /// Sets up buffers, initial parameters and every env on `engine`.
    pub fn new(cfg: Checked, engine: Box<dyn Engine>) -> anyhow::Result<Self> {
        let bank = crate::env::map_file::load(&cfg)?;
        Self::with_map_bank(cfg, engine, bank)
    }

    /// [`Trainer::new`] with the map file's maps already read
    /// ([`crate::env::map_file::load`]; empty unless `env.map = "file"`).
    pub fn with_map_bank(
        cfg: Checked,
        engine: Box<dyn Engine>,
        bank: Vec<u32>,
    ) -> anyhow::Result<Self> {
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
    ) -> anyhow::Result<Self> {
        let mut trainer = Self::with_buffers(cfg, engine, bank, transport)?;
        let n = trainer.n_envs;
        let b = &trainer.b;
        let mut rec = Recording::default();
        rec.dispatch(&trainer.dims, n.div_ceil(ENV_THREADS), b.env_reset());
        trainer
            .engine
            .run(&rec)
            .context("starting the environments")?;
        Ok(trainer)
    }

    /// Continues the run a checkpoint holds, on `engine`; with the engine that
    /// wrote it, the run goes on bit for bit as if it had never stopped.
    pub fn from_checkpoint(ck: &Checkpoint, engine: Box<dyn Engine>) -> anyhow::Result<Self> {
        Self::from_checkpoints(ck.config.clone(), std::slice::from_ref(ck), engine)
    }

    /// Continues a population from its agents' checkpoints (one per agent, in
    /// agent order, all of the same update); `cfg` is the population's config.
    pub fn from_checkpoints(
        cfg: Checked,
        cks: &[Checkpoint],
        engine: Box<dyn Engine>,
    ) -> anyhow::Result<Self> {
        Self::from_checkpoints_on(cfg, cks, engine, None)
    }

    /// [`Trainer::from_checkpoints`] as one process of a sharded run: the
    /// checkpoint holds every shard's envs, this process takes its own.
    pub fn from_checkpoints_on(
        cfg: Checked,
        cks: &[Checkpoint],
        engine: Box<dyn Engine>,
        transport: Option<Box<dyn Transport>>,
    ) -> anyhow::Result<Self> {
        if cks.is_empty() || cks.len() != cfg.population.agents as usize {
            bail!(
                "{} agent checkpoints for a population of {}",
                cks.len(),
                cfg.population.agents
            );
        }
        // The maps a file-map run trained on travel with its checkpoints.
        let mut trainer = Self::with_buffers(cfg, engine, cks[0].bank.clone(), transport)?;
        let p = trainer.dims.agent_params() as usize;
        let e = (trainer.cfg.train.num_envs / trainer.cfg.population.agents) as usize;
        let map_len = 2 * trainer.dims.map_words() as usize;
        let mut states = Vec::new();
        let mut maps = Vec::new();
        for (k, ck) in cks.iter().enumerate() {
            // The run's total may have changed since (--updates on a resume).
            let mut own = trainer.agents[k].cfg.config().clone();
            own.train.updates = ck.config.train.updates;
            if ck.update != cks[0].update || ck.config != own {
                bail!(
                    "the checkpoint of agent {k} (update {}) does not belong to this population at update {}",
                    ck.update,
                    cks[0].update
                );
            }
            let sizes = [
                ("parameters", ck.params.len(), p),
                ("Adam first moments", ck.adam.m.len(), p),
                ("Adam second moments", ck.adam.v.len(), p),
                ("env states", ck.env_state.len(), e),
                ("map words", ck.maps.len(), e * map_len),
            ];
            if let Some((what, got, want)) = sizes.iter().find(|(_, got, want)| got != want) {
                bail!(
                    "the checkpoint of agent {k} holds {got} {what} where its config needs {want}"
                );
            }
            if ck.bank != cks[0].bank {
                bail!("the checkpoint of agent {k} holds other file maps than agent 0's");
            }
            trainer.params[k * p..(k + 1) * p].copy_from_slice(&ck.params);
            trainer.agents[k].state = AgentState {
                adam: ck.adam.clone(),
                episodes: ck.episodes,
                last_episode_stats: ck.last_episode_stats,
                stopped: ck.stopped.clone(),
            };
            states.extend_from_slice(&ck.env_state);
            maps.extend_from_slice(&ck.maps);
        }
        trainer.update = cks[0].update;
        if let Some(s) = &trainer.shards {
            let (first, n) = (s.first_env() as usize, s.local_envs() as usize);
            states = states[first..first + n].to_vec();
            maps = maps[first * map_len..(first + n) * map_len].to_vec();
        }
        let b = &trainer.b;
        let mut rec = Recording::default();
        rec.upload(b.env_state, &states);
        rec.upload(b.maps, &maps);
        trainer
            .engine
            .run(&rec)
            .context("restoring the environments")?;
        Ok(trainer)
    }

    /// The run's state now: one checkpoint per agent, each the state of the
    /// single-agent run that agent reproduces (env states read back from the engine).
    pub fn agent_checkpoints(&mut self) -> anyhow::Result<Vec<Checkpoint>> {
        let mut rec = Recording::default();
        let (state_id, maps_id) = (rec.download(self.b.env_state), rec.download(self.b.maps));
        let mut out = self
            .engine
            .run(&rec)
            .context("reading the env state back")?;
        let e = (self.cfg.train.num_envs / self.cfg.population.agents) as usize;
        let map_len = 2 * self.dims.map_words() as usize;
        let mut states: Vec<EnvState> = out.take(state_id, self.n_envs as usize)?;
        let mut maps: Vec<u32> = out.take(maps_id, states.len() * map_len)?;
        // Every shard's envs, in order: on every rank, since the gather is collective.
        if let Some(s) = &mut self.shards {
            states = s.gather(&states)?;
            maps = s.gather(&maps)?;
        }
        let p = self.dims.agent_params() as usize;
        let steps_per_update = (e * self.cfg.train.rollout_len as usize) as u64;
        Ok(self
            .agents
            .iter()
            .enumerate()
            .map(|(k, a)| Checkpoint {
                config: a.cfg.clone(),
                update: self.update,
                env_steps: steps_per_update * self.update as u64,
                episodes: a.state.episodes,
                last_episode_stats: a.state.last_episode_stats,
                params: self.params[k * p..(k + 1) * p].to_vec(),
                adam: a.state.adam.clone(),
                env_state: states[k * e..(k + 1) * e].to_vec(),
                maps: maps[k * e * map_len..(k + 1) * e * map_len].to_vec(),
                bank: self.bank.clone(),
                engine: self.engine.results_id(),
                stopped: a.state.stopped.clone(),
            })
            .collect())
    }

    /// The run's state now, for a run of one agent.
    pub fn checkpoint(&mut self) -> anyhow::Result<Checkpoint> {
        if self.agents.len() != 1 {
            bail!("a population has one checkpoint per agent: use agent_checkpoints");
        }
        Ok(self.agent_checkpoints()?.remove(0))
    }

    /// Buffers, uniforms and initial parameters; the envs are not started.
    fn with_buffers(
        cfg: Checked,
        mut engine: Box<dyn Engine>,
        bank: Vec<u32>,
        transport: Option<Box<dyn Transport>>,
    ) -> anyhow::Result<Self> {
        let agent_cfgs = cfg.agents().to_vec();
        let ranks = transport.as_ref().map_or(1, |t| t.ranks());
        let shards = match cfg.train.shards > 1 || ranks > 1 {
            true => Some(Shards::new(
                &cfg,
                transport.unwrap_or_else(|| Box::new(Local)),
            )?),
            false => None,
        };
        let mut dims = cfg.shader_dims();
        if let Some(s) = &shards {
            dims.agents = s.local;
        }
        let k_agents = dims.agents as u64;
        crate::engine::contract::check_dims(&dims)?;
        let mw = dims.map_words() as usize;
        if bank.len() % mw != 0 || (cfg.env.map == crate::config::MapKind::File) == bank.is_empty()
        {
            bail!(
                "a map bank of {} words for env.map = {:?} with maps of {mw} words: a file-map run needs whole maps, any other none",
                bank.len(),
                cfg.env.map
            );
        }
        let mut sizes = cfg.agent_sizes();
        let t = &cfg.train;
        if let Some(s) = &shards {
            // Minibatch m takes the m-th slice of every shard's samples.
            sizes.batch /= s.total;
            sizes.minibatch /= s.total;
        }
        let n_envs = shards.as_ref().map_or(t.num_envs, Shards::local_envs);
        let (n, tl) = (n_envs as u64, t.rollout_len as u64);
        let p = dims.agent_params() as u64;
        let row = p + N_STATS as u64;
        let n_blocks = sizes.minibatch.div_ceil(dims.grad_block()) as u64;
        check_fits(&cfg, &*engine)?;
        let obs_bytes = tl * n * dims.obs_dim() as u64 * 4;
        let e = &mut *engine;
        let allocated = std::cell::Cell::new(0u64);
        let storage = |e: &mut dyn Engine, label: &str, bytes: u64| {
            allocated.set(allocated.get() + bytes);
            e.create_buffer(label, bytes, BufferKind::Storage)
        };
        let uniform = |e: &mut dyn Engine, label: &str, bytes: usize| {
            e.create_buffer(label, bytes as u64, BufferKind::Uniform)
        };
        let mut b = Buffers {
            envp: uniform(e, "envp", std::mem::size_of::<EnvParams>())?,
            agents: uniform(
                e,
                "agents",
                k_agents as usize * std::mem::size_of::<AgentParams>(),
            )?,
            params: storage(e, "params", k_agents * p * 4)?,
            env_state: storage(e, "env_state", n * std::mem::size_of::<EnvState>() as u64)?,
            maps: storage(e, "maps", n * 2 * dims.map_words() as u64 * 4)?,
            env_state_before: storage(
                e,
                "env_state_before",
                n * std::mem::size_of::<EnvState>() as u64,
            )?,
            maps_before: storage(e, "maps_before", n * 2 * dims.map_words() as u64 * 4)?,
            ep_stats: storage(
                e,
                "ep_stats",
                n * std::mem::size_of::<EpisodeStats>() as u64,
            )?,
            obs: storage(e, "obs", obs_bytes)?,
            transitions: storage(
                e,
                "transitions",
                tl * n * std::mem::size_of::<Transition>() as u64,
            )?,
            last_value: storage(e, "last_value", n * 4)?,
            gaep: uniform(e, "gaep", std::mem::size_of::<GaeParams>())?,
            adv_ret: storage(e, "adv_ret", tl * n * 8)?,
            ev_out: storage(e, "ev_out", k_agents * EV_GROUPS as u64 * 16)?,
            shuffle_keys: storage(e, "shuffle_keys", k_agents * 4)?,
            adv_norm: storage(e, "adv_norm", k_agents * sizes.minibatches as u64 * 8)?,
            gradp: uniform(e, "gradp", std::mem::size_of::<GradParams>())?,
            partials: storage(e, "partials", k_agents * n_blocks * row * 4)?,
            grad: storage(e, "grad", k_agents * row * 4)?,
            bank: storage(
                e,
                "map_bank",
                crate::engine::kernels::bank_words(&bank).len() as u64 * 4,
            )?,
            ranges: Vec::new(),
        };
        let step_ranges = crate::engine::shaders::step_ranges(
            t.rollout_len,
            dims.rollout_chunk(&cfg.env_params(1, 1)),
        );
        for _ in &step_ranges {
            b.ranges.push(uniform(
                &mut *engine,
                "range",
                std::mem::size_of::<StepRange>(),
            )?);
        }
        let agent_dims = agent_cfgs[0].shader_dims();
        let mut params = Vec::with_capacity((k_agents * p) as usize);
        let agents: Vec<Agent> = agent_cfgs
            .into_iter()
            .map(|a| {
                let at = &a.train;
                params.extend(init_params(&agent_dims, a.agent.init, at.seed));
                Agent {
                    state: AgentState {
                        adam: Adam::new(p as usize, at.adam_beta1, at.adam_beta2, at.adam_eps),
                        episodes: 0,
                        last_episode_stats: [None; 3],
                        stopped: None,
                    },
                    cfg: a,
                }
            })
            .collect();
        let envs_per_agent = t.num_envs / cfg.population.agents;
        let use_scan = match t.gae {
            GaeKernel::Loop => false,
            GaeKernel::Scan => true,
            // The loop has one invocation per env; with few envs and long
            // rollouts the scan spreads each env over a workgroup. Chosen by
            // an agent's envs, so agent k computes what its single run would.
            GaeKernel::Auto => envs_per_agent <= 64 && t.rollout_len >= 256,
        };
        let mut rec = Recording::default();
        let mut envp = cfg.env_params(t.num_envs, envs_per_agent);
        let mut gaep = cfg.gae_params();
        let mut agent_params: Vec<AgentParams> =
            agents.iter().map(|a| a.cfg.agent_params()).collect();
        if let Some(s) = &shards {
            // The env kernels see one agent's slice of envs at their run-wide
            // indices; GAE, explained variance and the gradient see one block per shard.
            envp = cfg.env_params(n_envs, n_envs);
            envp.env_offset = s.first_env();
            gaep.n_envs = n_envs;
            gaep.envs_per_agent = s.envs;
            agent_params = vec![agent_params[0]; s.local as usize];
        }
        envp.file_maps = bank.len() as u32 / dims.map_words();
        rec.upload(b.envp, &[envp]);
        rec.upload(b.agents, &agent_params);
        rec.upload(b.bank, crate::engine::kernels::bank_words(&bank));
        rec.upload(b.gaep, &[gaep]);
        for (id, r) in b.ranges.iter().zip(&step_ranges) {
            rec.upload(*id, &[*r]);
        }
        engine.run(&rec).context("uploading the run's uniforms")?;
        Ok(Trainer {
            cfg,
            dims,
            sizes,
            n_envs,
            blocks: k_agents as usize,
            shards,
            engine,
            b,
            params,
            last_agent_metrics: vec![None; agents.len()],
            agents,
            update: 0,
            use_scan,
            last_timing: UpdateTiming::default(),
            buffer_bytes: allocated.get(),
            bank,
        })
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

    /// Agent `k`'s own config: the single-agent run it reproduces.
    pub fn agent_config(&self, k: usize) -> &Checked {
        &self.agents[k].cfg
    }

    /// Agent `k`'s parameters.
    pub fn agent_params(&self, k: usize) -> &[f32] {
        let p = self.dims.agent_params() as usize;
        &self.params[k * p..(k + 1) * p]
    }

    /// Agent `k`'s optimiser state.
    pub fn agent_adam(&self, k: usize) -> &Adam {
        &self.agents[k].state.adam
    }

    /// Why agent `k` stopped learning (a non-finite gradient or parameter), if it did.
    pub fn agent_stopped(&self, k: usize) -> Option<&str> {
        self.agents[k].state.stopped.as_deref()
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
    pub fn update(&mut self) -> anyhow::Result<Metrics> {
        let start = Instant::now();
        let update = self.update + 1;
        let mut staged = Staged {
            params: self.params.clone(),
            states: self.agents.iter().map(|a| a.state.clone()).collect(),
        };
        let (rec, reads) = self.record_rollout_and_advantage();
        let mut rolled_out = false;
        let result = self
            .learn(update, rec, &reads, &mut staged, &mut rolled_out)
            .and_then(|learned| self.metrics(update, start, reads, learned, &mut staged))
            .and_then(|done| {
                if let Some(s) = &mut self.shards {
                    s.check_synced(update, &staged.params, &staged.states[0].adam.state_bytes())?;
                }
                if let Some(s) = self
                    .shards
                    .as_mut()
                    .filter(|_| update == self.cfg.train.updates)
                {
                    let row = self.dims.grad_row();
                    s.probe(&vec![0f32; s.local as usize * row], row)?;
                }
                Ok(done)
            });
        match result {
            Ok(done) => {
                self.update = update;
                self.params = staged.params;
                for (a, s) in self.agents.iter_mut().zip(staged.states) {
                    a.state = s;
                }
                self.last_agent_metrics = done.agent_metrics;
                self.last_timing = done.timing;
                Ok(done.metrics)
            }
            Err(e) if rolled_out => match self.restore_envs() {
                Ok(()) => Err(e),
                Err(r) => Err(e.context(format!(
                    "and putting the envs back failed too ({r:#}): this trainer's envs are past its update count"
                ))),
            },
            Err(e) => Err(e),
        }
    }

    /// ROLLOUT and ADVANTAGE, recorded to go out with the first LEARN
    /// submission: the envs are copied aside, every env runs T steps under
    /// its agent's current policy, then GAE newest to oldest and the
    /// explained variance's partial sums.
    fn record_rollout_and_advantage(&self) -> (Recording, RolloutReads) {
        let (b, dims) = (&self.b, &self.dims);
        let n = self.n_envs;
        let mut rec = Recording::default();
        rec.upload(b.params, &self.kernel_params(&self.params));
        rec.copy(b.env_state, b.env_state_before);
        rec.copy(b.maps, b.maps_before);
        for r in &b.ranges {
            rec.dispatch(dims, n.div_ceil(ENV_THREADS), b.rollout(*r));
        }
        let ep_stats = rec.download(b.ep_stats);
        if self.use_scan {
            rec.dispatch(dims, n, KernelCall::GaeScan(b.gae()));
        } else {
            rec.dispatch(dims, n.div_ceil(ENV_THREADS), KernelCall::GaeLoop(b.gae()));
        }
        let groups = (self.blocks * EV_GROUPS) as u32;
        rec.dispatch(dims, groups, b.ev_partials());
        let ev = rec.download(b.ev_out);
        // Shards normalise advantages over every shard's slice, on the host.
        let adv = (self.shards.is_some() && self.norm_adv()).then(|| rec.download(b.adv_ret));
        (rec, RolloutReads { ep_stats, ev, adv })
    }

    fn norm_adv(&self) -> bool {
        self.cfg.train.norm_adv && self.cfg.train.algo == Algo::Ppo
    }

    /// `params` (`[K][agent_params]`) as the kernels read them: a sharded
    /// run's one agent repeated for each of its shard blocks.
    fn kernel_params<'a>(&self, params: &'a [f32]) -> Cow<'a, [f32]> {
        match self.agents.len() == self.blocks {
            true => Cow::Borrowed(params),
            false => Cow::Owned(params.repeat(self.blocks)),
        }
    }

    /// Puts the envs back as the last rollout found them.
    fn restore_envs(&mut self) -> anyhow::Result<()> {
        let mut rec = Recording::default();
        rec.copy(self.b.env_state_before, self.b.env_state);
        rec.copy(self.b.maps_before, self.b.maps);
        self.engine.run(&rec)?;
        Ok(())
    }

    /// LEARN: epochs x minibatches of gradient on the engine, one submission
    /// each (the first also carries `rec`, the rollout and GAE), Adam here on
    /// `staged`. `rolled_out` is set once the first submission ran.
    fn learn(
        &mut self,
        update: u32,
        mut rec: Recording,
        reads: &RolloutReads,
        staged: &mut Staged,
        rolled_out: &mut bool,
    ) -> anyhow::Result<Learned> {
        let t = &self.cfg.train;
        let (b, dims) = (&self.b, &self.dims);
        let n = self.n_envs;
        let k_agents = self.agents.len();
        let blocks = self.blocks;
        let e = n / blocks as u32;
        let lrs: Vec<f64> = self
            .agents
            .iter()
            .map(|a| {
                let at = &a.cfg.train;
                if at.anneal_lr {
                    annealed_lr(at.lr, update, at.updates)
                } else {
                    at.lr
                }
            })
            .collect();
        let ppo = t.algo == Algo::Ppo;
        let mb = self.sizes.minibatch;
        let n_blocks = mb.div_ceil(dims.grad_block());
        let mut gradp = GradParams {
            agents: blocks as u32,
            mb_start: 0,
            mb_size: mb,
            mb_index: 0,
            n_blocks,
            loss: if ppo { LOSS_PPO } else { LOSS_A2C },
            norm_adv: (t.norm_adv && ppo) as u32,
            clip_vloss: (t.clip_vloss && ppo) as u32,
            // A shard's terms are divided by the run's minibatch, so the shards' rows add up to it.
            inv_mb: 1.0 / (mb * self.shards.as_ref().map_or(1, |s| s.total)) as f32,
            batch: self.sizes.batch,
            minibatches: self.sizes.minibatches,
            n_envs: n,
            envs_per_agent: e,
            _pad0: 0,
            _pad1: 0,
        };
        let p = dims.agent_params() as usize;
        let row = dims.grad_row();
        let mut learned = Learned {
            first: None,
            stat_sums: vec![[0.0f64; N_STATS]; k_agents],
            grad_norm_sums: vec![0.0f64; k_agents],
            steps: 0,
            engine_s: 0.0,
            lrs,
        };
        // One agent's parameters before its Adam step (reused by every step).
        let mut before: Vec<f32> = Vec::with_capacity(p);
        // A sharded run normalises advantages on the host: the rollout goes
        // out first, alone, to bring them back.
        let mut advantages = Vec::new();
        if let Some(adv) = reads.adv {
            let submitted = Instant::now();
            let run = self.engine.run(&rec);
            learned.engine_s += submitted.elapsed().as_secs_f64();
            let mut out = run?;
            *rolled_out = true;
            rec = Recording::default();
            let pairs: Vec<[f32; 2]> = out.take(adv, n as usize * t.rollout_len as usize)?;
            advantages = pairs.iter().map(|p| p[0]).collect();
            learned.first = Some(out);
        }
        for epoch in 0..t.epochs {
            // Each agent's own order of its own samples, as its single run
            // draws it; a sharded run's shards each draw their own. Only the
            // keys go up: the kernels compute the orders (`cpu::shuffle`).
            let keys: Vec<u32> = (0..blocks)
                .map(|k| match &self.shards {
                    Some(s) => epoch_key(t.seed, shard_stream(s.first + k as u32), update, epoch),
                    None => epoch_key(self.agents[k].cfg.train.seed, 0, update, epoch),
                })
                .collect();
            rec.upload(b.shuffle_keys, &keys);
            if let (Some(s), true) = (&mut self.shards, gradp.norm_adv == 1) {
                let norms = s.adv_norms(&advantages, &keys, &gradp)?;
                rec.upload(b.adv_norm, &norms.repeat(blocks));
            } else if gradp.norm_adv == 1 {
                rec.upload(b.gradp, &[gradp]);
                rec.dispatch(dims, blocks as u32 * self.sizes.minibatches, b.adv_stats());
            }
            for m in 0..self.sizes.minibatches {
                gradp.mb_start = m * mb;
                gradp.mb_index = m;
                rec.upload(b.gradp, &[gradp]);
                rec.dispatch(dims, blocks as u32 * n_blocks, b.grad());
                rec.dispatch(dims, (blocks * row) as u32, b.grad_reduce());
                let grad_id = rec.download(b.grad);
                let submitted = Instant::now();
                let run = self.engine.run(&rec);
                learned.engine_s += submitted.elapsed().as_secs_f64();
                let mut out = run?;
                *rolled_out = true;
                rec = Recording::default();
                let mut all: Vec<f32> = out.take(grad_id, blocks * row)?;
                if let Some(s) = &mut self.shards {
                    all = s.sum_rows(&all, row)?;
                }
                if learned.first.is_none() {
                    learned.first = Some(out);
                }
                let at = format!("update {update}, epoch {}, minibatch {}", epoch + 1, m + 1);
                for (k, (a, s)) in self.agents.iter().zip(&mut staged.states).enumerate() {
                    if s.stopped.is_some() {
                        continue;
                    }
                    let (grad, stats) = all[k * row..(k + 1) * row].split_at(p);
                    let mut grad = grad.to_vec();
                    if grad.iter().any(|g| !g.is_finite()) {
                        s.stopped = Some(format!("{at}: the gradient is not finite (NaN or Inf); lower train.lr or set train.max_grad_norm"));
                        continue;
                    }
                    learned.grad_norm_sums[k] +=
                        clip_grad_norm(&mut grad, a.cfg.train.max_grad_norm);
                    for (sum, v) in learned.stat_sums[k].iter_mut().zip(stats) {
                        *sum += *v as f64;
                    }
                    let params = &mut staged.params[k * p..(k + 1) * p];
                    // Kept only with several agents: a stopped agent keeps its
                    // last finite parameters while the others go on.
                    if k_agents > 1 {
                        before.clear();
                        before.extend_from_slice(params);
                    }
                    s.adam.step(params, &grad, learned.lrs[k]);
                    if let Some(i) = params.iter().position(|p| !p.is_finite()) {
                        s.stopped = Some(format!(
                            "{at}: Adam made parameter {i} non-finite; lower train.lr"
                        ));
                        if k_agents > 1 {
                            params.copy_from_slice(&before);
                        }
                    }
                }
                if k_agents == 1 {
                    if let Some(why) = &staged.states[0].stopped {
                        bail!("{why}");
                    }
                }
                if staged.states.iter().all(|s| s.stopped.is_some()) {
                    bail!(
                        "every agent stopped learning; agent 0: {}",
                        staged.states[0].stopped.as_deref().unwrap_or_default()
                    );
                }
                rec.upload(b.params, &self.kernel_params(&staged.params));
                learned.steps += 1;
            }
        }
        // The last parameter upload is left in `rec`: the next update's
        // first submission uploads the parameters anyway.
        Ok(learned)
    }

    /// METRICS: the episodes that ended and the explained variance, from the
    /// first submission's downloads, with the loss statistics `learned` summed.
    fn metrics(
        &mut self,
        update: u32,
        start: Instant,
        reads: RolloutReads,
        learned: Learned,
        staged: &mut Staged,
    ) -> anyhow::Result<UpdateDone> {
        let t = &self.cfg.train;
        let (n, tl) = (t.num_envs, t.rollout_len);
        let k_agents = self.agents.len();
        let e = n / k_agents as u32;
        let mut first = learned
            .first
            .context("an update has at least one minibatch")?;
        let ep: Vec<EpisodeStats> = first.take(reads.ep_stats, self.n_envs as usize)?;
        let mut ev: Vec<[f32; 4]> = first.take(reads.ev, self.blocks * EV_GROUPS)?;
        if let Some(short) = ep.iter().position(|s| s.steps != tl) {
            bail!(
                "update {update}: env {} ran {} of {tl} rollout steps: {} stopped the kernel early (a driver loop limit?); lower env.width/env.height",
                short as u32 + self.shards.as_ref().map_or(0, Shards::first_env),
                ep[short].steps,
                self.engine.describe()
            );
        }
        // Per block (agent or shard): episodes, return, targets, collisions.
        let mut ep_sums: Vec<[f64; 4]> = ep
            .chunks_exact(ep.len() / self.blocks)
            .map(|block| {
                let mut s = [0f64; 4];
                for st in block {
                    s[0] += st.episodes as f64;
                    s[1] += st.ret as f64;
                    s[2] += st.targets as f64;
                    s[3] += st.collisions as f64;
                }
                s
            })
            .collect();
        // Every shard's sums, added in shard order (the same on every rank).
        if let Some(s) = &mut self.shards {
            let all = s.gather(&ep_sums)?;
            let mut total = [0f64; 4];
            for row in &all {
                for (t, v) in total.iter_mut().zip(row) {
                    *t += v;
                }
            }
            ep_sums = vec![total];
            ev = s.gather(&ev)?;
        }
        let groups = ev.len() / k_agents;
        let elapsed = start.elapsed().as_secs_f64();
        let timing = UpdateTiming {
            total_s: elapsed,
            engine_s: learned.engine_s,
        };
        let agent_steps = e as u64 * tl as u64;
        let batch = (e as u64 * tl as u64) as f64;
        let steps = learned.steps as f64;
        let mut all_episodes = 0u32;
        let mut agent_metrics = Vec::with_capacity(k_agents);
        for (k, s) in staged.states.iter_mut().enumerate() {
            // Counts are whole numbers, exact in f64.
            let [episodes, ret, targets, collisions] = ep_sums[k];
            let (episodes, targets, collisions) =
                (episodes as u64, targets as u64, collisions as u64);
            if episodes > 0 {
                let n_ep = episodes as f64;
                s.last_episode_stats = [
                    Some(ret / n_ep),
                    Some(targets as f64 / n_ep),
                    Some(collisions as f64 / n_ep),
                ];
            }
            s.episodes += episodes;
            all_episodes += episodes as u32;
            let rows = &ev[k * groups..(k + 1) * groups];
            let sum = |c: usize| rows.iter().map(|r| r[c] as f64).sum::<f64>();
            let var_y = sum(1) / batch - (sum(0) / batch).powi(2);
            let var_e = sum(3) / batch - (sum(2) / batch).powi(2);
            let st = &learned.stat_sums[k];
            agent_metrics.push(s.stopped.is_none().then(|| Metrics {
                update,
                env_steps: agent_steps * update as u64,
                sps: agent_steps as f64 / elapsed.max(1e-9),
                episodes: episodes as u32,
                mean_return: s.last_episode_stats[0],
                targets_per_episode: s.last_episode_stats[1],
                collisions_per_episode: s.last_episode_stats[2],
                actor_loss: st[STAT_ACTOR_LOSS] / steps,
                critic_loss: st[STAT_CRITIC_LOSS] / steps,
                entropy: st[STAT_ENTROPY] / steps,
                approx_kl: st[STAT_APPROX_KL] / steps,
                clip_frac: st[STAT_CLIP_FRAC] / steps,
                explained_variance: (var_y > 0.0).then(|| 1.0 - var_e / var_y),
                grad_norm: learned.grad_norm_sums[k] / steps,
                lr: learned.lrs[k],
            }));
        }
        let metrics = if k_agents == 1 {
            agent_metrics[0]
                .clone()
                .context("a run of one agent that stopped learning")?
        } else {
            let mut m = Metrics::mean(agent_metrics.iter().flatten());
            m.env_steps = n as u64 * tl as u64 * update as u64;
            m.sps = (n as f64 * tl as f64) / elapsed.max(1e-9);
            m.episodes = all_episodes;
            m
        };
        Ok(UpdateDone {
            metrics,
            agent_metrics,
            timing,
        })
    }
}

/// What an update changes, kept aside until it succeeded.
struct Staged {
    /// `[K][agent_params]`
    params: Vec<f32>,
    states: Vec<AgentState>,
}

/// Where the first submission's downloads sit.
struct RolloutReads {
    /// `[N]` episode statistics.
    ep_stats: DownloadId,
    /// `[K][EV_GROUPS]` explained-variance partial sums.
    ev: DownloadId,
    /// A sharded run's `[T][N]` (advantage, return), for the host's normalisation.
    adv: Option<DownloadId>,
}

/// What LEARN gathered over an update's minibatches.
struct Learned {
    /// The first submission's downloads (the rollout's and GAE's).
    first: Option<Downloads>,
    /// Per agent, the loss statistics summed over its steps.
    stat_sums: Vec<[f64; N_STATS]>,
    grad_norm_sums: Vec<f64>,
    /// Gradient steps taken.
    steps: u32,
    /// Seconds inside `Engine::run`.
    engine_s: f64,
    /// Each agent's learning rate in this update.
    lrs: Vec<f64>,
}

/// A finished update, for the trainer to keep.
struct UpdateDone {
    metrics: Metrics,
    agent_metrics: Vec<Option<Metrics>>,
    timing: UpdateTiming,
}

/// Fails, naming the largest `train.num_envs` that would fit, when a
/// buffer of `cfg` exceeds what `engine` can bind.
pub fn check_fits(cfg: &Checked, engine: &dyn Engine) -> anyhow::Result<()> {
    let dims = cfg.shader_dims();
    // Every agent has the sizes of its own single run.
    let sizes = cfg.agent_sizes();
    let t = &cfg.train;
    let (n, tl) = (t.num_envs as u64, t.rollout_len as u64);
    let row = dims.agent_params() as u64 + N_STATS as u64;
    let n_blocks = dims.agents as u64 * sizes.minibatch.div_ceil(dims.grad_block()) as u64;
    let obs_bytes = tl * n * dims.obs_dim() as u64 * 4;
    let max = engine.max_storage_bytes();
    let per_env = tl * (dims.obs_dim() as u64 * 4).max(std::mem::size_of::<Transition>() as u64);
    for (what, bytes) in [
        ("observations", obs_bytes),
        (
            "transitions",
            tl * n * std::mem::size_of::<Transition>() as u64,
        ),
    ] {
        if bytes > max {
            bail!(
                "the {what} buffer needs {bytes} bytes but {} binds at most {max}: the largest train.num_envs that fits at rollout_len {tl} is {}",
                engine.describe(),
                max / per_env
            );
        }
    }
    if n_blocks * row * 4 > max {
        bail!(
            "the gradient partials of {} agents' {}-sample minibatches need {} bytes but {} binds at most {max}: use more minibatches",
            dims.agents,
            sizes.minibatch,
            n_blocks * row * 4,
            engine.describe()
        );
    }
    Ok(())
}
