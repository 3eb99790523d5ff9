//! Batched inference on an engine: a trained actor's actions for batches of
//! observations by the `act` kernel (the rollout's forward pass and sampling
//! rule, `shared/mlp.wgsl`, without the env), what `gridnav.Policy.act` runs.
//! The uniforms the sampled actions are drawn at are the caller's, so a host
//! stream gives the same actions on every engine.

use crate::engine::bindings::ActBindings;
use crate::engine::consts::ENV_THREADS;
use crate::engine::layout::ActParams;
use crate::engine::recording::{BufferId, BufferKind, Engine, Recording};
use crate::engine::shaders::ShaderDims;
use anyhow::{bail, Context};

/// One batch's actions and their log-probabilities.
#[derive(Clone, Debug, PartialEq)]
pub struct Acted {
    pub actions: Vec<u32>,
    pub logps: Vec<f32>,
}

/// The batch buffers, made for `capacity` observations.
struct Batch {
    capacity: usize,
    obs: BufferId,
    uniforms: BufferId,
    actions: BufferId,
    logps: BufferId,
}

/// One agent's parameters on an engine, acting on batches.
pub struct Actor<E: Engine + ?Sized = dyn Engine> {
    engine: Box<E>,
    dims: ShaderDims,
    actp: BufferId,
    params: BufferId,
    batch: Option<Batch>,
}

impl<E: Engine + ?Sized> Actor<E> {
    /// The actor of `params` (one agent's actor then critic, laid out for
    /// `dims`) on `engine`.
    pub fn new(dims: ShaderDims, params: &[f32], mut engine: Box<E>) -> anyhow::Result<Self> {
        crate::engine::contract::check_dims(&dims)?;
        if dims.agents != 1 {
            bail!("an actor is one agent's, not {}", dims.agents);
        }
        if params.len() != dims.agent_params() as usize {
            bail!(
                "{} parameters for a network of {}",
                params.len(),
                dims.agent_params()
            );
        }
        let actp = engine.create_buffer(
            "actp",
            std::mem::size_of::<ActParams>() as u64,
            BufferKind::Uniform,
        )?;
        let pbuf = engine.create_buffer("params", params.len() as u64 * 4, BufferKind::Storage)?;
        let mut rec = Recording::default();
        rec.upload(pbuf, params);
        engine
            .run(&rec)
            .context("uploading the actor's parameters")?;
        Ok(Actor {
            engine,
            dims,
            actp,
            params: pbuf,
            batch: None,
        })
    }

    pub fn dims(&self) -> &ShaderDims {
        &self.dims
    }

    /// The engine's one-line description.
    pub fn describe(&self) -> String {
        self.engine.describe()
    }

    /// Actions for `obs` (`[B][obs_dim]`): the most likely under `greedy`,
    /// else each drawn at its entry of `uniforms` (`[B]`, in [0, 1)).
    pub fn act(&mut self, obs: &[f32], uniforms: &[f32], greedy: bool) -> anyhow::Result<Acted> {
        let b = check_batch(&self.dims, obs, uniforms)?;
        if b == 0 {
            return Ok(Acted {
                actions: Vec::new(),
                logps: Vec::new(),
            });
        }
        let n_obs = u32::try_from(b).context("more observations than a dispatch takes")?;
        self.batch_for(b)?;
        let bufs = self.batch.as_ref().expect("made by batch_for");
        let mut rec = Recording::default();
        rec.upload(
            self.actp,
            &[ActParams {
                n_obs,
                greedy: greedy as u32,
                ..Default::default()
            }],
        );
        rec.upload(bufs.obs, obs);
        rec.upload(bufs.uniforms, uniforms);
        rec.dispatch(
            &self.dims,
            n_obs.div_ceil(ENV_THREADS),
            ActBindings {
                actp: self.actp,
                params: self.params,
                obs_in: bufs.obs,
                uniforms: bufs.uniforms,
                actions: bufs.actions,
                logps: bufs.logps,
            },
        );
        let (a, l) = (rec.download(bufs.actions), rec.download(bufs.logps));
        let mut out = self.engine.run(&rec).context("acting")?;
        Ok(Acted {
            actions: out.take(a, b)?,
            logps: out.take(l, b)?,
        })
    }

    /// Makes the batch buffers hold `b` observations (kept between batches,
    /// remade only for a larger one).
    fn batch_for(&mut self, b: usize) -> anyhow::Result<()> {
        if self.batch.as_ref().is_some_and(|x| x.capacity >= b) {
            return Ok(());
        }
        if let Some(old) = self.batch.take() {
            for id in [old.obs, old.uniforms, old.actions, old.logps] {
                self.engine.release(id);
            }
        }
        let od = self.dims.obs_dim() as u64;
        let obs_bytes = b as u64 * od * 4;
        if obs_bytes > self.engine.max_storage_bytes() {
            bail!(
                "{} cannot bind the {obs_bytes}-byte buffer of {b} observations: act in smaller batches",
                self.engine.describe()
            );
        }
        let e = &mut self.engine;
        let mut storage =
            |label: &str, bytes: u64| e.create_buffer(label, bytes, BufferKind::Storage);
        self.batch = Some(Batch {
            capacity: b,
            obs: storage("obs_in", obs_bytes)?,
            uniforms: storage("uniforms", b as u64 * 4)?,
            actions: storage("actions", b as u64 * 4)?,
            logps: storage("logps", b as u64 * 4)?,
        });
        Ok(())
    }
}

/// [`Actor::act`] on the host by the kernel's CPU twin (`cpu::act`), with
/// no engine: the reference the engine path is held to.
pub fn act_on_host(
    dims: &ShaderDims,
    params: &[f32],
    obs: &[f32],
    uniforms: &[f32],
    greedy: bool,
) -> anyhow::Result<Acted> {
    crate::engine::contract::check_dims(dims)?;
    if params.len() != dims.agent_params() as usize {
        bail!(
            "{} parameters for a network of {}",
            params.len(),
            dims.agent_params()
        );
    }
    let b = check_batch(dims, obs, uniforms)?;
    let (mut actions, mut logps) = (vec![0u32; b], vec![0f32; b]);
    let p = ActParams {
        n_obs: b as u32,
        greedy: greedy as u32,
        ..Default::default()
    };
    {
        let (a, l) = (
            crate::cpu::Shared::new(&mut actions),
            crate::cpu::Shared::new(&mut logps),
        );
        for i in 0..b {
            crate::cpu::act::main(dims, &p, params, i, obs, uniforms, &a, &l);
        }
    }
    Ok(Acted { actions, logps })
}

/// The observations in `obs`, one uniform each.
fn check_batch(dims: &ShaderDims, obs: &[f32], uniforms: &[f32]) -> anyhow::Result<usize> {
    let od = dims.obs_dim() as usize;
    if obs.len() % od != 0 {
        bail!("{} floats are not whole observations of {od}", obs.len());
    }
    let b = obs.len() / od;
    if uniforms.len() != b {
        bail!("{} uniforms for {b} observations", uniforms.len());
    }
    Ok(b)
}
