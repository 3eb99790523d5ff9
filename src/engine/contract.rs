//! What a dispatch needs of the buffers it is given, checked before anything
//! runs. The GPU kernels are built without bounds checks (src/gpu/mod.rs), and
//! the CPU twins index with Rust's checks, which panic: so every index a kernel
//! computes from its sizes (`ShaderDims`, the uniforms it is bound) must land
//! inside the buffers it is bound. No kernel reads an index from a buffer (a
//! minibatch's sample order is computed from its key), so the sizes and the
//! uniforms decide every index. Both engines run
//! the same checks, so a recording that breaks them fails the same way on both,
//! and before any of its steps ran.

use crate::engine::bindings::{self, *};
use crate::engine::consts::ENV_THREADS;
use crate::engine::layout::*;
use crate::engine::recording::{BufferId, BufferKind, Recording, Step};
use crate::engine::shaders::{Kernel, ShaderDims, MAX_AGENTS};
use crate::error::{Context, Error, Result};
use crate::{bail, ensure};
use bytemuck::Pod;
use std::collections::HashMap;
use std::mem::size_of;

/// Workgroups of the explained-variance partial sums per agent (ev_partials.wgsl EV_GROUPS).
const EV_GROUPS: u64 = crate::engine::consts::EV_GROUPS as u64;

/// Fails unless the kernels can be built for `d`: the sizes the config allows.
pub fn check_dims(d: &ShaderDims) -> Result<()> {
    let in_range = |what: &str, v: u32, lo: u32, hi: u32| {
        if v < lo || v > hi {
            bail!(
                Input,
                "kernel sizes: {what} = {v} is out of range {lo}..={hi}"
            );
        }
        Ok(())
    };
    in_range("rays", d.rays, 0, 16)?;
    in_range("hidden units h1", d.h1, 1, 64)?;
    in_range("hidden units h2", d.h2, 1, 64)?;
    in_range("map width", d.map_w, 4, 64)?;
    in_range("map height", d.map_h, 4, 64)?;
    in_range("agents", d.agents, 1, MAX_AGENTS)?;
    let actions = if d.turtlebot { 2 } else { 4 };
    if d.n_actions != actions {
        bail!(
            Input,
            "kernel sizes: {} actions, but the {} dynamics have {actions}",
            d.n_actions,
            if d.turtlebot { "turtlebot" } else { "grid" }
        );
    }
    Ok(())
}

/// What the host knows of one bound buffer's contents.
#[derive(Clone, Copy, Debug)]
pub enum Contents<'a> {
    /// The buffer itself (the CPU twins' slices).
    Data(&'a [u8]),
    /// What the engine's ledger kept: a uniform's bytes.
    Tracked { uniform: &'a [u8] },
}

/// One buffer as a dispatch binds it.
#[derive(Clone, Copy, Debug)]
pub struct Bound<'a> {
    /// Bytes the buffer was made with.
    pub bytes: u64,
    /// How it was made; `None` for a bare slice (no kind to compare).
    pub kind: Option<BufferKind>,
    pub contents: Contents<'a>,
}

impl Bound<'_> {
    fn uniform<T: Pod>(&self) -> Option<T> {
        let bytes = match self.contents {
            Contents::Data(d) => d,
            Contents::Tracked { uniform } => uniform,
        };
        let n = size_of::<T>();
        (bytes.len() >= n).then(|| bytemuck::pod_read_unaligned(&bytes[..n]))
    }
}

/// The binding names of `kernel`, as the WGSL declares them, in `@binding` order.
fn binding_name(kernel: Kernel, i: usize) -> &'static str {
    bindings::table(kernel).get(i).map_or("?", |s| s.name)
}

/// One kernel's checks over its bound buffers.
struct Checker<'a, 'b> {
    kernel: Kernel,
    bound: &'a [Bound<'b>],
}

impl Checker<'_, '_> {
    fn at(&self, i: usize) -> String {
        format!(
            "{} binding {i} ({})",
            self.kernel.name(),
            binding_name(self.kernel, i)
        )
    }

    /// Binding `i` holds at least `bytes` bytes; `what` says why it must.
    fn need(&self, i: usize, bytes: u128, what: impl FnOnce() -> String) -> Result<()> {
        let have = self.bound[i].bytes;
        if (have as u128) < bytes {
            bail!(
                Input,
                "{}: the buffer has {have} bytes, the kernel uses {bytes} ({})",
                self.at(i),
                what()
            );
        }
        Ok(())
    }

