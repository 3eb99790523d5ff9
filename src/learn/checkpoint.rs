//! Checkpoints as safetensors files. The network tensors are named and shaped
//! as PyTorch's `nn.Sequential(Linear, ReLU, Linear, ReLU, Linear)` for the
//! actor and the critic (`actor.0.weight` [out, in], `actor.0.bias`, ...), so
//! PyTorch loads them directly; beside them sit what an exact resume needs:
//! Adam's moments (`optim.exp_avg.<tensor>`, `optim.exp_avg_sq.<tensor>`),
//! every env's state and maps (`env.state`, `env.maps`), and in the metadata
//! the resolved config, the update index, Adam's step and the episode
//! statistics carried between updates.

use crate::config::{value_name, Checked, Config};
use crate::engine::layout::EnvState;
use crate::engine::shaders::ShaderDims;
use crate::error::{Classify, Context};
use crate::learn::adam::Adam;
use crate::learn::model::tensors;
use crate::{bail, Error, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::Path;

/// The `format` metadata value; other values are foreign files.
pub const FORMAT: &str = "gridnav-checkpoint-1";

/// Everything a run needs to continue exactly where it stopped.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    /// The resolved config of the run.
    pub config: Checked,
    /// Updates done.
    pub update: u32,
    /// Env steps done, all envs together.
    pub env_steps: u64,
    /// Episodes finished so far, all envs together.
    pub episodes: u64,
    /// The last mean return, targets and collisions per episode (repeated while no episode ends).
    pub last_episode_stats: [Option<f64>; 3],
    /// The agent's parameters (layout of [`crate::learn::model::tensors`]).
    pub params: Vec<f32>,
    /// Adam's moments and step.
    pub adam: Adam,
    /// `[N]` env states.
    pub env_state: Vec<EnvState>,
    /// `[N][2][map_words]` free and reachable cells.
    pub maps: Vec<u32>,
    /// `[file_maps][map_words]` the map file's maps the run trained on (empty unless env.map = "file").
    pub bank: Vec<u32>,
    /// The engine that wrote it, as [`crate::engine::recording::Engine::results_id`]
    /// (bit-identical resumes need the same one).
    pub engine: String,
    /// Why this agent of a population stopped learning, when it did (its
    /// parameters are the last finite ones; a resume keeps it stopped).
    pub stopped: Option<String>,
}

