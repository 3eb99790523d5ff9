//! `gridnav._core.Run` and `load_checkpoint`: the library's run and its
//! checkpoints for Python (`Policy` is in `policy.rs`).

use crate::{resolve_config, value_error};
use gridnav::device;
use gridnav::gpu::adapter::{self, AdapterRequest, BackendChoice};
use gridnav::gpu::GpuEngine;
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

/// Where a run goes: the engine `backend` and `adapter` name ask for, as
/// the CLI's flags choose it, or the adapter at `index` of [`numbered`].
struct Place {
    backend: String,
    adapter: Option<String>,
    index: Option<usize>,
}

fn start(plan: Plan, place: &Place) -> anyhow::Result<Run> {
    let choice = backend_choice(&place.backend)?;
    let opened = match place.index {
        Some(i) => open_numbered(choice, i, place.adapter.as_deref())?,
        None => device::open(&AdapterRequest {
            backend: choice,
            name: place.adapter.clone(),
        })?,
    };
    Ok(Run::start(plan, opened)?)
}

/// A backend's adapters numbered as a cluster numbers its GPUs: hardware
/// adapters first, in PCI bus order where wgpu reports the bus (NVML's and
/// nvidia-smi's order, and CUDA's under `CUDA_DEVICE_ORDER=PCI_BUS_ID`),
/// else in the driver's order; software rasterizers after them. `auto` is
/// the backend of the best adapter, so one GPU is not counted once per API.
fn numbered(choice: BackendChoice) -> anyhow::Result<Vec<wgpu::Adapter>> {
    let all = adapter::enumerate(&adapter::instance(), wgpu::Backends::all());
    let backend = match choice {
        BackendChoice::Cpu => anyhow::bail!("the CPU backend has no adapters to number"),
        BackendChoice::Auto => match all.first() {
            Some(a) => a.get_info().backend,
            None => return Ok(Vec::new()),
        },
        BackendChoice::Vulkan => wgpu::Backend::Vulkan,
        BackendChoice::Metal => wgpu::Backend::Metal,
        BackendChoice::Dx12 => wgpu::Backend::Dx12,
        BackendChoice::Gl => wgpu::Backend::Gl,
    };
    let mut list: Vec<wgpu::Adapter> = all
        .into_iter()
        .filter(|a| a.get_info().backend == backend)
        .collect();
    list.sort_by_key(|a| {
        let i = a.get_info();
        let software = i.device_type == wgpu::DeviceType::Cpu;
        (
            software,
            i.device_pci_bus_id.is_empty(),
            i.device_pci_bus_id,
        )
    });
    Ok(list)
}

/// The engine of adapter `index` of [`numbered`]; `name`, when given, must match it.
fn open_numbered(
    choice: BackendChoice,
    index: usize,
    name: Option<&str>,
) -> anyhow::Result<device::Opened> {
    let list = numbered(choice)?;
    let Some(a) = list.get(index) else {
        let seen: Vec<String> = list.iter().map(|a| a.get_info().name).collect();
        anyhow::bail!(
            "adapter index {index} is out of range: backend {} has {} adapters ({})",
            format!("{choice:?}").to_lowercase(),
            list.len(),
            if seen.is_empty() {
                "none".into()
            } else {
                seen.join(", ")
            }
        );
    };
    let info = a.get_info();
    if let Some(name) = name.filter(|n| !info.name.to_lowercase().contains(&n.to_lowercase())) {
        anyhow::bail!(
            "adapter {index} is {}, which does not match '{name}'",
            info.name
        );
    }
    let (device, queue) = adapter::open_device(a)?;
    let label = format!("{} ({:?})", info.name, info.backend);
    Ok(device::Opened {
        engine: Box::new(GpuEngine::new(device, queue, label)),
        fallback_note: None,
        adapter: info.name.clone(),
        backend: format!("{:?}", info.backend),
    })
}

impl PyRun {
    /// Starts `plan` on the engine `backend` and `adapter` name, with the GIL released.
    fn started(py: Python<'_>, plan: Plan, place: Place) -> PyResult<Self> {
        let run = py
            .detach(|| SameThread(start(plan, &place)))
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
        let plan = Plan::new(cfg, &name, out).map_err(|e| value_error(e.into()))?;
        let place = Place {
            backend: backend.into(),
            adapter,
            index: adapter_index,
        };
        PyRun::started(py, plan, place)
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
        let mut plan = Plan::resume(&path, out, updates).map_err(|e| value_error(e.into()))?;
        if let Some(set) = set {
            plan = plan
                .with_changes(&crate::set_overrides(set)?)
                .map_err(|e| value_error(e.into()))?;
        }
        let place = Place {
            backend: backend.into(),
            adapter,
            index: adapter_index,
        };
        PyRun::started(py, plan, place)
    }

    /// The adapters `adapter_index` numbers for `backend`, in that order:
    /// `[{"index", "name", "backend", "device_type", "pci_bus_id"}]`.
    #[staticmethod]
    #[pyo3(signature = (backend="auto"))]
    fn adapters<'py>(py: Python<'py>, backend: &str) -> PyResult<Vec<Bound<'py, PyDict>>> {
        let choice = backend_choice(backend).map_err(value_error)?;
        let list = py
            .detach(|| SameThread(numbered(choice)))
            .0
            .map_err(value_error)?;
        list.iter()
            .enumerate()
            .map(|(i, a)| {
                let info = a.get_info();
                let d = PyDict::new(py);
                d.set_item("index", i)?;
                d.set_item("name", &info.name)?;
                d.set_item("backend", format!("{:?}", info.backend).to_lowercase())?;
                d.set_item("device_type", format!("{:?}", info.device_type))?;
                d.set_item("pci_bus_id", &info.device_pci_bus_id)?;
                Ok(d)
            })
            .collect()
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
        serde_json::to_string(&cfg).map_err(|e| value_error(e.into()))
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

    /// Writes a checkpoint of the run now (`Run::checkpoint_now`) and
    /// returns its path (a population: a glob over its agents' files).
    fn checkpoint(&mut self, py: Python<'_>) -> PyResult<String> {
        self.running()?;
        let run = SameThread(self.run.as_mut().expect("running"));
        py.detach(|| {
            let run = run;
            SameThread(run.0.checkpoint_now())
        })
        .0
        .map_err(|e| value_error(e.into()))
    }

    /// The newest checkpoint's path, None before the first.
    fn last_checkpoint(&self) -> PyResult<Option<String>> {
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
    let config = serde_json::to_string(&ck.config).map_err(|e| value_error(e.into()))?;
    Ok((tensors, config, meta).into_pyobject(py)?.into_any())
}
