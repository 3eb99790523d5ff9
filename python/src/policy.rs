//! `gridnav._core.Policy`: a checkpoint's actor acting on batches of
//! observations on an engine (`gridnav::learn::act`), with its sampling uniforms
//! drawn on the host so that every engine samples the same actions.

use crate::errors::{classify, py_anyhow, py_err};
use crate::{config_error, open_engine};
use gridnav::learn::act::{act_on_host, Actor};
use gridnav::learn::model::HostRng;
use gridnav::run::Trained;
use gridnav::Error;
use numpy::{IntoPyArray, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::prelude::*;
use std::path::PathBuf;
use std::sync::Mutex;

/// A trained actor from a checkpoint, acting on batches of observations.
#[pyclass(module = "gridnav._core", name = "Policy")]
pub struct PyPolicy {
    actor: Mutex<Actor>,
    params: Vec<f32>,
    rng: Mutex<HostRng>,
    path: String,
    engine: String,
}

impl PyPolicy {
    /// The observations as one contiguous slice, checked against the policy.
    fn batch<'a>(&self, obs: &'a PyReadonlyArray2<'_, f32>) -> PyResult<&'a [f32]> {
        let od = self.dims().obs_dim() as usize;
        if obs.shape()[1] != od {
            return Err(config_error(format!(
                "observations of {} features for a policy of {od}",
                obs.shape()[1]
            )));
        }
        obs.as_slice()
            .map_err(|_| config_error("observations must be a C-contiguous float32 array"))
    }

    fn dims(&self) -> gridnav::engine::shaders::ShaderDims {
        *self.actor.lock().unwrap_or_else(|p| p.into_inner()).dims()
    }

    /// One uniform per observation from the policy's stream, in batch order.
    fn uniforms(&self, b: usize) -> Vec<f32> {
        let mut rng = self.rng.lock().unwrap_or_else(|p| p.into_inner());
        (0..b).map(|_| rng.unit() as f32).collect()
    }
}

#[pymethods]
impl PyPolicy {
    #[new]
    #[pyo3(signature = (path, seed=0, backend="auto", adapter=None, adapter_index=None))]
    fn new(
        py: Python<'_>,
        path: PathBuf,
        seed: u64,
        backend: &str,
        adapter: Option<String>,
        adapter_index: Option<usize>,
    ) -> PyResult<Self> {
        let t = Trained::load(&path, None, &[]).map_err(py_anyhow(Error::Checkpoint))?;
        let mut dims = t.checkpoint.config.shader_dims();
        dims.agents = 1;
        let params = t.checkpoint.params.clone();
        let actor = py
            .detach(|| {
                let engine = open_engine(backend, adapter, adapter_index)?;
                Actor::new(dims, &params, engine).map_err(|e| classify(e, Error::Input))
            })
            .map_err(py_err)?;
        Ok(PyPolicy {
            engine: actor.describe(),
            actor: Mutex::new(actor),
            params,
            rng: Mutex::new(HostRng::new(seed, 0x5eed)),
            path: t.path.display().to_string(),
        })
    }

    #[getter]
    fn obs_dim(&self) -> u32 {
        self.dims().obs_dim()
    }
    #[getter]
    fn n_actions(&self) -> u32 {
        self.dims().n_actions
    }
    #[getter]
    fn path(&self) -> &str {
        &self.path
    }
    /// The engine it acts on, in one line.
    #[getter]
    fn engine(&self) -> &str {
        &self.engine
    }

    /// (actions uint32 `[B]`, their log-probabilities float32 `[B]`) for
    /// observations (float32 `[B, obs_dim]`) by the `act` kernel on the
    /// engine: the most likely under `greedy`, else sampled.
    fn act<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        greedy: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let obs = self.batch(&obs)?;
        let uniforms = self.uniforms(obs.len() / self.dims().obs_dim() as usize);
        let out = py
            .detach(|| {
                let mut actor = self.actor.lock().map_err(|_| {
                    anyhow::anyhow!("the policy is unusable: an earlier call panicked")
                })?;
                actor.act(obs, &uniforms, greedy)
            })
            .map_err(py_anyhow(Error::Input))?;
        let result = (out.actions.into_pyarray(py), out.logps.into_pyarray(py));
        Ok(result.into_pyobject(py)?.into_any())
    }

    /// `act` by the kernel's CPU twin on the host (no engine), drawing from
    /// the same stream: the reference the engine path is tested against.
    fn act_on_host<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        greedy: bool,
    ) -> PyResult<Bound<'py, PyAny>> {
        let obs = self.batch(&obs)?;
        let d = self.dims();
        let uniforms = self.uniforms(obs.len() / d.obs_dim() as usize);
        let out = py
            .detach(|| act_on_host(&d, &self.params, obs, &uniforms, greedy))
            .map_err(py_anyhow(Error::Input))?;
        let result = (out.actions.into_pyarray(py), out.logps.into_pyarray(py));
        Ok(result.into_pyobject(py)?.into_any())
    }
}
