//! Each kernel on its own, from host slices, on either backend: for RL code
//! that wants one piece (GAE, say) and for the tests that hold the GPU
//! against the CPU twins. Every call makes its buffers, runs one recording
//! and frees them.

use super::env_buffers::EnvBuffers;
use crate::engine::bindings::*;
use crate::engine::consts::ENV_THREADS;
use crate::engine::layout::*;
use crate::engine::recording::{BufferId, BufferKind, Downloads, Engine, Recording};
use crate::engine::shaders::{step_ranges, ShaderDims};
use crate::error::{Classify, Result};
use crate::{bail, ensure};
use bytemuck::Pod;

/// Buffers made on a caller's engine for one call, and the recording that
/// fills them; they go back when it drops.
pub(crate) struct Scratch<'a> {
    pub(crate) engine: &'a mut dyn Engine,
    ids: Vec<BufferId>,
    pub(crate) rec: Recording,
}

impl<'a> Scratch<'a> {
    pub(crate) fn new(engine: &'a mut dyn Engine) -> Self {
        Scratch {
            engine,
            ids: Vec::new(),
            rec: Recording::default(),
        }
    }

    pub(crate) fn buffer<T: Pod>(
        &mut self,
        label: &str,
        kind: BufferKind,
        data: &[T],
    ) -> Result<BufferId> {
        let id = self
            .engine
            .create_buffer(label, std::mem::size_of_val(data) as u64, kind)?;
        self.ids.push(id);
        if !data.is_empty() {
            self.rec.upload(id, data);
        }
        Ok(id)
    }

    pub(crate) fn zeroed(&mut self, label: &str, bytes: usize) -> Result<BufferId> {
        self.made(label, bytes as u64, BufferKind::Storage)
    }

    /// A zeroed buffer of `bytes` bytes.
    pub(crate) fn made(&mut self, label: &str, bytes: u64, kind: BufferKind) -> Result<BufferId> {
        let id = self.engine.create_buffer(label, bytes, kind)?;
        self.ids.push(id);
        Ok(id)
    }

    /// The env buffer set ([`EnvBuffers`]) for `n` envs of `agents` agents,
    /// freed with the scratch.
    pub(crate) fn env_buffers(
        &mut self,
        d: &ShaderDims,
        n: u32,
        agents: u32,
        bank_words: usize,
    ) -> Result<EnvBuffers> {
        let (engine, ids) = (&mut *self.engine, &mut self.ids);
        let mut make = |label: &str, bytes: u64, kind: BufferKind| {
            let id = engine.create_buffer(label, bytes, kind)?;
            ids.push(id);
            Ok(id)
        };
        EnvBuffers::create(&mut make, d, n, agents, bank_words)
    }

    /// Runs the recording so far (and starts a new one).
    pub(crate) fn flush(&mut self) -> Result<Downloads> {
        let rec = std::mem::take(&mut self.rec);
        self.engine.run(&rec)
    }

    fn run(mut self) -> Result<Downloads> {
        let rec = std::mem::take(&mut self.rec);
        self.engine.run(&rec)
    }
}

/// The buffers go back to the engine on every path, failures included: the
/// caller's engine outlives the call.
impl Drop for Scratch<'_> {
    fn drop(&mut self) {
        for id in self.ids.drain(..) {
            self.engine.release(id);
        }
    }
}

/// Env state and maps `[N][2][map_words]` of every env.
#[derive(Clone, Debug, PartialEq)]
pub struct Envs {
    pub states: Vec<EnvState>,
    pub maps: Vec<u32>,
    /// `[file_maps][map_words]` the map file's maps (`crate::env::map_file`), empty for other generators.
    pub bank: Vec<u32>,
}

pub use super::env_buffers::bank_words;

