//! `gridnav._core`: the engine side of the Python package. The Python code
//! in `python/gridnav/` (Gymnasium and SB3 semantics, argument checks) sits
//! on these classes; every engine call releases the GIL, and results come
//! back as numpy arrays that own the Rust vectors (no copy).

use errors::{py_anyhow, py_err};
use gridnav::config::{Checked, Config};
use gridnav::cpu::engine::CpuEngine;
use gridnav::device::{self, AdapterRequest};
use gridnav::engine::recording::Engine;
use gridnav::env::vec_env::VecEnv;
use gridnav::Error;
use numpy::{IntoPyArray, PyArray1, PyArrayMethods, PyReadonlyArray1};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyString};
use std::sync::Mutex;

mod errors;
mod policy;
mod run;

/// A `ConfigError` (the caller's input) with `msg`.
pub(crate) fn config_error(msg: impl std::fmt::Display) -> PyErr {
    py_err(Error::input(msg))
}

/// A Python value as a TOML value for `section.key=value`.
fn toml_value(key: &str, v: &Bound<'_, PyAny>) -> PyResult<String> {
    if v.is_instance_of::<PyBool>() {
        return Ok(v.extract::<bool>()?.to_string());
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(v.extract::<i64>()?.to_string());
    }
    if v.is_instance_of::<PyFloat>() {
        let f = v.extract::<f64>()?;
        return Ok(toml::Value::Float(f).to_string());
    }
    if v.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(v.extract::<String>()?).to_string());
    }
    if let Ok(list) = v.extract::<Vec<i64>>() {
        return Ok(
            toml::Value::Array(list.into_iter().map(toml::Value::Integer).collect()).to_string(),
        );
    }
    Err(pyo3::exceptions::PyTypeError::new_err(format!(
        "config key '{key}': a {} is not a config value (use a bool, int, float, str or list of ints)",
        v.get_type().name()?
    )))
}

/// A `set={"section.key": value}` dict as `--set` overrides, in its order.
pub(crate) fn set_overrides(set: &Bound<'_, PyDict>) -> PyResult<Vec<String>> {
    set.iter()
        .map(|(k, v)| {
            let key: String = k.extract()?;
            Ok(format!("{key}={}", toml_value(&key, &v)?))
        })
        .collect()
}

/// The config a constructor names: the default, then `preset`, then the
/// TOML file `config`, then each section dict (`{"env": {...}}`), then `set`.
pub(crate) fn resolve_config(
    preset: Option<&str>,
    config: Option<&str>,
    sections: Option<&Bound<'_, PyDict>>,
    set: Option<&Bound<'_, PyDict>>,
) -> PyResult<Checked> {
    let text = match config {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .map_err(|e| config_error(format!("cannot read the config file {path}: {e}")))?,
        ),
        None => None,
    };
    let mut sets = Vec::new();
    if let Some(sections) = sections {
        for (section, keys) in sections.iter() {
            let section: String = section.extract()?;
            let keys = keys.cast::<PyDict>().map_err(|_| {
                pyo3::exceptions::PyTypeError::new_err(format!(
                    "config section '{section}' must be a dict of keys"
                ))
            })?;
            for (k, v) in keys.iter() {
                let key = format!("{section}.{}", k.extract::<String>()?);
                sets.push(format!("{key}={}", toml_value(&key, &v)?));
            }
        }
    }
    if let Some(set) = set {
        sets.extend(set_overrides(set)?);
    }
    Config::resolve(preset, text.as_deref(), &sets).map_err(py_err)
}

/// The engine `backend`, `adapter` (a name) and `adapter_index` (an index
/// of `gridnav.adapters()`) ask for, opened by `gridnav::device::open` as
/// the CLI's `--backend`, `--adapter` and `--adapter-index` open it.
pub(crate) fn open_engine(
    backend: &str,
    adapter: Option<String>,
    adapter_index: Option<usize>,
) -> gridnav::Result<Box<dyn Engine>> {
    let req = AdapterRequest::new(backend, adapter, adapter_index)?;
    Ok(device::open(&req)?.engine)
}

/// Every adapter, numbered as `adapter_index` takes them
/// (`gridnav::gpu::adapter::list`), each as `gridnav adapters --json` prints
/// it: a JSON array of `{"index", "name", "backend", "type", "pci_bus_id", "driver"}`.
#[pyfunction]
fn adapters_json(py: Python<'_>) -> String {
    py.detach(|| {
        let list: Vec<serde_json::Value> = gridnav::gpu::adapter::list()
            .iter()
            .map(|a| a.json())
            .collect();
        serde_json::Value::Array(list).to_string()
    })
}

