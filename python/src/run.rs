//! `gridnav._core.Run` and `load_checkpoint`: the library's run and its
//! checkpoints for Python (`Policy` is in `policy.rs`).

use crate::errors::{py_anyhow, py_err, run_error};
use crate::{config_error, resolve_config};
use gridnav::device::{self, AdapterRequest};
use gridnav::run::{Plan, Run, Trained};
use gridnav::Error;
use numpy::{IntoPyArray, PyArrayMethods};
use pyo3::exceptions::PyStopIteration;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;

/// A training run (see `gridnav::run::Run`); the Python `gridnav.Run` wraps it.
#[pyclass(module = "gridnav._core", name = "Run")]
pub struct PyRun {
    /// Behind a lock only so that the class is `Sync`: every method that
    /// reaches the run takes `&mut self`.
    run: std::sync::Mutex<Option<Run>>,
    /// What stays readable once the run has ended.
    ended: Option<Ended>,
    dir: PathBuf,
}

/// A finished run's summary, newest checkpoint, config and first line.
struct Ended {
    summary: String,
    checkpoint: Option<String>,
    config_json: String,
    start_line: String,
}

/// An error of starting or stepping a run: its input is the caller's config.
fn input_error(e: Error) -> PyErr {
    py_err(run_error(e, Error::Input))
}

impl PyRun {
    /// Starts `plan` on the engine `req` asks for, with the GIL released.
    fn started(py: Python<'_>, plan: Plan, req: AdapterRequest) -> PyResult<Self> {
        let opened = py.detach(|| device::open(&req)).map_err(py_err)?;
        let run = py
            .detach(|| Run::start(plan, opened))
            .map_err(input_error)?;
        Ok(PyRun {
            dir: run.dir().to_path_buf(),
            run: std::sync::Mutex::new(Some(run)),
            ended: None,
        })
    }

    /// The run, while it goes on.
    fn running(&mut self) -> PyResult<&mut Run> {
        self.run
            .get_mut()
            .unwrap_or_else(|p| p.into_inner())
            .as_mut()
            .ok_or_else(|| config_error("the run has finished"))
    }
}