/// Fails unless `agents` holds the `d.agents` agents whose envs `p` splits
/// into blocks, `d` are sizes the kernels can be built for, and `bank` holds
/// the `p.file_maps` maps the kernels will read.
fn check_agents(d: &ShaderDims, p: &EnvParams, agents: &[AgentParams], bank: &[u32]) -> Result<()> {
    crate::engine::contract::check_dims(d)?;
    let mw = d.map_words() as usize;
    if bank.len() % mw != 0 || bank.len() / mw < p.file_maps as usize {
        bail!(
            Input,
            "a map bank of {} words for {} maps of {mw} words",
            bank.len(),
            p.file_maps
        );
    }
    if agents.len() != d.agents as usize
        || p.envs_per_agent == 0
        || p.n_envs != d.agents * p.envs_per_agent
    {
        bail!(
            Input,
            "{} agents' settings for a kernel built for {} agents, and n_envs = {} in blocks of {}: they must agree",
            agents.len(),
            d.agents,
            p.n_envs,
            p.envs_per_agent
        );
    }
    Ok(())
}

/// Starts `p.n_envs` envs (map, target, random step offset) of the agents
/// `agents` (`[K]`, their envs in blocks of `p.envs_per_agent`); `bank` holds
/// the map file's maps when `p.generator` is the file's (else empty).
pub fn env_reset(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    bank: &[u32],
) -> Result<Envs> {
    check_agents(d, p, agents, bank)?;
    let n = p.n_envs as usize;
    let mw = 2 * d.map_words() as usize;
    let mut s = Scratch::new(engine);
    let b = s.env_buffers(d, p.n_envs, agents.len() as u32, bank_words(bank).len())?;
    s.rec.upload(b.envp, std::slice::from_ref(p));
    s.rec.upload(b.map_bank, bank_words(bank));
    s.rec.upload(b.agents, agents);
    s.rec.dispatch(
        d,
        (n as u32).div_ceil(ENV_THREADS),
        EnvResetBindings {
            envp: b.envp,
            env_state: b.env_state,
            maps: b.maps,
            map_bank: b.map_bank,
            agents: b.agents,
        },
    );
    let (state, maps) = (s.rec.download(b.env_state), s.rec.download(b.maps));
    let mut out = s.run()?;
    Ok(Envs {
        states: out.take(state, n)?,
        maps: out.take(maps, n * mw)?,
        bank: bank.to_vec(),
    })
}

/// What a rollout or an env-only run of T steps gives back.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout {
    /// The envs after the last step.
    pub envs: Envs,
    /// `[N]` episodes that ended.
    pub ep_stats: Vec<EpisodeStats>,
    /// `[T][N][obs_dim]` observations.
    pub obs: Vec<f32>,
    /// `[T][N]` transitions.
    pub transitions: Vec<Transition>,
    /// `[N]` value after the last step (0 for `env_step`).
    pub last_value: Vec<f32>,
}

/// Fails unless `envs` and `policy` hold what `p`'s T steps of N envs read.
fn check_steps(
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    envs: &Envs,
    policy: std::result::Result<&[f32], &[u32]>,
) -> Result<()> {
    check_agents(d, p, agents, &envs.bank)?;
    let (n, t) = (p.n_envs as usize, p.rollout_len as usize);
    let mw = 2 * d.map_words() as usize;
    ensure!(
        envs.states.len() == n && envs.maps.len() == n * mw,
        Input,
        "{} env states and {} map words for {n} envs of {mw} words each",
        envs.states.len(),
        envs.maps.len()
    );
    match policy {
        Err(actions) => ensure!(
            actions.len() == t * n,
            Input,
            "{} actions for {t} steps of {n} envs",
            actions.len()
        ),
        Ok(params) => ensure!(
            params.len() == (d.agents * d.agent_params()) as usize,
            Input,
            "{} parameters given for {} agents of {} each",
            params.len(),
            d.agents,
            d.agent_params()
        ),
    }
    Ok(())
}