impl Checkpoint {
    /// The safetensors bytes of this checkpoint.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let dims = self.config.shader_dims();
        let f32s = |v: &[f32]| bytemuck::cast_slice::<f32, u8>(v).to_vec();
        let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        for t in tensors(&dims) {
            let range = t.offset..t.offset + t.len();
            owned.push((
                t.name.clone(),
                Dtype::F32,
                t.shape.clone(),
                f32s(&self.params[range.clone()]),
            ));
            owned.push((
                format!("optim.exp_avg.{}", t.name),
                Dtype::F32,
                t.shape.clone(),
                f32s(&self.adam.m[range.clone()]),
            ));
            owned.push((
                format!("optim.exp_avg_sq.{}", t.name),
                Dtype::F32,
                t.shape.clone(),
                f32s(&self.adam.v[range]),
            ));
        }
        let n = self.env_state.len();
        owned.push((
            "env.state".into(),
            Dtype::U8,
            vec![n, std::mem::size_of::<EnvState>()],
            bytemuck::cast_slice(&self.env_state).to_vec(),
        ));
        owned.push((
            "env.maps".into(),
            Dtype::U32,
            vec![n, 2, dims.map_words() as usize],
            bytemuck::cast_slice(&self.maps).to_vec(),
        ));
        if !self.bank.is_empty() {
            let mw = dims.map_words() as usize;
            owned.push((
                "env.map_bank".into(),
                Dtype::U32,
                vec![self.bank.len() / mw, mw],
                bytemuck::cast_slice(&self.bank).to_vec(),
            ));
        }
        let views = owned
            .iter()
            .map(|(name, dtype, shape, data)| {
                Ok((name.clone(), TensorView::new(*dtype, shape.clone(), data)?))
            })
            .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
            .or_failed("writing the checkpoint's tensors")?;
        let meta: HashMap<String, String> = [
            ("format", FORMAT.to_string()),
            ("gridnav_version", env!("CARGO_PKG_VERSION").to_string()),
            ("config", self.config.to_toml()),
            ("update", self.update.to_string()),
            ("env_steps", self.env_steps.to_string()),
            ("episodes", self.episodes.to_string()),
            ("adam_step", self.adam.step.to_string()),
            (
                "last_episode_stats",
                serde_json::to_string(&self.last_episode_stats)
                    .or_failed("writing the checkpoint's episode statistics")?,
            ),
            ("engine", self.engine.clone()),
        ]
        .into_iter()
        .chain(self.stopped.clone().map(|why| ("stopped", why)))
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        safetensors::serialize(views, Some(meta)).or_failed("writing the checkpoint")
    }

    /// Reads a checkpoint; every problem is one line naming the file.
    pub fn load(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path)
            .or_checkpoint(format_args!("cannot read checkpoint {}", path.display()))?;
        Self::from_bytes(&bytes).with_context(|| format!("checkpoint {}", path.display()))
    }

    /// Reads a checkpoint's bytes; every problem is an [`Error::Checkpoint`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| {
            Error::checkpoint(format!(
                "not a readable safetensors file ({e}); truncated or not a checkpoint?"
            ))
        })?;
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| Error::checkpoint(e.to_string()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let get = |k: &str| {
            meta.get(k).map(String::as_str).or_checkpoint(format_args!(
                "metadata has no '{k}': not a gridnav checkpoint"
            ))
        };
        let format = get("format")?;
        if format != FORMAT {
            bail!(Checkpoint, "format '{format}' is not {FORMAT}");
        }
        // A config the checkpoint holds is the file's problem, not the caller's input.
        let config = Config::from_saved_toml(get("config")?)
            .context("its config")
            .map_err(|e| e.into_kind(Error::Checkpoint))?;
        let num = |k: &str| -> Result<u64> {
            get(k)?
                .parse::<u64>()
                .or_checkpoint(format_args!("metadata '{k}' is not a number"))
        };
        let dims = config.shader_dims();
        let p = dims.agent_params() as usize;
        let [params, m, v] = network(&st, &dims)?;
        let n = config.train.num_envs as usize;
        let state = tensor(
            &st,
            "env.state",
            Dtype::U8,
            &[n, std::mem::size_of::<EnvState>()],
        )?;
        let maps = tensor(
            &st,
            "env.maps",
            Dtype::U32,
            &[n, 2, dims.map_words() as usize],
        )?;
        let bank = map_bank(&st, &config, &dims)?;
        let mut adam = Adam::new(
            p,
            config.train.adam_beta1,
            config.train.adam_beta2,
            config.train.adam_eps,
        );
        adam.m = m;
        adam.v = v;
        adam.step = num("adam_step")?;
        let last_episode_stats = serde_json::from_str(get("last_episode_stats")?)
            .or_checkpoint("metadata 'last_episode_stats'")?;
        Ok(Checkpoint {
            update: num("update")? as u32,
            env_steps: num("env_steps")?,
            episodes: num("episodes")?,
            last_episode_stats,
            params,
            adam,
            env_state: bytemuck::pod_collect_to_vec(state),
            maps: bytemuck::pod_collect_to_vec(maps),
            bank,
            engine: get("engine")?.to_string(),
            stopped: meta.get("stopped").cloned(),
            config,
        })
    }

    /// Writes the checkpoint atomically: the old file stays whole if this fails.
    pub fn save(&self, path: &Path) -> Result<()> {
        crate::out::atomic::write_bytes(path, &self.to_bytes()?)
    }

    /// Fails unless the checkpoint's network is the one `cfg` describes.
    pub fn check_network(&self, cfg: &Checked) -> Result<()> {
        let (a, b) = (self.config.shader_dims(), cfg.shader_dims());
        if (a.obs_dim(), a.h1, a.h2, a.n_actions) != (b.obs_dim(), b.h1, b.h2, b.n_actions) {
            bail!(
                Input,
                "its network (obs {}, hidden [{}, {}], {} actions) does not match the config's (obs {}, hidden [{}, {}], {} actions): keep agent.hidden, env.rays and env.target_shown as trained",
                a.obs_dim(), a.h1, a.h2, a.n_actions, b.obs_dim(), b.h1, b.h2, b.n_actions
            );
        }
        // The same size can mean other features (one ray more and the target
        // always shown): the network would read the flag as a ray.
        if (a.rays, a.target_flag()) != (b.rays, b.target_flag()) {
            let shown = |c: &Checked| value_name(&c.env.target_shown);
            bail!(
                Input,
                "its observation ({} rays, env.target_shown = {}) does not match the config's ({} rays, env.target_shown = {}): keep env.rays as trained, and env.target_shown \"always\" or a number of steps as trained",
                a.rays,
                shown(&self.config),
                b.rays,
                shown(cfg)
            );
        }
        Ok(())
    }
}

