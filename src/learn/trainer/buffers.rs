//! Setup: the engine buffers of a run (their sizes are the checked
//! config's [`BufferSizes`]), the uniforms, the initial parameters and
//! agents, and the check that a run fits an engine at all.

use super::{on_device, Agent, AgentState, EngineBack, Trainer, UpdateTiming};
use crate::config::{BufferSizes, Checked, GaeKernel, MapKind, Sizes};
use crate::dist::{Local, Shards, Transport};
use crate::engine::bindings::*;
use crate::engine::consts::ENV_THREADS;
use crate::engine::layout::*;
use crate::engine::recording::{BufferId, BufferKind, Engine, Recording};
use crate::engine::shaders::{step_ranges, ShaderDims};
use crate::learn::adam::Adam;
use crate::learn::model::init_params;
use crate::{bail, Error, Result};

/// The env buffers of a run: the one env set every env kernel binds
/// ([`crate::engine::env_buffers::EnvBuffers`], made where the vector env's
/// and the evaluator's are) and a copy of the envs to put back.
pub(super) struct EnvBuffers {
    pub set: crate::engine::env_buffers::EnvBuffers,
    /// `env_state` and `maps` as the update's rollout found them, to put
    /// back when the update fails.
    pub env_state_before: BufferId,
    pub maps_before: BufferId,
}

impl std::ops::Deref for EnvBuffers {
    type Target = crate::engine::env_buffers::EnvBuffers;
    fn deref(&self) -> &Self::Target {
        &self.set
    }
}

/// The engine's buffers for one run; shapes in the comments (K agents, N
/// envs in all, B = N / K * T samples per agent).
pub(super) struct Buffers {
    pub env: EnvBuffers,
    /// `[K][agent_params]`
    pub params: BufferId,
    /// `[T][N][obs_dim]`
    pub obs: BufferId,
    /// `[T][N]`
    pub transitions: BufferId,
    /// `[N]`
    pub last_value: BufferId,
    pub gaep: BufferId,
    /// `[T][N]` (advantage, return)
    pub adv_ret: BufferId,
    /// `[K][EV_GROUPS]` partial sums
    pub ev_out: BufferId,
    /// `[K]` key of each agent's (or shard's) sample order this epoch
    pub shuffle_keys: BufferId,
    /// `[K][minibatches]` (mean, 1/(std + eps))
    pub adv_norm: BufferId,
    pub gradp: BufferId,
    /// `[K][n_blocks][agent_params + N_STATS]`
    pub partials: BufferId,
    /// One StepRange uniform per rollout dispatch.
    pub ranges: Vec<BufferId>,
    /// `[K][agent_params + N_STATS]`
    pub grad: BufferId,
}

impl Buffers {
    pub fn env_reset(&self) -> EnvResetBindings {
        let e = &self.env;
        EnvResetBindings {
            envp: e.envp,
            env_state: e.env_state,
            maps: e.maps,
            map_bank: e.map_bank,
            agents: e.agents,
        }
    }

    pub fn rollout(&self, range: BufferId) -> RolloutBindings {
        let e = &self.env;
        RolloutBindings {
            envp: e.envp,
            params: self.params,
            env_state: e.env_state,
            maps: e.maps,
            ep_stats: e.ep_stats,
            obs_buf: self.obs,
            transitions: self.transitions,
            last_value: self.last_value,
            range,
            map_bank: e.map_bank,
            agents: e.agents,
        }
    }

    pub fn gae(&self) -> GaeBindings {
        GaeBindings {
            gaep: self.gaep,
            transitions: self.transitions,
            last_value: self.last_value,
            adv_ret: self.adv_ret,
            agents: self.env.agents,
        }
    }

    pub fn ev_partials(&self) -> EvPartialsBindings {
        EvPartialsBindings {
            gaep: self.gaep,
            transitions: self.transitions,
            adv_ret: self.adv_ret,
            ev_out: self.ev_out,
        }
    }

    pub fn adv_stats(&self) -> AdvStatsBindings {
        AdvStatsBindings {
            gradp: self.gradp,
            shuffle_keys: self.shuffle_keys,
            adv_ret: self.adv_ret,
            adv_norm: self.adv_norm,
        }
    }