fn steps(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    envs: &Envs,
    policy: std::result::Result<&[f32], &[u32]>,
) -> Result<Rollout> {
    check_steps(d, p, agents, envs, policy)?;
    let (n, t) = (p.n_envs as usize, p.rollout_len as usize);
    let od = d.obs_dim() as usize;
    let mut s = Scratch::new(engine);
    let b = s.env_buffers(
        d,
        p.n_envs,
        agents.len() as u32,
        bank_words(&envs.bank).len(),
    )?;
    s.rec.upload(b.envp, std::slice::from_ref(p));
    s.rec.upload(b.env_state, &envs.states);
    s.rec.upload(b.maps, &envs.maps);
    s.rec.upload(b.map_bank, bank_words(&envs.bank));
    s.rec.upload(b.agents, agents);
    let obs = s.zeroed("obs", t * n * od * 4)?;
    let trans = s.zeroed("transitions", t * n * std::mem::size_of::<Transition>())?;
    let mut ranges = Vec::new();
    for r in step_ranges(p.rollout_len, d.rollout_chunk(p)) {
        ranges.push(s.buffer("range", BufferKind::Uniform, &[r])?);
    }
    let last = record_steps(&mut s, d, n, &b, (obs, trans), ranges, policy)?;
    let rec = &mut s.rec;
    let (state, maps) = (rec.download(b.env_state), rec.download(b.maps));
    let stats = rec.download(b.ep_stats);
    let (obs, trans) = (rec.download(obs), rec.download(trans));
    let last = last.map(|l| rec.download(l));
    let mut out = s.run()?;
    Ok(Rollout {
        envs: Envs {
            states: out.take(state, n)?,
            maps: out.take(maps, envs.maps.len())?,
            bank: envs.bank.clone(),
        },
        ep_stats: out.take(stats, n)?,
        obs: out.take(obs, t * n * od)?,
        transitions: out.take(trans, t * n)?,
        last_value: match last {
            Some(l) => out.take(l, n)?,
            None => vec![0.0; n],
        },
    })
}

/// Records the dispatches of every step range: the rollout under the
/// policy's parameters (returns its last-value buffer) or the env alone with
/// the given actions.
fn record_steps(
    s: &mut Scratch,
    d: &ShaderDims,
    n: usize,
    b: &EnvBuffers,
    (obs, trans): (BufferId, BufferId),
    ranges: Vec<BufferId>,
    policy: std::result::Result<&[f32], &[u32]>,
) -> Result<Option<BufferId>> {
    let wg = (n as u32).div_ceil(ENV_THREADS);
    Ok(match policy {
        Ok(params) => {
            let params = s.buffer("params", BufferKind::Storage, params)?;
            let last_value = s.zeroed("last_value", n * 4)?;
            for range in ranges {
                let call = RolloutBindings {
                    envp: b.envp,
                    params,
                    env_state: b.env_state,
                    maps: b.maps,
                    ep_stats: b.ep_stats,
                    obs_buf: obs,
                    transitions: trans,
                    last_value,
                    range,
                    map_bank: b.map_bank,
                    agents: b.agents,
                };
                s.rec.dispatch(d, wg, call);
            }
            Some(last_value)
        }
        Err(actions) => {
            let actions = s.buffer("actions", BufferKind::Storage, actions)?;
            for range in ranges {
                let call = EnvStepBindings {
                    envp: b.envp,
                    env_state: b.env_state,
                    maps: b.maps,
                    ep_stats: b.ep_stats,
                    actions,
                    obs_buf: obs,
                    transitions: trans,
                    range,
                    map_bank: b.map_bank,
                    agents: b.agents,
                };
                s.rec.dispatch(d, wg, call);
            }
            None
        }
    })
}

/// The fused rollout: T steps of every env under the policy in `params`
/// (`[K][agent_params]`; agent k's envs are block k of `p.envs_per_agent`).
pub fn rollout(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    params: &[f32],
    envs: &Envs,
) -> Result<Rollout> {
    steps(engine, d, p, agents, envs, Ok(params))
}