/// The index of `gridnav.adapters()` that a process of local rank `rank`
/// takes (an MPI rank, a Ray trial's GPU id): the `rank`-th adapter of the
/// best kind, as `gridnav::gpu::adapter::index_for_local_rank` counts,
/// among those `backend` and `adapter` admit; None for the CPU backend.
#[pyfunction]
#[pyo3(signature = (rank, backend="auto", adapter=None))]
fn adapter_index_for_local_rank(
    py: Python<'_>,
    rank: usize,
    backend: &str,
    adapter: Option<String>,
) -> PyResult<Option<usize>> {
    let req = AdapterRequest::new(backend, adapter, None).map_err(py_err)?;
    py.detach(|| gridnav::gpu::adapter::index_for_local_rank(&req, rank))
        .map_err(py_err)
}

/// `num_envs` envs on an engine (see `gridnav::env::vec_env::VecEnv`).
#[pyclass(module = "gridnav._core", name = "VecEnv")]
struct PyVecEnv {
    inner: Mutex<Option<VecEnv>>,
    config_toml: String,
    num_envs: usize,
    obs_dim: usize,
    n_actions: u32,
    max_steps: u32,
    /// `env.target_shown` in steps; None when the target is always shown.
    target_shown: Option<u32>,
    describe: String,
}

impl PyVecEnv {
    fn with<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&mut VecEnv) -> gridnav::Result<T> + Send,
    ) -> PyResult<T> {
        py.detach(|| {
            let mut guard = self.inner.lock().map_err(|_| {
                py_err(Error::failed(
                    "the env is unusable: an earlier call panicked",
                ))
            })?;
            let env = guard
                .as_mut()
                .ok_or_else(|| config_error("the env is closed"))?;
            f(env).map_err(py_err)
        })
    }

    fn obs_array<'py>(&self, py: Python<'py>, obs: Vec<f32>) -> PyResult<Bound<'py, PyAny>> {
        Ok(obs
            .into_pyarray(py)
            .reshape([self.num_envs, self.obs_dim])?
            .into_any())
    }
}