    pub fn grad(&self) -> GradBindings {
        GradBindings {
            gradp: self.gradp,
            params: self.params,
            obs_buf: self.obs,
            transitions: self.transitions,
            adv_ret: self.adv_ret,
            shuffle_keys: self.shuffle_keys,
            adv_norm: self.adv_norm,
            partials: self.partials,
            agents: self.env.agents,
        }
    }

    pub fn grad_reduce(&self) -> GradReduceBindings {
        GradReduceBindings {
            gradp: self.gradp,
            partials: self.partials,
            grad_out: self.grad,
        }
    }

    pub fn all(&self) -> Vec<BufferId> {
        let e = &self.env;
        let mut ids = vec![
            e.envp,
            e.agents,
            self.params,
            e.env_state,
            e.maps,
            e.env_state_before,
            e.maps_before,
            e.ep_stats,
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
            e.map_bank,
        ];
        ids.extend(&self.ranges);
        ids
    }
}

/// Creates buffers on an engine, counting the storage bytes, and releases
/// every one it made when the setup fails, so the engine is as it was.
struct Alloc<'a> {
    engine: &'a mut dyn Engine,
    made: Vec<BufferId>,
    storage_bytes: u64,
}

impl Alloc<'_> {
    fn make(&mut self, label: &str, bytes: u64, kind: BufferKind) -> Result<BufferId> {
        let id = self
            .engine
            .create_buffer(label, bytes, kind)
            .map_err(super::device)?;
        self.made.push(id);
        Ok(id)
    }

    fn storage(&mut self, label: &str, bytes: u64) -> Result<BufferId> {
        self.storage_bytes += bytes;
        self.make(label, bytes, BufferKind::Storage)
    }

    fn uniform(&mut self, label: &str, bytes: u64) -> Result<BufferId> {
        self.make(label, bytes, BufferKind::Uniform)
    }

    fn release_all(self) {
        for id in self.made {
            self.engine.release(id);
        }
    }
}

/// The env buffers, apart from the rest: one set of them serves the
/// trainer, the vector env and the evaluator alike.
fn create_env_buffers(
    a: &mut Alloc,
    s: &BufferSizes,
    l: &Layout,
    bank_words: usize,
) -> Result<EnvBuffers> {
    let mut make = |label: &str, bytes: u64, kind: BufferKind| match kind {
        BufferKind::Storage => a.storage(label, bytes),
        BufferKind::Uniform => a.uniform(label, bytes),
    };
    let set = crate::engine::env_buffers::EnvBuffers::create(
        &mut make,
        &l.dims,
        l.n_envs,
        l.dims.agents,
        bank_words,
    )?;
    Ok(EnvBuffers {
        set,
        env_state_before: a.storage("env_state_before", s.env_state)?,
        maps_before: a.storage("maps_before", s.maps)?,
    })
}

fn create_learn_buffers(
    a: &mut Alloc,
    s: &BufferSizes,
    env: EnvBuffers,
    ranges: usize,
) -> Result<Buffers> {
    let mut b = Buffers {
        env,
        params: a.storage("params", s.params)?,
        obs: a.storage("obs", s.obs)?,
        transitions: a.storage("transitions", s.transitions)?,
        last_value: a.storage("last_value", s.last_value)?,
        gaep: a.uniform("gaep", s.gaep)?,
        adv_ret: a.storage("adv_ret", s.adv_ret)?,
        ev_out: a.storage("ev_out", s.ev_out)?,
        shuffle_keys: a.storage("shuffle_keys", s.shuffle_keys)?,
        adv_norm: a.storage("adv_norm", s.adv_norm)?,
        gradp: a.uniform("gradp", s.gradp)?,
        partials: a.storage("partials", s.partials)?,
        grad: a.storage("grad", s.grad)?,
        ranges: Vec::new(),
    };
    for _ in 0..ranges {
        b.ranges.push(a.uniform("range", s.range)?);
    }
    Ok(b)
}

/// Every buffer of a run on `engine` and their storage bytes; on failure
/// none is left behind.
fn create_buffers(
    engine: &mut dyn Engine,
    sizes: &BufferSizes,
    layout: &Layout,
    bank_words: usize,
) -> Result<(Buffers, u64)> {
    let ranges = layout.step_ranges.len();
    let mut a = Alloc {
        engine,
        made: Vec::new(),
        storage_bytes: 0,
    };
    let made = create_env_buffers(&mut a, sizes, layout, bank_words)
        .and_then(|env| create_learn_buffers(&mut a, sizes, env, ranges));
    match made {
        Ok(b) => Ok((b, a.storage_bytes)),
        Err(e) => {
            a.release_all();
            Err(e)
        }
    }
}