/// The environment alone: T steps of every env with `actions` (`[T][N]`).
pub fn env_step(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    p: &EnvParams,
    agents: &[AgentParams],
    envs: &Envs,
    actions: &[u32],
) -> Result<Rollout> {
    steps(engine, d, p, agents, envs, Err(actions))
}

/// GAE over `[T][N]` transitions: (advantage, return) per sample, by the loop
/// or the scan kernel, each env with its agent's gamma and lambda.
pub fn gae(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    scan: bool,
    p: &GaeParams,
    agents: &[AgentParams],
    transitions: &[Transition],
    last_value: &[f32],
) -> Result<Vec<[f32; 2]>> {
    let (n, t) = (p.n_envs as usize, p.rollout_len as usize);
    crate::engine::contract::check_dims(d)?;
    if p.envs_per_agent == 0
        || agents.len() * p.envs_per_agent as usize != n
        || agents.len() != d.agents as usize
    {
        bail!(
            Input,
            "gae: {} agents' settings for {n} envs in blocks of {}, kernels built for {} agents",
            agents.len(),
            p.envs_per_agent,
            d.agents
        );
    }
    if transitions.len() != t * n || last_value.len() != n {
        bail!(
            Input,
            "gae: {} transitions and {} last values for {t} steps of {n} envs",
            transitions.len(),
            last_value.len()
        );
    }
    let mut s = Scratch::new(engine);
    let gaep = s.buffer("gaep", BufferKind::Uniform, std::slice::from_ref(p))?;
    let trans = s.buffer("transitions", BufferKind::Storage, transitions)?;
    let last = s.buffer("last_value", BufferKind::Storage, last_value)?;
    let adv_ret = s.zeroed("adv_ret", n * t * 8)?;
    let agents = s.buffer("agents", BufferKind::Uniform, agents)?;
    let b = GaeBindings {
        gaep,
        transitions: trans,
        last_value: last,
        adv_ret,
        agents,
    };
    if scan {
        s.rec.dispatch(d, n as u32, KernelCall::GaeScan(b));
    } else {
        s.rec
            .dispatch(d, (n as u32).div_ceil(ENV_THREADS), KernelCall::GaeLoop(b));
    }
    let out = s.rec.download(adv_ret);
    s.run()?.take(out, n * t)
}

/// The samples of one minibatch gradient call.
pub struct GradBatch<'a> {
    /// `[K][agent_params]` parameters.
    pub params: &'a [f32],
    /// `[K]` each agent's clip range and loss coefficients.
    pub agents: &'a [AgentParams],
    /// `[batch][obs_dim]` observations.
    pub obs: &'a [f32],
    /// `[batch]` transitions (action, old log-prob, old value).
    pub transitions: &'a [Transition],
    /// `[batch]` (advantage, return).
    pub adv_ret: &'a [[f32; 2]],
    /// `[K]` each agent's key of its sample order ([`crate::cpu::shuffle`]):
    /// agent k's minibatch is positions `mb_start..mb_start + mb_size` of the
    /// order of `p.batch` keyed by `shuffle_keys[k]`, each position `i` the
    /// sample `agent_sample(k, order.index(i), p.n_envs, p.envs_per_agent)`.
    pub shuffle_keys: &'a [u32],
}