fn tensor<'a>(st: &SafeTensors<'a>, name: &str, dtype: Dtype, shape: &[usize]) -> Result<&'a [u8]> {
    let t = st
        .tensor(name)
        .ok()
        .or_checkpoint(format_args!("tensor '{name}' is missing"))?;
    if t.dtype() != dtype || t.shape() != shape {
        bail!(
            Checkpoint,
            "tensor '{name}' is {:?} {:?}, expected {:?} {:?}: the checkpoint does not match its config",
            t.dtype(),
            t.shape(),
            dtype,
            shape
        );
    }
    Ok(t.data())
}

/// The parameters and Adam's two moments, each `[agent_params]`; finite
/// parameters only.
fn network(st: &SafeTensors, dims: &ShaderDims) -> Result<[Vec<f32>; 3]> {
    let p = dims.agent_params() as usize;
    let (mut params, mut m, mut v) = (vec![0.0; p], vec![0.0; p], vec![0.0; p]);
    for t in tensors(dims) {
        let range = t.offset..t.offset + t.len();
        for (name, dst) in [
            (t.name.clone(), &mut params),
            (format!("optim.exp_avg.{}", t.name), &mut m),
            (format!("optim.exp_avg_sq.{}", t.name), &mut v),
        ] {
            let data = tensor(st, &name, Dtype::F32, &t.shape)?;
            dst[range.clone()].copy_from_slice(&bytemuck::pod_collect_to_vec::<u8, f32>(data));
        }
    }
    for t in tensors(dims) {
        if let Some(i) = params[t.offset..t.offset + t.len()]
            .iter()
            .position(|p| !p.is_finite())
        {
            bail!(
                Checkpoint,
                "tensor '{}' holds a non-finite value at index {i}: the run had diverged",
                t.name
            );
        }
    }
    Ok([params, m, v])
}

/// The map file's maps a file-map run's checkpoint carries (none for other maps).
fn map_bank(st: &SafeTensors, config: &Config, dims: &ShaderDims) -> Result<Vec<u32>> {
    let bank = match st.tensor("env.map_bank") {
        Ok(t)
            if t.dtype() == Dtype::U32
                && t.shape().len() == 2
                && t.shape()[1] == dims.map_words() as usize =>
        {
            bytemuck::pod_collect_to_vec(t.data())
        }
        Ok(_) => bail!(
            Checkpoint,
            "tensor 'env.map_bank' does not hold maps of this config's size"
        ),
        Err(_) if config.env.map == crate::config::MapKind::File => {
            bail!(
                Checkpoint,
                "tensor 'env.map_bank' is missing: a map-file run's checkpoint carries its maps"
            )
        }
        Err(_) => Vec::new(),
    };
    Ok(bank)
}