/// How a run lays out on one engine: everything the buffers and kernels
/// are built for, derived before anything is created on the engine.
struct Layout {
    dims: ShaderDims,
    sizes: Sizes,
    n_envs: u32,
    shards: Option<Shards>,
    use_scan: bool,
    step_ranges: Vec<StepRange>,
}

impl Layout {
    fn new(
        cfg: &Checked,
        engine: &dyn Engine,
        bank: &[u32],
        transport: Option<Box<dyn Transport>>,
    ) -> Result<Layout> {
        let ranks = transport.as_ref().map_or(1, |t| t.ranks());
        let shards = match cfg.train.shards > 1 || ranks > 1 {
            true => Some(
                Shards::new(cfg, transport.unwrap_or_else(|| Box::new(Local)))
                    .map_err(|e| Error::input(format!("{e:#}")))?,
            ),
            false => None,
        };
        let mut dims = cfg.shader_dims();
        if let Some(s) = &shards {
            dims.agents = s.local;
        }
        crate::engine::contract::check_dims(&dims).map_err(|e| Error::input(format!("{e:#}")))?;
        let mw = dims.map_words() as usize;
        if bank.len() % mw != 0 || (cfg.env.map == MapKind::File) == bank.is_empty() {
            bail!(
                Input,
                "a map bank of {} words for env.map = {:?} with maps of {mw} words: a file-map run needs whole maps, any other none",
                bank.len(),
                cfg.env.map
            );
        }
        let mut sizes = cfg.agent_sizes();
        if let Some(s) = &shards {
            // Minibatch m takes the m-th slice of every shard's samples.
            sizes.batch /= s.total;
            sizes.minibatch /= s.total;
        }
        check_fits(cfg, engine)?;
        let t = &cfg.train;
        let envs_per_agent = t.num_envs / cfg.population.agents;
        let use_scan = match t.gae {
            GaeKernel::Loop => false,
            GaeKernel::Scan => true,
            // The loop has one invocation per env; with few envs and long
            // rollouts the scan spreads each env over a workgroup. Chosen by
            // an agent's envs, so agent k computes what its single run would.
            GaeKernel::Auto => envs_per_agent <= 64 && t.rollout_len >= 256,
        };
        Ok(Layout {
            n_envs: shards.as_ref().map_or(t.num_envs, Shards::local_envs),
            step_ranges: step_ranges(t.rollout_len, dims.rollout_chunk(&cfg.env_params(1, 1))),
            dims,
            sizes,
            shards,
            use_scan,
        })
    }
}

/// Each agent with its initial parameters (`[K][agent_params]`) and a fresh Adam.
fn initial_agents(cfg: &Checked) -> (Vec<Agent>, Vec<f32>) {
    let agent_dims = cfg.agents()[0].shader_dims();
    let p = agent_dims.agent_params() as usize;
    let mut params = Vec::with_capacity(cfg.agents().len() * p);
    let agents = cfg
        .agents()
        .iter()
        .map(|a| {
            let at = &a.train;
            params.extend(init_params(&agent_dims, a.agent.init, at.seed));
            Agent {
                state: AgentState {
                    adam: Adam::new(p, at.adam_beta1, at.adam_beta2, at.adam_eps),
                    episodes: 0,
                    last_episode_stats: [None; 3],
                    stopped: None,
                },
                cfg: a.clone(),
            }
        })
        .collect();
    (agents, params)
}