/// Per-minibatch advantage (mean, 1/(std + 1e-8)) of `p.agents` agents'
/// `p.minibatches` minibatches of `p.mb_size` each: `[K][minibatches]`.
pub fn adv_stats(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    p: &GradParams,
    shuffle_keys: &[u32],
    adv_ret: &[[f32; 2]],
) -> Result<Vec<[f32; 2]>> {
    let groups = p
        .agents
        .checked_mul(p.minibatches)
        .or_input("adv_stats: too many minibatches")?;
    let mut s = Scratch::new(engine);
    let gradp = s.buffer("gradp", BufferKind::Uniform, std::slice::from_ref(p))?;
    let keys = s.buffer("shuffle_keys", BufferKind::Storage, shuffle_keys)?;
    let ar = s.buffer("adv_ret", BufferKind::Storage, adv_ret)?;
    let adv_norm = s.zeroed("adv_norm", groups as usize * 8)?;
    s.rec.dispatch(
        d,
        groups,
        AdvStatsBindings {
            gradp,
            shuffle_keys: keys,
            adv_ret: ar,
            adv_norm,
        },
    );
    let out = s.rec.download(adv_norm);
    s.run()?.take(out, groups as usize)
}

/// Fails unless the minibatch `b`, its statistics `adv_norm` and `p` agree
/// with each other and with the kernels built for `d`.
fn check_grad_inputs(
    d: &ShaderDims,
    p: &GradParams,
    b: &GradBatch,
    adv_norm: &[[f32; 2]],
) -> Result<()> {
    crate::engine::contract::check_dims(d)?;
    if p.agents != d.agents
        || b.agents.len() != d.agents as usize
        || b.params.len() != (d.agents * d.agent_params()) as usize
    {
        bail!(
            Input,
            "grad: {} agents in the parameters, {} settings and {} parameters for kernels built for {} agents of {} parameters",
            p.agents,
            b.agents.len(),
            b.params.len(),
            d.agents,
            d.agent_params()
        );
    }
    let k = d.agents as usize;
    let samples = b.transitions.len();
    if b.adv_ret.len() != samples || b.obs.len() != samples * d.obs_dim() as usize {
        bail!(
            Input,
            "grad: {} transitions, {} (advantage, return) pairs and {} observation floats: one each per sample ({} floats per observation)",
            samples,
            b.adv_ret.len(),
            b.obs.len(),
            d.obs_dim()
        );
    }
    if p.n_blocks != p.mb_size.div_ceil(d.grad_block()) || b.shuffle_keys.len() != k {
        bail!(
            Input,
            "grad: a minibatch of {} in {} blocks (it takes {} of {}), and {} order keys for {k} agents",
            p.mb_size,
            p.n_blocks,
            p.mb_size.div_ceil(d.grad_block()),
            d.grad_block(),
            b.shuffle_keys.len(),
        );
    }
    if let Some(tr) = b.transitions.iter().find(|t| t.action >= d.n_actions) {
        bail!(
            Input,
            "grad: action {} of a policy with {} actions",
            tr.action,
            d.n_actions
        );
    }
    if p.norm_adv == 1
        && (p.mb_index >= p.minibatches || adv_norm.len() != k * p.minibatches as usize)
    {
        bail!(
            Input,
            "grad: {} advantage statistics for {k} agents x {} minibatches (minibatch {})",
            adv_norm.len(),
            p.minibatches,
            p.mb_index
        );
    }
    Ok(())
}

