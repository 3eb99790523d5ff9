//! A persistent vector of envs on an engine, stepped one step at a time with
//! the caller's actions: what a Gymnasium or SB3 vector env (`python/`) sits
//! on. Its buffers are made once; every step uploads the actions, runs the
//! `env_step` kernel over all envs (with `obs_after`, so it writes the
//! observation after the step) and reads back rewards and observations in
//! one recording.
//!
//! Episode ends are the caller's: the kernel runs with no step limit, so an
//! env at `max_steps` is reported truncated with its final observation
//! still in place, and starts its next episode only when the caller resets
//! it ([`VecEnv::reset_envs`], or the reset mask of [`VecEnv::step`]). A
//! reset is the kernel's own auto-reset, run by its CPU twin on the host's
//! copy of the envs, so the trajectories are those of
//! [`crate::engine::kernels::env_step`] with the same seed, episode after episode.
//!
//! The env states stay on the engine: the host counts each env's steps
//! itself, and reads the states back only at a step that ends an episode
//! (for its statistics) or resets one, or when asked for them. The
//! observation of a state the host set (a reset) comes from a dispatch with
//! the observation *before* the step, on a copy of the states whose own
//! step is thrown away.

use crate::bail;
use crate::config::Checked;
use crate::cpu::env::Env;
use crate::engine::bindings::{EnvResetBindings, EnvStepBindings};
use crate::engine::consts::ENV_THREADS;
use crate::engine::env_buffers::{bank_words, EnvBuffers, EnvBytes};
use crate::engine::layout::*;
use crate::engine::recording::{BufferId, BufferKind, Engine, Recording};
use crate::engine::shaders::ShaderDims;
use crate::error::{Context, DeviceFault, Error, Result};

/// One episode that ended at a step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    /// The env it ran in.
    pub env: usize,
    /// Sum of its rewards.
    pub ret: f32,
    /// Steps it lasted.
    pub length: u32,
    pub targets: u32,
    pub collisions: u32,
}

/// What one step of all envs gives back.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOut {
    /// `[N][obs_dim]` the observation after the step (the final one of an
    /// env that was truncated; the first of its new episode for an env the
    /// step's reset mask reset).
    pub obs: Vec<f32>,
    /// `[N]` the step's rewards.
    pub rewards: Vec<f32>,
    /// `[N]` envs whose episode reached `max_steps` at this step.
    pub truncated: Vec<bool>,
    /// The episodes that ended at this step, in env order.
    pub episodes: Vec<EpisodeEnd>,
}

/// The env set and what a one-step dispatch adds: the actions, one step
/// of observations and transitions, and a second state and transition
/// buffer for observing states the host set.
struct Buffers {
    env: EnvBuffers,
    state_obs: BufferId,
    actions: BufferId,
    obs: BufferId,
    transitions: BufferId,
    transitions_obs: BufferId,
    range_after: BufferId,
    range_before: BufferId,
}

impl Buffers {
    fn create<E: Engine + ?Sized>(
        e: &mut E,
        dims: &ShaderDims,
        n: u32,
        bank: usize,
    ) -> Result<Self> {
        let mut make = |label: &str, bytes: u64, kind| e.create_buffer(label, bytes, kind);
        let env = EnvBuffers::create(&mut make, dims, n, 1, bank)?;
        let bytes = EnvBytes::of(dims, n);
        let (n, od) = (n as u64, dims.obs_dim() as u64);
        let transitions = n * std::mem::size_of::<Transition>() as u64;
        let range = std::mem::size_of::<StepRange>() as u64;
        Ok(Buffers {
            env,
            state_obs: make("env_state_obs", bytes.env_state, BufferKind::Storage)?,
            actions: make("actions", n * 4, BufferKind::Storage)?,
            obs: make("obs", n * od * 4, BufferKind::Storage)?,
            transitions: make("transitions", transitions, BufferKind::Storage)?,
            transitions_obs: make("transitions_obs", transitions, BufferKind::Storage)?,
            range_after: make("range_after", range, BufferKind::Uniform)?,
            range_before: make("range_before", range, BufferKind::Uniform)?,
        })
    }

    fn all(&self) -> Vec<BufferId> {
        let mut ids = self.env.ids().to_vec();
        ids.extend([
            self.state_obs,
            self.actions,
            self.obs,
            self.transitions,
            self.transitions_obs,
            self.range_after,
            self.range_before,
        ]);
        ids
    }
}