#[pymethods]
impl PyRun {
    /// A new run: the default config, then `preset`, the TOML file `config`,
    /// then `set` (`{"section.key": value}`), into the directory `out`.
    #[new]
    #[pyo3(signature = (preset=None, config=None, set=None, out=None, backend="auto", adapter=None, adapter_index=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        preset: Option<&str>,
        config: Option<&str>,
        set: Option<&Bound<'_, PyDict>>,
        out: Option<PathBuf>,
        backend: &str,
        adapter: Option<String>,
        adapter_index: Option<usize>,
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
        let req = AdapterRequest::new(backend, adapter, adapter_index).map_err(py_err)?;
        let plan = Plan::new(cfg, &name, out).map_err(input_error)?;
        PyRun::started(py, plan, req)
    }

    /// Goes on from a run directory (its newest checkpoint) or a checkpoint
    /// file, as `gridnav train --resume`; `updates` sets a new total, `set`
    /// new values of the keys in `RESUME_CHANGEABLE`.
    #[staticmethod]
    #[pyo3(signature = (path, out=None, updates=None, backend="auto", adapter=None, set=None, adapter_index=None))]
    #[allow(clippy::too_many_arguments)]
    fn resume(
        py: Python<'_>,
        path: PathBuf,
        out: Option<PathBuf>,
        updates: Option<u32>,
        backend: &str,
        adapter: Option<String>,
        set: Option<&Bound<'_, PyDict>>,
        adapter_index: Option<usize>,
    ) -> PyResult<Self> {
        let req = AdapterRequest::new(backend, adapter, adapter_index).map_err(py_err)?;
        // What a resume cannot start from is its checkpoint (or run directory).
        let mut plan = Plan::resume(&path, out, updates)
            .map_err(|e| py_err(run_error(e, Error::Checkpoint)))?;
        if let Some(set) = set {
            plan = plan
                .with_changes(&crate::set_overrides(set)?)
                .map_err(input_error)?;
        }
        PyRun::started(py, plan, req)
    }

    /// The config `preset`, the TOML file `config` and `set` resolve to, as
    /// JSON (what `Run(preset, config, set)` would run), without starting anything.
    #[staticmethod]
    #[pyo3(signature = (preset=None, config=None, set=None))]
    fn resolve_config_json(
        preset: Option<&str>,
        config: Option<&str>,
        set: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<String> {
        let cfg = resolve_config(preset, config, None, set)?;
        serde_json::to_string(&cfg).map_err(|e| py_err(Error::failed(e)))
    }

    /// The keys `resume(set=...)` may change (`gridnav::run::RESUME_CHANGEABLE`).
    #[classattr]
    #[allow(non_snake_case)]
    fn RESUME_CHANGEABLE() -> Vec<&'static str> {
        gridnav::run::RESUME_CHANGEABLE.to_vec()
    }

    /// The run directory.
    #[getter]
    fn dir(&self) -> PathBuf {
        self.dir.clone()
    }

    /// The first line `gridnav train` prints.
    #[getter]
    fn start_line(&mut self) -> PyResult<String> {
        match &self.ended {
            Some(e) => Ok(e.start_line.clone()),
            None => Ok(self.running()?.start_line()),
        }
    }

    /// The resolved config, as JSON.
    #[getter]
    fn config_json(&mut self) -> PyResult<String> {
        match &self.ended {
            Some(e) => Ok(e.config_json.clone()),
            None => config_json(self.running()?),
        }
    }

    /// Runs one update and returns its metrics as JSON; StopIteration once
    /// every update ran (the run is then finished and its summary written).
    fn step_json(&mut self, py: Python<'_>) -> PyResult<String> {
        if self.running()?.is_finished() {
            self.finish(py)?;
            return Err(PyStopIteration::new_err(()));
        }
        let run = self.running()?;
        let report = py.detach(|| run.step()).map_err(input_error)?;
        serde_json::to_string(&report.metrics).map_err(|e| py_err(Error::failed(e)))
    }

    /// Writes a checkpoint of the run now (`Run::checkpoint_now`) and
    /// returns its path (a population: a glob over its agents' files).
    fn checkpoint(&mut self, py: Python<'_>) -> PyResult<String> {
        let run = self.running()?;
        py.detach(|| run.checkpoint_now()).map_err(input_error)
    }

    /// The newest checkpoint's path, None before the first.
    fn last_checkpoint(&mut self) -> PyResult<Option<String>> {
        match &self.ended {
            Some(e) => Ok(e.checkpoint.clone()),
            None => Ok(self.running()?.checkpoint_name()),
        }
    }

    /// Ends the run (checkpointing an unsaved last update) and returns
    /// `summary.json`'s text; a run that ended already gives its summary again.
    fn finish(&mut self, py: Python<'_>) -> PyResult<String> {
        let taken = self.run.get_mut().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(run) = taken {
            let config_json = config_json(&run)?;
            let start_line = run.start_line();
            let s = py.detach(|| run.finish()).map_err(input_error)?;
            self.ended = Some(Ended {
                summary: serde_json::to_string(&s).map_err(|e| py_err(Error::failed(e)))?,
                checkpoint: s.checkpoint,
                config_json,
                start_line,
            });
        }
        Ok(self
            .ended
            .as_ref()
            .map(|e| e.summary.clone())
            .unwrap_or_default())
    }

    /// The summary's JSON once the run ended.
    fn summary_json(&self) -> PyResult<String> {
        self.ended
            .as_ref()
            .map(|e| e.summary.clone())
            .ok_or_else(|| {
                config_error("the run is still going: iterate it to the end or call finish()")
            })
    }
}

/// The run's resolved config as JSON.
fn config_json(run: &Run) -> PyResult<String> {
    serde_json::to_string(run.config()).map_err(|e| py_err(Error::failed(e)))
}

/// A checkpoint (file, or a run directory's newest): (tensors by name as
/// float32 arrays in PyTorch's shapes, the config as JSON, metadata dict).
#[pyfunction]
pub fn load_checkpoint<'py>(py: Python<'py>, path: PathBuf) -> PyResult<Bound<'py, PyAny>> {
    let t = Trained::load(&path, None, &[]).map_err(py_anyhow(Error::Checkpoint))?;
    let ck = &t.checkpoint;
    let mut d = ck.config.shader_dims();
    d.agents = 1;
    let tensors = PyDict::new(py);
    for tensor in gridnav::learn::model::tensors(&d) {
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
    let config = serde_json::to_string(&ck.config).map_err(|e| py_err(Error::failed(e)))?;
    Ok((tensors, config, meta).into_pyobject(py)?.into_any())
}