    fn uniform<T: Pod>(&self, i: usize) -> Result<T> {
        self.need(i, size_of::<T>() as u128, || {
            std::any::type_name::<T>()
                .rsplit("::")
                .next()
                .unwrap_or("struct")
                .to_string()
        })?;
        self.bound[i]
            .uniform()
            .ok_or_else(|| Error::input(format!("{}: its contents are unknown", self.at(i))))
    }

    /// The sample orders' keys (binding `keys`) cover `p.agents`, the positions read (`0..upto`) lie in each agent's order of
    /// `p.batch`, and the agents' envs in the `[T][N]` buffers: returns the
    /// samples the `[T][N]` buffers must hold (one past the largest index).
    fn orders(&self, p: &GradParams, keys: usize, upto: u128) -> Result<u128> {
        let (k, epa) = (p.agents as u128, p.envs_per_agent as u128);
        self.need(keys, k * 4, || format!("{k} agents' keys"))?;
        if upto > p.batch as u128 {
            bail!(
                Input,
                "{}: reads positions up to {upto} of orders of {} samples",
                self.kernel.name(),
                p.batch
            );
        }
        if epa == 0 || k * epa > p.n_envs as u128 {
            bail!(
                Input,
                "{}: {k} agents of {epa} envs each among {} envs",
                self.kernel.name(),
                p.n_envs
            );
        }
        // agent_sample grows with the index when the agents' envs fit in
        // n_envs, so the last agent's last sample is the largest.
        if p.batch == 0 {
            return Ok(0);
        }
        let last = p.batch as u128 - 1;
        let t = last / epa;
        Ok(t * p.n_envs as u128 + (k - 1) * epa + (last - t * epa) + 1)
    }

    /// The agents uniform: the WGSL declares `array<AgentParams, N_AGENTS>`.
    fn agents(&self, i: usize, d: &ShaderDims) -> Result<()> {
        self.need(
            i,
            d.agents as u128 * size_of::<AgentParams>() as u128,
            || format!("{} agents' settings", d.agents),
        )
    }

    /// The agents' parameters, `[K][agent_params]` f32.
    fn params(&self, i: usize, d: &ShaderDims) -> Result<()> {
        self.need(i, d.agents as u128 * d.agent_params() as u128 * 4, || {
            format!("{} agents of {} parameters", d.agents, d.agent_params())
        })
    }

    fn covers(&self, workgroups: u32, needed: u128, what: &str) -> Result<()> {
        if (workgroups as u128) < needed {
            bail!(
                Input,
                "{}: {workgroups} workgroups do not cover the work: {what} needs {needed}",
                self.kernel.name()
            );
        }
        Ok(())
    }
}

/// Envs in blocks of `epa` per agent must name agents the kernels were built for.
fn check_agent_blocks(kernel: Kernel, d: &ShaderDims, n: u32, epa: u32) -> Result<()> {
    if epa == 0 {
        bail!(Input, "{}: envs_per_agent is 0", kernel.name());
    }
    let agents = n.div_ceil(epa);
    if agents > d.agents {
        bail!(
            Input,
            "{}: {n} envs in blocks of {epa} make {agents} agents, but the kernels are built for {}",
            kernel.name(),
            d.agents
        );
    }
    Ok(())
}

/// Fails unless `kernel` over `workgroups` workgroups, built for `d`, stays
/// inside the buffers `bound` (in `@binding` order) and covers its work.
pub fn check_dispatch(
    kernel: Kernel,
    d: &ShaderDims,
    workgroups: u32,
    bound: &[Bound],
) -> Result<()> {
    check_dims(d)?;
    let table = bindings::table(kernel);
    if bound.len() != table.len() {
        bail!(
            Input,
            "{}: {} buffers bound, the kernel declares {}",
            kernel.name(),
            bound.len(),
            table.len()
        );
    }
    let c = Checker { kernel, bound };
    for (i, (b, slot)) in bound.iter().zip(table).enumerate() {
        let want = match slot.binding {
            Binding::Uniform => BufferKind::Uniform,
            _ => BufferKind::Storage,
        };
        if let Some(kind) = b.kind {
            ensure!(
                kind == want,
                Input,
                "{}: a {kind:?} buffer where the kernel binds {want:?}",
                c.at(i)
            );
        }
    }
    match kernel {
        Kernel::EnvReset => check_env_reset(&c, d, workgroups),
        Kernel::EnvStep => check_env_step(&c, d, workgroups),
        Kernel::Rollout => check_rollout(&c, d, workgroups),
        Kernel::GaeLoop | Kernel::GaeScan => check_gae(&c, d, workgroups),
        Kernel::EvPartials => check_ev_partials(&c, d, workgroups),
        Kernel::AdvStats => check_adv_stats(&c, workgroups),
        Kernel::Grad => check_grad(&c, d, workgroups),
        Kernel::Act => check_act(&c, d, workgroups),
        Kernel::GradReduce => check_grad_reduce(&c, d, workgroups),
        Kernel::GruForward => check_gru_forward(&c, d, workgroups),
        Kernel::GruBackward => check_gru_backward(&c, d, workgroups),
    }
}