/// `num_envs` envs of one config on one engine. `E` is `dyn Engine` or,
/// for a caller that moves the env across threads, `dyn Engine + Send`.
pub struct VecEnv<E: Engine + ?Sized = dyn Engine> {
    engine: Box<E>,
    dims: ShaderDims,
    /// The kernels' uniform: the config's, with no step limit.
    envp: EnvParams,
    agent: AgentParams,
    max_steps: u32,
    n: usize,
    b: Buffers,
    /// The host's copy of every env, the engine's current one when `synced`;
    /// maps change only at resets, which the host runs.
    states: Vec<EnvState>,
    synced: bool,
    /// Each env's step in its episode, counted by the host (a step adds one
    /// to every env's, a reset sets it) so that it knows before a step
    /// whether the step ends an episode and needs the states back.
    steps: Vec<u32>,
    maps: Vec<u32>,
    bank: Vec<u32>,
    started: bool,
}

impl<E: Engine + ?Sized> VecEnv<E> {
    /// `num_envs` envs of `cfg`'s env section (its population and training
    /// settings do not apply) on `engine`, made for one agent's kernels.
    /// They start at the first [`VecEnv::reset`].
    pub fn new(cfg: &Checked, num_envs: u32, mut engine: Box<E>) -> Result<Self> {
        if num_envs == 0 {
            bail!(Input, "num_envs must be at least 1");
        }
        let mut dims = cfg.shader_dims();
        dims.agents = 1;
        let bank = crate::env::map_file::load(cfg)?;
        let mut envp = cfg.env_params(num_envs, num_envs);
        envp.rollout_len = 1;
        envp.max_steps = u32::MAX;
        envp.file_maps = bank.len() as u32 / dims.map_words();
        let n = num_envs as u64;
        let od = dims.obs_dim() as u64;
        let mw = 2 * dims.map_words() as u64;
        let sizes = [
            ("observation", n * od * 4),
            ("map", n * mw * 4),
            ("env state", n * std::mem::size_of::<EnvState>() as u64),
        ];
        for (what, bytes) in sizes {
            if bytes > engine.max_storage_bytes() {
                return Err(Error::device(
                    DeviceFault::Limit,
                    format!(
                        "{} cannot bind the {bytes}-byte {what} buffer of {num_envs} envs",
                        engine.describe()
                    ),
                ));
            }
        }
        let b = Buffers::create(&mut *engine, &dims, num_envs, bank_words(&bank).len())?;
        let mut rec = Recording::default();
        rec.upload(b.env.envp, &[envp]);
        for (range, obs_after) in [(b.range_after, 1), (b.range_before, 0)] {
            let one = StepRange {
                t_begin: 0,
                t_end: 1,
                greedy: 0,
                obs_after,
            };
            rec.upload(range, &[one]);
        }
        rec.upload(b.env.map_bank, bank_words(&bank));
        engine.run(&rec).context("setting up the envs")?;
        Ok(VecEnv {
            engine,
            dims,
            envp,
            agent: cfg.agent_params(),
            max_steps: cfg.env.max_steps,
            n: num_envs as usize,
            b,
            states: Vec::new(),
            synced: false,
            steps: Vec::new(),
            maps: Vec::new(),
            bank,
            started: false,
        })
    }

    pub fn num_envs(&self) -> usize {
        self.n
    }

    pub fn obs_dim(&self) -> usize {
        self.dims.obs_dim() as usize
    }

    pub fn n_actions(&self) -> u32 {
        self.dims.n_actions
    }

    pub fn max_steps(&self) -> u32 {
        self.max_steps
    }

    /// The engine's one-line description.
    pub fn describe(&self) -> String {
        self.engine.describe()
    }

    /// The env states, read back from the engine if a step left them there.
    pub fn states(&mut self) -> Result<&[EnvState]> {
        self.sync()?;
        Ok(&self.states)
    }

    /// The host's copy of the maps, `[N][2][map_words]` (free, then reachable cells).
    pub fn maps(&self) -> &[u32] {
        &self.maps
    }

    /// The sizes the kernels are built for.
    pub fn dims(&self) -> &ShaderDims {
        &self.dims
    }