/// The gradient of each agent's loss over its minibatch (`p.n_blocks` must
/// be `mb_size.div_ceil(grad_block)`), each followed by the N_STATS loss
/// statistics: `[K][grad_row]`.
pub fn grad(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    p: &GradParams,
    b: &GradBatch,
    adv_norm: &[[f32; 2]],
) -> Result<Vec<f32>> {
    check_grad_inputs(d, p, b, adv_norm)?;
    let k = d.agents as usize;
    let row = d.grad_row();
    let mut s = Scratch::new(engine);
    let gradp = s.buffer("gradp", BufferKind::Uniform, std::slice::from_ref(p))?;
    let params = s.buffer("params", BufferKind::Storage, b.params)?;
    let obs = s.buffer("obs", BufferKind::Storage, b.obs)?;
    let trans = s.buffer("transitions", BufferKind::Storage, b.transitions)?;
    let ar = s.buffer("adv_ret", BufferKind::Storage, b.adv_ret)?;
    let keys = s.buffer("shuffle_keys", BufferKind::Storage, b.shuffle_keys)?;
    let norm = s.buffer(
        "adv_norm",
        BufferKind::Storage,
        if adv_norm.is_empty() {
            &[[0.0f32, 1.0]][..]
        } else {
            adv_norm
        },
    )?;
    let agents = s.buffer("agents", BufferKind::Uniform, b.agents)?;
    let partials = s.zeroed("partials", k * p.n_blocks as usize * row * 4)?;
    let grad_out = s.zeroed("grad", k * row * 4)?;
    s.rec.dispatch(
        d,
        k as u32 * p.n_blocks,
        GradBindings {
            gradp,
            params,
            obs_buf: obs,
            transitions: trans,
            adv_ret: ar,
            shuffle_keys: keys,
            adv_norm: norm,
            partials,
            agents,
        },
    );
    s.rec.dispatch(
        d,
        (k * row) as u32,
        GradReduceBindings {
            gradp,
            partials,
            grad_out,
        },
    );
    let out = s.rec.download(grad_out);
    s.run()?.take(out, k * row)
}

/// N sequences of T steps for the recurrent kernels, laid out `[T][N]` as a
/// rollout's buffers are; N is `h0.len() / h2`.
#[derive(Clone, Copy, Debug)]
pub struct GruBatch<'a> {
    /// `[gru_params]` one network for every env, torch's tensors in order
    /// (`crate::cpu::gru::GruLayout`).
    pub params: &'a [f32],
    /// `[N][h2]` hidden state entering step 0.
    pub h0: &'a [f32],
    /// `[T][N][obs_dim]` observations.
    pub obs: &'a [f32],
    /// `[T][N]` nonzero where an episode starts (the state entering the step is zero).
    pub starts: &'a [u32],
    /// `[T][N][n_actions]` cotangents of the outputs.
    pub d_outputs: &'a [f32],
}

/// Steps per dispatch of each pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GruChunks {
    pub forward: u32,
    pub backward: u32,
}

impl GruChunks {
    /// As many steps as keep each invocation within the loop budget
    /// ([`ShaderDims::gru_forward_chunk`], [`ShaderDims::gru_backward_chunk`]).
    pub fn fitting(d: &ShaderDims) -> Self {
        GruChunks {
            forward: d.gru_forward_chunk(),
            backward: d.gru_backward_chunk(),
        }
    }
}

/// What the recurrent kernels give back for a [`GruBatch`].
#[derive(Clone, Debug, PartialEq)]
pub struct GruResult {
    /// `[T][N][n_actions]` the head's outputs.
    pub outputs: Vec<f32>,
    /// `[T][N][h2]` hidden state after each step.
    pub hs: Vec<f32>,
    /// `[N][gru_params]` each env's gradient of `L = Σ d_outputs · outputs`.
    pub grad: Vec<f32>,
}

/// Fails unless `b` holds whole `[T][N]` sequences for the kernels built for
/// `d` and the chunks take at least a step. Returns (N, T).
fn check_gru_batch(d: &ShaderDims, b: &GruBatch, chunks: GruChunks) -> Result<(usize, usize)> {
    crate::engine::contract::check_dims(d)?;
    let (od, h2, na) = (d.obs_dim() as usize, d.h2 as usize, d.n_actions as usize);
    let np = d.gru_params() as usize;
    ensure!(
        b.params.len() == np,
        Input,
        "gru: {} parameters given for a network of {np}",
        b.params.len()
    );
    ensure!(
        !b.h0.is_empty() && b.h0.len() % h2 == 0,
        Input,
        "gru: {} values of h0 are not whole states of {h2} units for one env or more",
        b.h0.len()
    );
    let n = b.h0.len() / h2;
    ensure!(
        b.starts.len() % n == 0,
        Input,
        "gru: {} episode starts are not whole steps of {n} envs",
        b.starts.len()
    );
    let t = b.starts.len() / n;
    ensure!(
        b.obs.len() == t * n * od && b.d_outputs.len() == t * n * na,
        Input,
        "gru: {} observation floats and {} output cotangents for {t} steps of {n} envs ({od} and {na} per step)",
        b.obs.len(),
        b.d_outputs.len()
    );
    ensure!(
        chunks.forward >= 1 && chunks.backward >= 1,
        Input,
        "gru: {chunks:?}: each dispatch must take at least one step"
    );
    Ok((n, t))
}