fn u(v: u32) -> u128 {
    v as u128
}

/// The env set's slots of any env kernel's `AT` (their fields share names).
macro_rules! env_slots {
    ($at:expr) => {
        EnvSlots {
            envp: $at.envp,
            env_state: $at.env_state,
            maps: $at.maps,
            map_bank: $at.map_bank,
            agents: $at.agents,
        }
    };
}

/// The stepping slots of `env_step`'s or `rollout`'s `AT`.
macro_rules! step_slots {
    ($at:expr) => {
        StepSlots {
            ep_stats: $at.ep_stats,
            obs_buf: $at.obs_buf,
            transitions: $at.transitions,
            range: $at.range,
        }
    };
}

/// Where the env kernels keep the env's own buffers.
struct EnvSlots {
    envp: usize,
    env_state: usize,
    maps: usize,
    map_bank: usize,
    agents: usize,
}

/// What every env kernel binds: its uniform, each env's state and maps, the
/// map bank and the agents. Returns the uniform.
fn check_envs(c: &Checker, d: &ShaderDims, workgroups: u32, s: EnvSlots) -> Result<EnvParams> {
    let kernel = c.kernel;
    let p: EnvParams = c.uniform(s.envp)?;
    let n = u(p.n_envs);
    let mw = u(d.map_words());
    check_agent_blocks(kernel, d, p.n_envs, p.envs_per_agent)?;
    ensure!(p.max_steps != 0, Input, "{}: max_steps is 0", kernel.name());
    c.covers(
        workgroups,
        n.div_ceil(ENV_THREADS as u128),
        "one invocation per env",
    )?;
    c.need(s.env_state, n * size_of::<EnvState>() as u128, || {
        format!("{n} env states")
    })?;
    c.need(s.maps, n * 2 * mw * 4, || {
        format!("{n} envs x 2 masks x {mw} words")
    })?;
    c.need(s.map_bank, u(p.file_maps) * mw * 4, || {
        format!("{} file maps x {mw} words", p.file_maps)
    })?;
    c.agents(s.agents, d)?;
    Ok(p)
}

/// Where the stepping kernels write a dispatch's steps.
struct StepSlots {
    ep_stats: usize,
    obs_buf: usize,
    transitions: usize,
    range: usize,
}

/// The steps of a dispatch (its `StepRange`) and the buffers they fill.
/// Returns the range.
fn check_steps(c: &Checker, d: &ShaderDims, p: &EnvParams, s: StepSlots) -> Result<StepRange> {
    let kernel = c.kernel;
    let (n, od) = (u(p.n_envs), u(d.obs_dim()));
    let r: StepRange = c.uniform(s.range)?;
    ensure!(
        r.t_begin <= r.t_end,
        Input,
        "{}: step range {}..{} runs backwards",
        kernel.name(),
        r.t_begin,
        r.t_end
    );
    ensure!(
        r.obs_after <= u32::from(kernel == Kernel::EnvStep),
        Input,
        "{}: obs_after is {}; only env_step takes 1 (after each step)",
        kernel.name(),
        r.obs_after
    );
    let rows = u(r.t_end) * n;
    c.need(s.ep_stats, n * size_of::<EpisodeStats>() as u128, || {
        format!("{n} episode statistics")
    })?;
    c.need(s.obs_buf, rows * od * 4, || {
        format!("{} steps x {n} envs x {od} features", r.t_end)
    })?;
    c.need(
        s.transitions,
        rows * size_of::<Transition>() as u128,
        || format!("{} steps x {n} envs", r.t_end),
    )?;
    Ok(r)
}

