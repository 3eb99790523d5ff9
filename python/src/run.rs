//! `gridnav._core.Run` and `load_checkpoint`: the library's run and its
//! checkpoints for Python (`Policy` is in `policy.rs`).

use crate::{resolve_config, value_error};
use gridnav::backend;
use gridnav::gpu::adapter::{AdapterRequest, BackendChoice};
use gridnav::run::{Plan, Run, Trained};
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::{PyStopIteration, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

pub(crate) fn backend_choice(backend: &str) -> anyhow::Result<BackendChoice> {
    Ok(match backend.to_ascii_lowercase().as_str() {
        "auto" => BackendChoice::Auto,
        "vulkan" => BackendChoice::Vulkan,
        "metal" => BackendChoice::Metal,
        "dx12" => BackendChoice::Dx12,
        "gl" => BackendChoice::Gl,
        "cpu" => BackendChoice::Cpu,
        other => anyhow::bail!(
            "unknown backend '{other}': use one of auto, vulkan, metal, dx12, gl, cpu"
        ),
    })
}

/// Lets a value that is not `Send` cross `py.detach`, whose closure runs on
/// this same thread: the Python objects that hold these values are
/// `unsendable`, so no other thread ever reaches them.
struct SameThread<T>(T);
// SAFETY: see the type's doc: the value never leaves the thread that made it.
unsafe impl<T> Send for SameThread<T> {}

/// A training run (see `gridnav::run::Run`); the Python `gridnav.Run` wraps it.
#[pyclass(module = "gridnav._core", name = "Run", unsendable)]
pub struct PyRun {
    run: Option<Run>,
    summary: Option<String>,
    dir: PathBuf,
}

fn start(plan: Plan, backend: &str, adapter: Option<String>) -> anyhow::Result<Run> {
    let req = AdapterRequest {
        backend: backend_choice(backend)?,
        name: adapter,
    };
    let opened = backend::open(&req)?;
    Ok(Run::start(plan, opened)?)
}

impl PyRun {
    /// Starts `plan` on the engine `backend` and `adapter` name, with the GIL released.
    fn started(
        py: Python<'_>,
        plan: Plan,
        backend: &str,
        adapter: Option<String>,
    ) -> PyResult<Self> {
        let backend = backend.to_string();
        let run = py
            .detach(|| SameThread(start(plan, &backend, adapter)))
            .0
            .map_err(value_error)?;
        Ok(PyRun {
            dir: run.dir().to_path_buf(),
            run: Some(run),
            summary: None,
        })
    }
}

#[pymethods]
impl PyRun {
    /// A new run: the default config, then `preset`, the TOML file `config`,
    /// then `set` (`{"section.key": value}`), into the directory `out`.
    #[new]
    #[pyo3(signature = (preset=None, config=None, set=None, out=None, backend="auto", adapter=None))]
    fn new(
        py: Python<'_>,
        preset: Option<&str>,
        config: Option<&str>,
        set: Option<&Bound<'_, PyDict>>,
        out: Option<PathBuf>,
        backend: &str,
        adapter: Option<String>,
    ) -> PyResult<Self> {
        let cfg = resolve_config(preset, config, None, set)?;
        // Named as `gridnav train` names it: the config file's stem, else the preset.
        let name = match (config, preset) {
            (Some(p), _) => std::path::Path::new(p)
                .file_stem()
                .map_or("custom".into(), |s| s.to_string_lossy().into_owned()),
            (None, Some(p)) => p.to_string(),
            (None, None) => "default".into(),
        };
        let plan = Plan::new(cfg, &name, out).map_err(|e| value_error(e.into()))?;
        PyRun::started(py, plan, backend, adapter)
    }

    /// Goes on from a run directory (its newest checkpoint) or a checkpoint
    /// file, as `gridnav train --resume`; `updates` sets a new total.
    #[staticmethod]
    #[pyo3(signature = (path, out=None, updates=None, backend="auto", adapter=None))]
    fn resume(
        py: Python<'_>,
        path: PathBuf,
        out: Option<PathBuf>,
        updates: Option<u32>,
        backend: &str,
        adapter: Option<String>,
    ) -> PyResult<Self> {
        let plan = Plan::resume(&path, out, updates).map_err(|e| value_error(e.into()))?;
        PyRun::started(py, plan, backend, adapter)
    }

    /// The run directory.
    #[getter]
    fn dir(&self) -> PathBuf {
        self.dir.clone()
    }

    /// The first line `gridnav train` prints.
    #[getter]
    fn start_line(&self) -> PyResult<String> {
        Ok(self.running()?.start_line())
    }

    /// The resolved config, as JSON.
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        serde_json::to_string(self.running()?.config()).map_err(|e| value_error(e.into()))
    }

    /// Runs one update and returns its metrics as JSON; StopIteration once
    /// every update ran (the run is then finished and its summary written).
    fn step_json(&mut self, py: Python<'_>) -> PyResult<String> {
        if self.running()?.is_finished() {
            self.finish(py)?;
            return Err(PyStopIteration::new_err(()));
        }
        let run = SameThread(self.run.as_mut().expect("running"));
        let report = py
            .detach(|| {
                let run = run;
                SameThread(run.0.step())
            })
            .0
            .map_err(|e| value_error(e.into()))?;
        serde_json::to_string(&report.metrics).map_err(|e| value_error(e.into()))
    }

    /// The newest checkpoint's path, None before the first.
    fn checkpoint(&self) -> PyResult<Option<String>> {
        Ok(self.running()?.checkpoint_name())
    }

    /// Ends the run (checkpointing an unsaved last update) and returns
    /// `summary.json`'s text; a run that ended already gives its summary again.
    fn finish(&mut self, py: Python<'_>) -> PyResult<String> {
        if let Some(run) = self.run.take() {
            let run = SameThread(run);
            let s = py
                .detach(|| {
                    let run = run;
                    SameThread(run.0.finish())
                })
                .0
                .map_err(|e| value_error(e.into()))?;
            self.summary = Some(serde_json::to_string(&s).map_err(|e| value_error(e.into()))?);
        }
        Ok(self.summary.clone().unwrap_or_default())
    }

    /// The summary's JSON once the run ended.
    fn summary_json(&self) -> PyResult<String> {
        self.summary.clone().ok_or_else(|| {
            PyValueError::new_err("the run is still going: iterate it to the end or call finish()")
        })
    }
}