#[pymethods]
impl PyVecEnv {
    #[new]
    #[pyo3(signature = (num_envs, preset=None, config=None, sections=None, set=None, backend="auto", adapter=None, adapter_index=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        num_envs: u32,
        preset: Option<&str>,
        config: Option<&str>,
        sections: Option<&Bound<'_, PyDict>>,
        set: Option<&Bound<'_, PyDict>>,
        backend: &str,
        adapter: Option<String>,
        adapter_index: Option<usize>,
    ) -> PyResult<Self> {
        let cfg = resolve_config(preset, config, sections, set)?;
        let backend = backend.to_string();
        let env = py
            .detach(move || {
                let engine = open_engine(&backend, adapter, adapter_index)?;
                VecEnv::new(&cfg, num_envs, engine).map(|e| (e, cfg))
            })
            .map_err(py_err)?;
        let (env, cfg) = env;
        Ok(PyVecEnv {
            config_toml: cfg.to_toml(),
            num_envs: env.num_envs(),
            obs_dim: env.obs_dim(),
            n_actions: env.n_actions(),
            max_steps: env.max_steps(),
            target_shown: Some(env.dims().target_shown).filter(|&k| k > 0),
            describe: env.describe(),
            inner: Mutex::new(Some(env)),
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.num_envs
    }
    #[getter]
    fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    #[getter]
    fn n_actions(&self) -> u32 {
        self.n_actions
    }
    #[getter]
    fn max_steps(&self) -> u32 {
        self.max_steps
    }
    /// Observations the target shows in after each draw (`env.target_shown`);
    /// None when every observation shows it.
    #[getter]
    fn target_shown(&self) -> Option<u32> {
        self.target_shown
    }
    /// The engine, in one line ("CPU backend (2 threads)", an adapter's name).
    #[getter]
    fn engine(&self) -> &str {
        &self.describe
    }
    /// The whole resolved config, as TOML.
    #[getter]
    fn config_toml(&self) -> &str {
        &self.config_toml
    }

    /// Starts every env's first episode from `seed`; the observations `[N, obs_dim]`.
    fn reset<'py>(&self, py: Python<'py>, seed: u32) -> PyResult<Bound<'py, PyAny>> {
        let obs = self.with(py, |e| e.reset(seed))?;
        self.obs_array(py, obs)
    }

    /// Starts every env from a seed of its own (uint32 `[N]`, see
    /// `VecEnv::reset_seeds`); the observations.
    fn reset_seeds<'py>(
        &self,
        py: Python<'py>,
        seeds: PyReadonlyArray1<'py, u32>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let seeds = seeds.as_slice()?;
        let obs = self.with(py, |e| e.reset_seeds(seeds))?;
        self.obs_array(py, obs)
    }

    /// Starts the next episode of the envs where `mask` (bool `[N]`) is set.
    fn reset_envs<'py>(
        &self,
        py: Python<'py>,
        mask: PyReadonlyArray1<'py, bool>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let mask = mask.as_slice()?;
        let obs = self.with(py, |e| e.reset_envs(mask))?;
        self.obs_array(py, obs)
    }

    /// One step with `actions` (uint32 `[N]`); then the envs in `reset_mask`
    /// start their next episode. Returns (obs, rewards, truncated, ended)
    /// where `ended` is (env, return, length, targets, collisions) arrays of
    /// the episodes that ended at this step.
    #[pyo3(signature = (actions, reset_mask=None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, u32>,
        reset_mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let actions = actions.as_slice()?;
        let mask = match &reset_mask {
            Some(m) => Some(m.as_slice()?),
            None => None,
        };
        let out = self.with(py, |e| e.step(actions, mask))?;
        let eps = &out.episodes;
        let ended = (
            eps.iter()
                .map(|e| e.env as i64)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            eps.iter()
                .map(|e| e.ret)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            eps.iter()
                .map(|e| e.length as i64)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            eps.iter()
                .map(|e| e.targets as i64)
                .collect::<Vec<_>>()
                .into_pyarray(py),
            eps.iter()
                .map(|e| e.collisions as i64)
                .collect::<Vec<_>>()
                .into_pyarray(py),
        );
        let obs = self.obs_array(py, out.obs)?;
        let result = (
            obs,
            out.rewards.into_pyarray(py),
            PyArray1::from_vec(py, out.truncated),
            ended,
        );
        Ok(result.into_pyobject(py)?.into_any())
    }

    /// Each env in `envs` drawn by gridnav's renderer: a list of uint8
    /// `[H, W, 3]` frames (map, start, target and robot).
    fn render<'py>(
        &self,
        py: Python<'py>,
        envs: Vec<usize>,
        cell_px: u32,
    ) -> PyResult<Vec<Bound<'py, PyAny>>> {
        let frames = self.with(py, |e| {
            let d = *e.dims();
            let (w, h, rw) = (d.map_w, d.map_h, d.row_words() as usize);
            let mw = 2 * d.map_words() as usize;
            let mut frames = Vec::new();
            for &i in &envs {
                let s = e.states()?.get(i).copied();
                let (Some(s), Some(map)) = (s, e.maps().get(i * mw..(i + 1) * mw)) else {
                    return Err(Error::input(format!(
                        "env {i} of {} envs, or the envs have not been reset",
                        e.num_envs()
                    )));
                };
                let free = (0..h)
                    .flat_map(|y| (0..w).map(move |x| (x, y)))
                    .map(|(x, y)| (map[y as usize * rw + (x as usize >> 5)] >> (x & 31)) & 1 == 1)
                    .collect();
                let trace = gridnav::out::render::EpisodeTrace {
                    width: w,
                    height: h,
                    free,
                    path: vec![(s.x, s.y)],
                    targets: vec![(s.tx, s.ty)],
                    caption: format!(
                        "env {i}: step {}, return {:.1}, {} targets",
                        s.step, s.ret, s.targets
                    ),
                };
                frames.push(gridnav::out::render::render_rgb(&[trace], cell_px)?);
            }
            Ok(frames)
        })?;
        frames
            .into_iter()
            .map(|(w, h, rgb)| {
                Ok(rgb
                    .into_pyarray(py)
                    .reshape([h as usize, w as usize, 3])?
                    .into_any())
            })
            .collect()
    }

    /// Frees the engine and its buffers; later calls raise ConfigError (a ValueError).
    fn close(&self, py: Python<'_>) {
        py.detach(|| {
            if let Ok(mut g) = self.inner.lock() {
                g.take();
            }
        })
    }
}