fn check_env_reset(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = EnvResetBindings::AT;
    let envs = env_slots!(at);
    check_envs(c, d, workgroups, envs).map(|_| ())
}

fn check_env_step(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = EnvStepBindings::AT;
    let envs = env_slots!(at);
    let p = check_envs(c, d, workgroups, envs)?;
    let steps = step_slots!(at);
    let r = check_steps(c, d, &p, steps)?;
    let n = u(p.n_envs);
    c.need(at.actions, u(r.t_end) * n * 4, || {
        format!("{} steps x {n} envs of actions", r.t_end)
    })
}

fn check_rollout(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = RolloutBindings::AT;
    let envs = env_slots!(at);
    let p = check_envs(c, d, workgroups, envs)?;
    let steps = step_slots!(at);
    check_steps(c, d, &p, steps)?;
    c.params(at.params, d)?;
    let n = u(p.n_envs);
    c.need(at.last_value, n * 4, || format!("{n} values"))
}

fn check_gae(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = GaeBindings::AT;
    let p: GaeParams = c.uniform(at.gaep)?;
    let (n, t) = (u(p.n_envs), u(p.rollout_len));
    check_agent_blocks(c.kernel, d, p.n_envs, p.envs_per_agent)?;
    if c.kernel == Kernel::GaeScan {
        c.covers(workgroups, n, "one workgroup per env")?;
    } else {
        c.covers(
            workgroups,
            n.div_ceil(ENV_THREADS as u128),
            "one invocation per env",
        )?;
    }
    c.need(
        at.transitions,
        t * n * size_of::<Transition>() as u128,
        || format!("{t} steps x {n} envs"),
    )?;
    c.need(at.last_value, n * 4, || format!("{n} values"))?;
    c.need(at.adv_ret, t * n * 8, || format!("{t} steps x {n} envs"))?;
    c.agents(at.agents, d)
}

fn check_ev_partials(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = EvPartialsBindings::AT;
    let p: GaeParams = c.uniform(at.gaep)?;
    let (n, t, epa) = (u(p.n_envs), u(p.rollout_len), u(p.envs_per_agent));
    ensure!(
        p.envs_per_agent != 0,
        Input,
        "{}: envs_per_agent is 0",
        c.kernel.name()
    );
    let k = u(d.agents);
    c.covers(workgroups, k * EV_GROUPS as u128, "each agent's groups")?;
    // Agent k's last sample sits at (T - 1) * N + k * epa + epa - 1.
    let reach = if t == 0 { 0 } else { (t - 1) * n + k * epa };
    let what = || format!("{k} agents x {epa} envs over {t} steps of {n} envs");
    c.need(
        at.transitions,
        reach * size_of::<Transition>() as u128,
        what,
    )?;
    c.need(at.adv_ret, reach * 8, what)?;
    c.need(at.ev_out, k * EV_GROUPS as u128 * 16, || {
        format!("{k} agents x {EV_GROUPS} partial sums")
    })
}

fn check_adv_stats(c: &Checker, workgroups: u32) -> Result<()> {
    let at = AdvStatsBindings::AT;
    let p: GradParams = c.uniform(at.gradp)?;
    ensure!(
        p.minibatches != 0,
        Input,
        "{}: minibatches is 0",
        c.kernel.name()
    );
    let groups = u(p.agents) * u(p.minibatches);
    c.covers(workgroups, groups, "one workgroup per agent and minibatch")?;
    if p.agents > 0 {
        let reach = c.orders(&p, at.shuffle_keys, u(p.minibatches) * u(p.mb_size))?;
        c.need(at.adv_ret, reach * 8, || {
            format!(
                "{} agents' {} samples among {} envs",
                p.agents, p.batch, p.n_envs
            )
        })?;
    }
    c.need(at.adv_norm, groups * 8, || format!("{groups} minibatches"))
}

/// The gradient's uniform against the kernels it runs on.
fn check_grad_params(kernel: Kernel, d: &ShaderDims, p: &GradParams) -> Result<()> {
    let block = u(d.grad_block());
    ensure!(p.n_blocks != 0, Input, "{}: n_blocks is 0", kernel.name());
    ensure!(
        p.agents <= d.agents,
        Input,
        "{}: {} agents in the minibatch, the kernels are built for {}",
        kernel.name(),
        p.agents,
        d.agents
    );
    ensure!(
        u(p.n_blocks) * block >= u(p.mb_size),
        Input,
        "{}: {} blocks of {block} samples do not cover a minibatch of {}",
        kernel.name(),
        p.n_blocks,
        p.mb_size
    );
    Ok(())
}