impl Trainer {
    /// Buffers, uniforms and initial parameters; the envs are not started.
    pub(super) fn with_buffers(
        cfg: Checked,
        mut engine: Box<dyn Engine>,
        bank: Vec<u32>,
        transport: Option<Box<dyn Transport>>,
    ) -> Result<Self, EngineBack> {
        let layout = match Layout::new(&cfg, &*engine, &bank, transport) {
            Ok(l) => l,
            Err(error) => return Err(EngineBack { error, engine }),
        };
        let blocks = layout.dims.agents;
        let sizes = cfg.buffer_sizes(layout.n_envs, blocks, layout.sizes);
        let bank_words = crate::engine::kernels::bank_words(&bank).len();
        let (b, buffer_bytes) = match create_buffers(&mut *engine, &sizes, &layout, bank_words) {
            Ok(made) => made,
            Err(error) => return Err(EngineBack { error, engine }),
        };
        let (agents, params) = initial_agents(&cfg);
        let step_ranges = layout.step_ranges;
        let trainer = Trainer {
            cfg,
            dims: layout.dims,
            sizes: layout.sizes,
            n_envs: layout.n_envs,
            blocks: blocks as usize,
            shards: layout.shards,
            engine,
            b,
            params,
            last_agent_metrics: vec![None; agents.len()],
            agents,
            update: 0,
            use_scan: layout.use_scan,
            last_timing: UpdateTiming::default(),
            buffer_bytes,
            bank,
        };
        trainer.upload_uniforms(&step_ranges)
    }

    /// The run's uniforms and the map bank, uploaded once.
    fn upload_uniforms(mut self, step_ranges: &[StepRange]) -> Result<Self, EngineBack> {
        let (cfg, t) = (&self.cfg, &self.cfg.train);
        let envs_per_agent = t.num_envs / cfg.population.agents;
        let mut envp = cfg.env_params(t.num_envs, envs_per_agent);
        let mut gaep = cfg.gae_params();
        let mut agent_params: Vec<AgentParams> =
            self.agents.iter().map(|a| a.cfg.agent_params()).collect();
        if let Some(s) = &self.shards {
            // The env kernels see one agent's slice of envs at their run-wide
            // indices; GAE, explained variance and the gradient see one block per shard.
            envp = cfg.env_params(self.n_envs, self.n_envs);
            envp.env_offset = s.first_env();
            gaep.n_envs = self.n_envs;
            gaep.envs_per_agent = s.envs;
            agent_params = vec![agent_params[0]; s.local as usize];
        }
        envp.file_maps = self.bank.len() as u32 / self.dims.map_words();
        let b = &self.b;
        let mut rec = Recording::default();
        rec.upload(b.env.envp, &[envp]);
        rec.upload(b.env.agents, &agent_params);
        rec.upload(
            b.env.map_bank,
            crate::engine::kernels::bank_words(&self.bank),
        );
        rec.upload(b.gaep, &[gaep]);
        for (id, r) in b.ranges.iter().zip(step_ranges) {
            rec.upload(*id, &[*r]);
        }
        match on_device(self.engine.run(&rec), "uploading the run's uniforms") {
            Ok(_) => Ok(self),
            Err(error) => Err(self.give_back(error)),
        }
    }

    /// Every env's first episode.
    pub(super) fn start_envs(&mut self) -> Result<()> {
        let mut rec = Recording::default();
        let groups = self.n_envs.div_ceil(ENV_THREADS);
        rec.dispatch(&self.dims, groups, self.b.env_reset());
        on_device(self.engine.run(&rec), "starting the environments").map(|_| ())
    }
}

/// Fails, naming the largest `train.num_envs` that would fit, when a
/// buffer of `cfg` exceeds what `engine` can bind.
pub fn check_fits(cfg: &Checked, engine: &dyn Engine) -> Result<()> {
    let dims = cfg.shader_dims();
    // Every agent has the sizes of its own single run.
    let sizes = cfg.agent_sizes();
    let t = &cfg.train;
    let tl = t.rollout_len as u64;
    let bytes = cfg.buffer_sizes(t.num_envs, dims.agents, sizes);
    let max = engine.max_storage_bytes();
    let per_env = tl * (dims.obs_dim() as u64 * 4).max(std::mem::size_of::<Transition>() as u64);
    for (what, bytes) in [
        ("observations", bytes.obs),
        ("transitions", bytes.transitions),
    ] {
        if bytes > max {
            bail!(
                Input,
                "the {what} buffer needs {bytes} bytes but {} binds at most {max}: the largest train.num_envs that fits at rollout_len {tl} is {}",
                engine.describe(),
                max / per_env
            );
        }
    }
    if bytes.partials > max {
        bail!(
            Input,
            "the gradient partials of {} agents' {}-sample minibatches need {} bytes but {} binds at most {max}: use more minibatches",
            dims.agents,
            sizes.minibatch,
            bytes.partials,
            engine.describe()
        );
    }
    Ok(())
}