    /// Starts every env's first episode from `seed` (as
    /// [`crate::engine::kernels::env_reset`] does, but at step 0 and counted) and
    /// returns the first observations.
    pub fn reset(&mut self, seed: u32) -> Result<Vec<f32>> {
        self.agent.seed = seed;
        let mut rec = Recording::default();
        rec.upload(self.b.env.agents, &[self.agent]);
        rec.dispatch(
            &self.dims,
            self.workgroups(),
            EnvResetBindings {
                envp: self.b.env.envp,
                env_state: self.b.env.env_state,
                maps: self.b.env.maps,
                map_bank: self.b.env.map_bank,
                agents: self.b.env.agents,
            },
        );
        let (state, maps) = (
            rec.download(self.b.env.env_state),
            rec.download(self.b.env.maps),
        );
        let mut out = self.engine.run(&rec).context("resetting the envs")?;
        let mut states: Vec<EnvState> = out.take(state, self.n)?;
        // Whole episodes from step 0, each one counted: the kernel's random
        // start offset spreads a training run's episode ends, which a
        // Gymnasium env must not do.
        for s in &mut states {
            s.step = 0;
            s.counted = 1;
        }
        self.steps = vec![0; self.n];
        self.states = states;
        self.synced = true;
        self.maps = out.take(maps, self.n * self.map_len())?;
        self.started = true;
        self.observe(true, false)
    }

    /// Starts every env's first episode from a seed of its own, as
    /// Gymnasium's vector envs take a list of seeds: env i's stream is
    /// (`seeds[0]`, i) from an episode number set by how far `seeds[i]` is
    /// from `seeds[0] + i`, so `[s, s + 1, ...]` is [`VecEnv::reset`]`(s)`
    /// and other seeds start far apart in the env's episodes.
    pub fn reset_seeds(&mut self, seeds: &[u32]) -> Result<Vec<f32>> {
        if seeds.len() != self.n {
            bail!(Input, "{} seeds for {} envs", seeds.len(), self.n);
        }
        let first = self.reset(seeds[0])?;
        let offset = |i: usize| {
            seeds[i]
                .wrapping_sub(seeds[0])
                .wrapping_sub(i as u32)
                .wrapping_mul(0x9E37_79B9)
        };
        let moved: Vec<bool> = (0..self.n).map(|i| offset(i) != 0).collect();
        if !moved.iter().any(|&m| m) {
            return Ok(first);
        }
        // The kernel's reset of episode e + 1 from a state of episode e.
        for (i, s) in self.states.iter_mut().enumerate() {
            if moved[i] {
                s.episode = offset(i).wrapping_sub(1);
            }
        }
        self.reset_host(&moved);
        self.observe(true, true)
    }

    /// Starts the next episode of every env where `mask` is set, as the
    /// kernel's auto-reset would, and returns every env's observation.
    pub fn reset_envs(&mut self, mask: &[bool]) -> Result<Vec<f32>> {
        self.check_started()?;
        self.check_mask(mask)?;
        self.sync()?;
        let any = self.reset_host(mask);
        self.observe(any, any)
    }

    /// One step of every env with `actions` (`[N]`, each below
    /// [`VecEnv::n_actions`]); then the envs where `reset` is set start
    /// their next episode (their action is thrown away, their observation
    /// is their new episode's first).
    pub fn step(&mut self, actions: &[u32], reset: Option<&[bool]>) -> Result<StepOut> {
        self.check_started()?;
        if actions.len() != self.n {
            bail!(Input, "{} actions for {} envs", actions.len(), self.n);
        }
        if let Some((i, a)) = actions
            .iter()
            .enumerate()
            .find(|(_, &a)| a >= self.dims.n_actions)
        {
            bail!(
                Input,
                "action {a} of env {i} is out of range: the env has {} actions (0..={})",
                self.dims.n_actions,
                self.dims.n_actions - 1
            );
        }
        if let Some(m) = reset {
            self.check_mask(m)?;
        }
        let resetting = reset.filter(|m| m.iter().any(|&r| r));
        // The states come back when the host needs them: for the statistics
        // of the episodes this step ends, and to run its resets.
        let ends = self
            .steps
            .iter()
            .any(|&s| s.saturating_add(1) >= self.max_steps);
        let mut rec = Recording::default();
        rec.upload(self.b.actions, actions);
        self.dispatch_step(
            &mut rec,
            self.b.env.env_state,
            self.b.transitions,
            self.b.range_after,
        );
        let trans = rec.download(self.b.transitions);
        // With an env to reset, the observation waits for the host's resets.
        let obs = resetting.is_none().then(|| rec.download(self.b.obs));
        let state = (ends || resetting.is_some()).then(|| rec.download(self.b.env.env_state));
        let mut out = self.engine.run(&rec).context("stepping the envs")?;
        let trans: Vec<Transition> = out.take(trans, self.n)?;
        let rewards = trans.iter().map(|t| t.reward).collect();
        match state {
            Some(id) => self.states = out.take(id, self.n)?,
            None => self.synced = false,
        }
        let mut truncated = Vec::with_capacity(self.n);
        let mut episodes = Vec::new();
        for (env, step) in self.steps.iter_mut().enumerate() {
            *step += 1;
            let done = *step >= self.max_steps;
            truncated.push(done);
            if done {
                let s = &self.states[env];
                episodes.push(EpisodeEnd {
                    env,
                    ret: s.ret,
                    length: s.step,
                    targets: s.targets,
                    collisions: s.collisions,
                });
            }
        }
        let obs = match (obs, resetting) {
            (Some(id), _) => out.take(id, self.n * self.obs_dim())?,
            (None, Some(mask)) => {
                self.reset_host(mask);
                self.observe(true, true)?
            }
            (None, None) => unreachable!("a step without resets downloads its observation"),
        };
        Ok(StepOut {
            obs,
            rewards,
            truncated,
            episodes,
        })
    }