fn check_grad(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = GradBindings::AT;
    let p: GradParams = c.uniform(at.gradp)?;
    check_grad_params(c.kernel, d, &p)?;
    let (k, nb, od) = (u(p.agents), u(p.n_blocks), u(d.obs_dim()));
    c.covers(workgroups, k * nb, "each agent's blocks")?;
    c.params(at.params, d)?;
    if p.agents > 0 && p.mb_size > 0 {
        let reach = c.orders(&p, at.shuffle_keys, u(p.mb_start) + u(p.mb_size))?;
        let what = || format!("{k} agents' {} samples among {} envs", p.batch, p.n_envs);
        c.need(at.obs_buf, reach * od * 4, what)?;
        c.need(
            at.transitions,
            reach * size_of::<Transition>() as u128,
            what,
        )?;
        c.need(at.adv_ret, reach * 8, what)?;
    }
    if p.norm_adv == 1 {
        ensure!(
            p.mb_index < p.minibatches,
            Input,
            "{}: minibatch {} of {}",
            c.kernel.name(),
            p.mb_index,
            p.minibatches
        );
        c.need(at.adv_norm, k * u(p.minibatches) * 8, || {
            format!("{k} agents x {} minibatches", p.minibatches)
        })?;
    }
    c.need(at.partials, k * nb * u(d.grad_row() as u32) * 4, || {
        format!("{k} agents x {nb} blocks x {} floats", d.grad_row())
    })?;
    c.agents(at.agents, d)
}

fn check_act(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = ActBindings::AT;
    let p: ActParams = c.uniform(at.actp)?;
    let (b, od) = (u(p.n_obs), u(d.obs_dim()));
    ensure!(
        d.agents == 1,
        Input,
        "act: kernels built for {} agents; it serves one",
        d.agents
    );
    c.covers(
        workgroups,
        b.div_ceil(ENV_THREADS as u128),
        "one invocation per observation",
    )?;
    c.params(at.params, d)?;
    c.need(at.obs_in, b * od * 4, || {
        format!("{b} observations x {od} features")
    })?;
    for (i, what) in [
        (at.uniforms, "uniforms"),
        (at.actions, "actions"),
        (at.logps, "log-probabilities"),
    ] {
        c.need(i, b * 4, || format!("{b} {what}"))?;
    }
    Ok(())
}

fn check_grad_reduce(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = GradReduceBindings::AT;
    let p: GradParams = c.uniform(at.gradp)?;
    let (k, nb, row) = (u(p.agents), u(p.n_blocks), u(d.grad_row() as u32));
    c.covers(workgroups, k * row, "one workgroup per agent and entry")?;
    c.need(at.partials, k * nb * row * 4, || {
        format!("{k} agents x {nb} blocks x {row} floats")
    })?;
    c.need(at.grad_out, k * row * 4, || {
        format!("{k} agents x {row} floats")
    })
}

/// Where the recurrent kernels keep what both read.
struct GruSlots {
    grup: usize,
    params: usize,
    h0: usize,
    obs: usize,
    starts: usize,
    hs: usize,
}

/// The [`GruSlots`] of a GRU kernel's binding indices (`Bindings::AT`): both
/// tables name these bindings alike.
macro_rules! gru_slots {
    ($at:expr) => {
        GruSlots {
            grup: $at.grup,
            params: $at.params,
            h0: $at.h0,
            obs: $at.obs,
            starts: $at.starts,
            hs: $at.hs,
        }
    };
}