/// The steps `0..t` in dispatches of `chunk` steps, each its [`GruParams`].
fn gru_ranges(n: usize, t: usize, chunk: u32) -> Vec<GruParams> {
    step_ranges(t as u32, chunk)
        .into_iter()
        .map(|r| GruParams {
            n_envs: n as u32,
            t_begin: r.t_begin,
            t_end: r.t_end,
            _pad0: 0,
        })
        .collect()
}

/// The recurrent network over N sequences: `gru_forward` over the steps in
/// dispatches of `chunks.forward` steps, then `gru_backward` in dispatches
/// of `chunks.backward`, last first, each env's gradient row summed over its
/// steps. Chunks longer than the loop budget allows ([`GruChunks::fitting`])
/// are refused by the kernels' contracts.
pub fn gru(
    engine: &mut dyn Engine,
    d: &ShaderDims,
    b: &GruBatch,
    chunks: GruChunks,
) -> Result<GruResult> {
    let (n, t) = check_gru_batch(d, b, chunks)?;
    let (h2, na, np) = (d.h2 as usize, d.n_actions as usize, d.gru_params() as usize);
    let wg = (n as u32).div_ceil(ENV_THREADS);
    let mut s = Scratch::new(engine);
    let params = s.buffer("gru params", BufferKind::Storage, b.params)?;
    let h0 = s.buffer("h0", BufferKind::Storage, b.h0)?;
    let obs = s.buffer("obs", BufferKind::Storage, b.obs)?;
    let starts = s.buffer("starts", BufferKind::Storage, b.starts)?;
    let d_outputs = s.buffer("d_outputs", BufferKind::Storage, b.d_outputs)?;
    let outputs = s.zeroed("outputs", t * n * na * 4)?;
    let hs = s.zeroed("hs", t * n * h2 * 4)?;
    // The carry and the gradient start from zeros: nothing after the last
    // step sends gradient back.
    let dh = s.zeroed("dh", n * h2 * 4)?;
    let grad = s.zeroed("grad", n * np * 4)?;
    // Every range's uniform first, so that the dispatches run as one submission.
    let uniforms = |s: &mut Scratch, chunk| -> Result<Vec<BufferId>> {
        let ranges = gru_ranges(n, t, chunk);
        ranges
            .iter()
            .map(|r| s.buffer("grup", BufferKind::Uniform, std::slice::from_ref(r)))
            .collect()
    };
    let forward = uniforms(&mut s, chunks.forward)?;
    let backward = uniforms(&mut s, chunks.backward)?;
    for grup in forward {
        let call = GruForwardBindings {
            grup,
            params,
            h0,
            obs,
            starts,
            outputs,
            hs,
        };
        s.rec.dispatch(d, wg, call);
    }
    for grup in backward.into_iter().rev() {
        let call = GruBackwardBindings {
            grup,
            params,
            h0,
            obs,
            starts,
            hs,
            d_outputs,
            dh,
            grad,
        };
        s.rec.dispatch(d, wg, call);
    }
    let (o, h, g) = (
        s.rec.download(outputs),
        s.rec.download(hs),
        s.rec.download(grad),
    );
    let mut out = s.run()?;
    Ok(GruResult {
        outputs: out.take(o, t * n * na)?,
        hs: out.take(h, t * n * h2)?,
        grad: out.take(g, n * np)?,
    })
}