    fn map_len(&self) -> usize {
        2 * self.dims.map_words() as usize
    }

    fn workgroups(&self) -> u32 {
        (self.n as u32).div_ceil(ENV_THREADS)
    }

    /// Reads the states back if a step left them on the engine.
    fn sync(&mut self) -> Result<()> {
        if self.synced {
            return Ok(());
        }
        let mut rec = Recording::default();
        let state = rec.download(self.b.env.env_state);
        let mut out = self.engine.run(&rec).context("reading the env states")?;
        self.states = out.take(state, self.n)?;
        self.synced = true;
        Ok(())
    }

    fn check_started(&self) -> Result<()> {
        if !self.started {
            bail!(Input, "the envs have not been reset yet: call reset first");
        }
        Ok(())
    }

    fn check_mask(&self, mask: &[bool]) -> Result<()> {
        if mask.len() != self.n {
            bail!(
                Input,
                "a reset mask of {} entries for {} envs",
                mask.len(),
                self.n
            );
        }
        Ok(())
    }

    /// The kernel's auto-reset (`env_finish_episode`) of the masked envs, by
    /// its CPU twin on the host's copy; whether any env was reset.
    fn reset_host(&mut self, mask: &[bool]) -> bool {
        use rayon::prelude::*;
        let mw = self.map_len();
        let agents = [self.agent];
        let (p, d, bank) = (&self.envp, &self.dims, &self.bank);
        // Each env's reset is its own (its stream, its map): across threads,
        // as the kernel's are.
        self.states
            .par_iter_mut()
            .zip(self.maps.par_chunks_mut(mw))
            .zip(self.steps.par_iter_mut())
            .enumerate()
            .filter(|(i, _)| mask[*i])
            .for_each(|(i, ((s, map), step))| {
                let mut e = Env {
                    p,
                    agents: &agents,
                    d,
                    env: i as u32,
                    map,
                    bank,
                };
                e.env_reset(s, s.episode.wrapping_add(1));
                s.counted = 1;
                *step = s.step;
            });
        mask.iter().any(|&m| m)
    }

    fn dispatch_step(
        &self,
        rec: &mut Recording,
        state: BufferId,
        transitions: BufferId,
        range: BufferId,
    ) {
        rec.dispatch(
            &self.dims,
            self.workgroups(),
            EnvStepBindings {
                envp: self.b.env.envp,
                env_state: state,
                maps: self.b.env.maps,
                ep_stats: self.b.env.ep_stats,
                actions: self.b.actions,
                obs_buf: self.b.obs,
                transitions,
                range,
                map_bank: self.b.env.map_bank,
                agents: self.b.env.agents,
            },
        );
    }

    /// Every env's observation of its host-side state, after writing the
    /// host's states (`states`) and maps (`maps`) back to the engine.
    fn observe(&mut self, states: bool, maps: bool) -> Result<Vec<f32>> {
        let mut rec = Recording::default();
        if states {
            rec.upload(self.b.env.env_state, &self.states);
        }
        if maps {
            rec.upload(self.b.env.maps, &self.maps);
        }
        rec.upload(self.b.state_obs, &self.states);
        // Its step lands in the scratch states; with no step limit it never
        // resets an env, so the maps are only read.
        self.dispatch_step(
            &mut rec,
            self.b.state_obs,
            self.b.transitions_obs,
            self.b.range_before,
        );
        let obs = rec.download(self.b.obs);
        let mut out = self.engine.run(&rec).context("observing the envs")?;
        out.take(obs, self.n * self.obs_dim())
    }

    /// Gives the engine back with the envs' buffers released.
    pub fn into_engine(mut self) -> Box<E> {
        for id in self.b.all() {
            self.engine.release(id);
        }
        self.engine
    }
}