/// The recurrent network's sequences as both GRU kernels read them: the
/// dispatch's steps, no more of them than an invocation's loop budget holds
/// (`chunk`, from [`ShaderDims::gru_forward_chunk`] or
/// [`ShaderDims::gru_backward_chunk`]: past it llvmpipe would stop the
/// invocation part way), one invocation per env, the network, h0, and the
/// `[T][N]` buffers up to `t_end`. Returns the uniform.
fn check_gru(
    c: &Checker,
    d: &ShaderDims,
    workgroups: u32,
    s: GruSlots,
    chunk: u32,
) -> Result<GruParams> {
    let kernel = c.kernel.name();
    let p: GruParams = c.uniform(s.grup)?;
    ensure!(
        p.t_begin <= p.t_end,
        Input,
        "{kernel}: step range {}..{} runs backwards",
        p.t_begin,
        p.t_end
    );
    ensure!(
        chunk >= 1,
        Input,
        "{kernel}: one step of the network at these sizes (obs {}, hidden {}-{}) takes more loop iterations than an invocation may run",
        d.obs_dim(),
        d.h1,
        d.h2
    );
    ensure!(
        p.t_end - p.t_begin <= chunk,
        Input,
        "{kernel}: steps {}..{} in one dispatch; at most {chunk} keep an invocation within {} loop iterations",
        p.t_begin,
        p.t_end,
        crate::engine::shaders::LOOP_LIMIT
    );
    let (n, h2) = (u(p.n_envs), u(d.h2));
    c.covers(
        workgroups,
        n.div_ceil(ENV_THREADS as u128),
        "one invocation per env",
    )?;
    c.need(s.params, u(d.gru_params()) * 4, || {
        format!("{} parameters", d.gru_params())
    })?;
    c.need(s.h0, n * h2 * 4, || format!("{n} envs x {h2} units"))?;
    let rows = u(p.t_end) * n;
    let steps = || format!("{} steps x {n} envs", p.t_end);
    c.need(s.obs, rows * u(d.obs_dim()) * 4, || {
        format!("{} x {} features", steps(), d.obs_dim())
    })?;
    c.need(s.starts, rows * 4, steps)?;
    c.need(s.hs, rows * h2 * 4, || format!("{} x {h2} units", steps()))?;
    Ok(p)
}

fn check_gru_forward(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = GruForwardBindings::AT;
    let slots = gru_slots!(at);
    let p = check_gru(c, d, workgroups, slots, d.gru_forward_chunk())?;
    let (n, na) = (u(p.n_envs), u(d.n_actions));
    c.need(at.outputs, u(p.t_end) * n * na * 4, || {
        format!("{} steps x {n} envs x {na} outputs", p.t_end)
    })
}

fn check_gru_backward(c: &Checker, d: &ShaderDims, workgroups: u32) -> Result<()> {
    let at = GruBackwardBindings::AT;
    let slots = gru_slots!(at);
    let p = check_gru(c, d, workgroups, slots, d.gru_backward_chunk())?;
    let (n, na, h2, np) = (u(p.n_envs), u(d.n_actions), u(d.h2), u(d.gru_params()));
    c.need(at.d_outputs, u(p.t_end) * n * na * 4, || {
        format!("{} steps x {n} envs x {na} outputs", p.t_end)
    })?;
    c.need(at.dh, n * h2 * 4, || format!("{n} envs x {h2} units"))?;
    c.need(at.grad, n * np * 4, || {
        format!("{n} envs x {np} parameters")
    })
}

/// What an engine's ledger keeps of one buffer.
#[derive(Clone, Debug)]
struct Entry {
    bytes: u64,
    kind: BufferKind,
    /// A uniform's contents (uploads land at its start).
    uniform: Vec<u8>,
}

impl Entry {
    fn upload(&mut self, data: &[u8]) {
        if self.kind == BufferKind::Uniform {
            self.uniform[..data.len()].copy_from_slice(data);
        }
    }
}

/// Sizes, kinds and host-known contents of an engine's buffers, indexed by
/// [`BufferId`]: what [`check_dispatch`] needs on an engine whose buffers the
/// host cannot read (and uses on the CPU too, so both fail alike).
#[derive(Debug, Default)]
pub struct Ledger {
    entries: Vec<Option<Entry>>,
}

impl Ledger {
    /// Records a new zeroed buffer; its id is the next index.
    pub fn create(&mut self, bytes: u64, kind: BufferKind) -> BufferId {
        let uniform = match kind {
            BufferKind::Uniform => vec![0; bytes as usize],
            BufferKind::Storage => Vec::new(),
        };
        self.entries.push(Some(Entry {
            bytes,
            kind,
            uniform,
        }));
        BufferId(self.entries.len() - 1)
    }

    pub fn release(&mut self, id: BufferId) {
        if let Some(e) = self.entries.get_mut(id.0) {
            *e = None;
        }
    }

    /// Bytes buffer `id` was made with.
    pub fn bytes(&self, id: BufferId) -> Option<u64> {
        self.entries.get(id.0)?.as_ref().map(|e| e.bytes)
    }