/// The Rust path the vector env is held to: `kernels::env_reset` (moved to
/// step 0 of a counted episode) then `kernels::env_step` over `actions`
/// (uint32 `[T * N]`, step-major) on the CPU backend, for the config named
/// as `VecEnv`'s. Returns (obs `[T, N, obs_dim]`, rewards `[T, N]`).
#[pyfunction]
#[pyo3(signature = (num_envs, seed, actions, preset=None, sections=None))]
fn kernel_env_step<'py>(
    py: Python<'py>,
    num_envs: u32,
    seed: u32,
    actions: PyReadonlyArray1<'py, u32>,
    preset: Option<&str>,
    sections: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let cfg = resolve_config(preset, None, sections, None)?;
    let actions = actions.as_slice()?;
    let n = num_envs as usize;
    if n == 0 || actions.len() % n != 0 {
        return Err(config_error(format!(
            "{} actions are not whole steps of {n} envs",
            actions.len()
        )));
    }
    let t = actions.len() / n;
    let (obs, rewards, od) = py
        .detach(|| {
            let mut d = cfg.shader_dims();
            d.agents = 1;
            let mut engine = CpuEngine::new();
            let mut p = cfg.env_params(num_envs, num_envs);
            p.rollout_len = t as u32;
            let agent = gridnav::engine::layout::AgentParams {
                seed,
                ..cfg.agent_params()
            };
            let bank = gridnav::env::map_file::load(&cfg)?;
            p.file_maps = bank.len() as u32 / d.map_words();
            let mut envs =
                gridnav::engine::kernels::env_reset(&mut engine, &d, &p, &[agent], &bank)?;
            for s in &mut envs.states {
                s.step = 0;
                s.counted = 1;
            }
            let out =
                gridnav::engine::kernels::env_step(&mut engine, &d, &p, &[agent], &envs, actions)?;
            let rewards: Vec<f32> = out.transitions.iter().map(|tr| tr.reward).collect();
            anyhow::Ok((out.obs, rewards, d.obs_dim() as usize))
        })
        .map_err(py_anyhow(Error::Input))?;
    let obs = obs.into_pyarray(py).reshape([t, n, od])?;
    let rewards = rewards.into_pyarray(py).reshape([t, n])?;
    Ok((obs, rewards).into_pyobject(py)?.into_any())
}

/// The raw engine's env-only rate, as `gridnav bench` measures it: T steps
/// of N envs with random actions by `kernels::env_step`, timed by the
/// engine's profile of the `env_step` kernel (no transfers). Returns
/// (kernel steps per second, wall-clock steps per second of the whole call,
/// the engine's description), medians of `reps` after one warm-up.
#[pyfunction]
#[pyo3(signature = (num_envs, steps, reps, preset=None, sections=None, backend="auto", adapter=None, adapter_index=None))]
#[allow(clippy::too_many_arguments)]
fn raw_env_rate(
    py: Python<'_>,
    num_envs: u32,
    steps: u32,
    reps: u32,
    preset: Option<&str>,
    sections: Option<&Bound<'_, PyDict>>,
    backend: &str,
    adapter: Option<String>,
    adapter_index: Option<usize>,
) -> PyResult<(f64, f64, String)> {
    let cfg = resolve_config(preset, None, sections, None)?;
    let backend = backend.to_string();
    let mut engine = py
        .detach(|| open_engine(&backend, adapter, adapter_index))
        .map_err(py_err)?;
    py.detach(move || {
        let mut d = cfg.shader_dims();
        d.agents = 1;
        let mut p = cfg.env_params(num_envs, num_envs);
        p.rollout_len = steps;
        let bank = gridnav::env::map_file::load(&cfg)?;
        p.file_maps = bank.len() as u32 / d.map_words();
        let agents = [cfg.agent_params()];
        let mut rng = gridnav::learn::model::HostRng::new(7, 0xBE7C);
        let work = num_envs as usize * steps as usize;
        let actions: Vec<u32> = (0..work).map(|_| rng.below(d.n_actions)).collect();
        let envs = gridnav::engine::kernels::env_reset(&mut *engine, &d, &p, &agents, &bank)?;
        let (mut kernel, mut wall) = (Vec::new(), Vec::new());
        for rep in 0..=reps.max(1) {
            engine.set_profiling(true);
            let start = std::time::Instant::now();
            gridnav::engine::kernels::env_step(&mut *engine, &d, &p, &agents, &envs, &actions)?;
            let secs = start.elapsed().as_secs_f64();
            let prof = engine.take_profile();
            engine.set_profiling(false);
            if rep > 0 {
                kernel.push(work as f64 / prof.seconds(gridnav::engine::shaders::Kernel::EnvStep));
                wall.push(work as f64 / secs);
            }
        }
        let median = |mut v: Vec<f64>| {
            v.sort_by(|a, b| a.total_cmp(b));
            v[v.len() / 2]
        };
        anyhow::Ok((median(kernel), median(wall), engine.describe()))
    })
    .map_err(py_anyhow(Error::Input))
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    errors::register(m)?;
    m.add_function(wrap_pyfunction!(adapters_json, m)?)?;
    m.add_function(wrap_pyfunction!(adapter_index_for_local_rank, m)?)?;
    m.add_class::<PyVecEnv>()?;
    m.add_function(wrap_pyfunction!(kernel_env_step, m)?)?;
    m.add_function(wrap_pyfunction!(raw_env_rate, m)?)?;
    m.add_class::<run::PyRun>()?;
    m.add_class::<policy::PyPolicy>()?;
    m.add_function(wrap_pyfunction!(run::load_checkpoint, m)?)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