impl PyRun {
    fn running(&self) -> PyResult<&Run> {
        self.run
            .as_ref()
            .ok_or_else(|| PyValueError::new_err("the run has finished"))
    }
}

/// A checkpoint (file, or a run directory's newest): (tensors by name as
/// float32 arrays in PyTorch's shapes, the config as JSON, metadata dict).
#[pyfunction]
pub fn load_checkpoint<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let t = Trained::load(&path, None, &[]).map_err(value_error)?;
    let ck = &t.checkpoint;
    let mut d = ck.config.shader_dims();
    d.agents = 1;
    let tensors = PyDict::new(py);
    for tensor in gridnav::model::tensors(&d) {
        let values = ck.params[tensor.offset..tensor.offset + tensor.len()].to_vec();
        tensors.set_item(
            &tensor.name,
            values.into_pyarray(py).reshape(tensor.shape.clone())?,
        )?;
    }
    let meta = PyDict::new(py);
    meta.set_item("path", t.path.display().to_string())?;
    meta.set_item("update", ck.update)?;
    meta.set_item("env_steps", ck.env_steps)?;
    meta.set_item("episodes", ck.episodes)?;
    meta.set_item("engine", &ck.engine)?;
    let config = serde_json::to_string(&ck.config).map_err(|e| value_error(e.into()))?;
    Ok((tensors, config, meta).into_pyobject(py)?.into_any())
}