    /// Checks every step of `rec` in order, as its uploads and dispatches
    /// would leave the buffers, and on success keeps what they leave.
    pub fn check(&mut self, rec: &Recording) -> Result<()> {
        let checked = self.check_only(rec)?;
        self.commit(checked);
        Ok(())
    }

    /// [`Ledger::check`] without keeping anything yet: what `rec` leaves,
    /// for [`Ledger::commit`] once the engine is sure it runs all of it.
    pub fn check_only(&self, rec: &Recording) -> Result<Checked> {
        let mut pass = Pass {
            entries: &self.entries,
            touched: HashMap::new(),
        };
        for (s, step) in rec.steps.iter().enumerate() {
            let at = || format!("step {s} of the recording");
            match step {
                Step::Upload { buffer, data } => pass.upload(*buffer, data).with_context(at)?,
                Step::Download { buffer } => {
                    pass.entry(*buffer).with_context(at)?;
                }
                Step::Dispatch {
                    kernel,
                    dims,
                    workgroups,
                    bindings,
                } => pass
                    .dispatch(*kernel, dims, *workgroups, bindings)
                    .with_context(at)?,
                Step::Copy { src, dst } => pass.copy(*src, *dst).with_context(at)?,
            }
        }
        Ok(Checked(pass.touched))
    }

    /// Keeps what a checked recording leaves in its buffers.
    pub fn commit(&mut self, checked: Checked) {
        for (i, e) in checked.0 {
            if let Some(slot) = self.entries.get_mut(i) {
                *slot = Some(e);
            }
        }
    }
}

/// One check of a recording: the ledger's entries as its steps so far
/// leave them.
struct Pass<'a> {
    entries: &'a [Option<Entry>],
    touched: HashMap<usize, Entry>,
}

impl Pass<'_> {
    fn entry(&mut self, id: BufferId) -> Result<&mut Entry> {
        match self.touched.entry(id.0) {
            std::collections::hash_map::Entry::Occupied(o) => Ok(o.into_mut()),
            std::collections::hash_map::Entry::Vacant(v) => {
                let e = self
                    .entries
                    .get(id.0)
                    .and_then(Option::as_ref)
                    .ok_or_else(|| {
                        Error::input(format!("buffer {} was released or never made", id.0))
                    })?;
                Ok(v.insert(e.clone()))
            }
        }
    }

    fn upload(&mut self, buffer: BufferId, data: &[u8]) -> Result<()> {
        let e = self.entry(buffer)?;
        ensure!(
            data.len() as u64 <= e.bytes,
            Input,
            "upload of {} bytes into buffer {} of {} bytes",
            data.len(),
            buffer.0,
            e.bytes
        );
        e.upload(data);
        Ok(())
    }

    fn dispatch(
        &mut self,
        kernel: Kernel,
        dims: &ShaderDims,
        workgroups: u32,
        bindings: &[BufferId],
    ) -> Result<()> {
        for (i, a) in bindings.iter().enumerate() {
            ensure!(
                !bindings[..i].contains(a),
                Input,
                "{} binds buffer {} twice",
                kernel.name(),
                a.0
            );
            self.entry(*a).context(kernel.name())?;
        }
        let bound: Vec<Bound> = bindings
            .iter()
            .map(|id| {
                let e = &self.touched[&id.0];
                Bound {
                    bytes: e.bytes,
                    kind: Some(e.kind),
                    contents: Contents::Tracked {
                        uniform: &e.uniform,
                    },
                }
            })
            .collect();
        check_dispatch(kernel, dims, workgroups, &bound)
    }

    fn copy(&mut self, src: BufferId, dst: BufferId) -> Result<()> {
        let from = self.entry(src)?.clone();
        let to = self.entry(dst)?;
        let storage = from.kind == BufferKind::Storage && to.kind == BufferKind::Storage;
        ensure!(
            from.bytes <= to.bytes && storage && src != dst,
            Input,
            "copies go between two storage buffers, the destination at least as large: buffer {} ({} bytes, {:?}) into buffer {} ({} bytes, {:?})",
            src.0,
            from.bytes,
            from.kind,
            dst.0,
            to.bytes,
            to.kind
        );
        Ok(())
    }
}

/// What a checked recording leaves in the buffers it touches.
#[derive(Debug)]
pub struct Checked(HashMap<usize, Entry>);
