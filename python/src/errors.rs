//! gridnav's exception classes and the mapping of `gridnav::Error`'s
//! classes onto them: `GridNavError` (the base, and `Failed`),
//! `ConfigError` (`Input`, also a `ValueError`), `CheckpointError`
//! (`Checkpoint`, also a `ValueError`), `DeviceError` (`Device`, also a
//! `RuntimeError`) and `Interrupted` (`Interrupted`). The classes live in
//! `gridnav._core` and the `gridnav` package exports them.
//!
//! Much of the library still returns `anyhow` errors. Their class is the
//! typed `gridnav::Error` in their chain where there is one, else the class
//! the call they came from gives them here ([`classify`]): a config that
//! does not resolve is the caller's input, a checkpoint that does not load
//! is the checkpoint's.

use gridnav::{Error, ErrorKind};
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;

const CLASSES: &std::ffi::CStr = cr#"
class GridNavError(Exception):
    """Every error gridnav raises for what it was asked (its base class)."""


class ConfigError(GridNavError, ValueError):
    """The caller's input: a config key or value, a backend, an adapter name
    or index, a size the engine cannot hold."""


class CheckpointError(GridNavError, ValueError):
    """A checkpoint, map file or run directory: missing, unreadable, corrupt
    or from another config."""


class DeviceError(GridNavError, RuntimeError):
    """The device: no adapter of the asked backend, or one that would not
    open, was lost, ran out of memory or is over a limit."""


class Interrupted(GridNavError):
    """A run stopped on request; what it had done is kept."""


for _c in (GridNavError, ConfigError, CheckpointError, DeviceError, Interrupted):
    _c.__module__ = "gridnav"
del _c
"#;

static TYPES: PyOnceLock<[Py<PyType>; 5]> = PyOnceLock::new();

const NAMES: [&str; 5] = [
    "GridNavError",
    "ConfigError",
    "CheckpointError",
    "DeviceError",
    "Interrupted",
];

fn types(py: Python<'_>) -> PyResult<&[Py<PyType>; 5]> {
    TYPES.get_or_try_init(py, || {
        let m = PyModule::from_code(py, CLASSES, c"gridnav/_errors.py", c"gridnav._errors")?;
        let get = |name: &str| -> PyResult<Py<PyType>> {
            Ok(m.getattr(name)?.cast_into::<PyType>()?.unbind())
        };
        Ok([
            get(NAMES[0])?,
            get(NAMES[1])?,
            get(NAMES[2])?,
            get(NAMES[3])?,
            get(NAMES[4])?,
        ])
    })
}

/// Adds the classes to `_core`.
pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    for (name, ty) in NAMES.iter().zip(types(m.py())?) {
        m.add(*name, ty.clone_ref(m.py()))?;
    }
    Ok(())
}

/// The Python exception of `e`'s class, with its one-line message.
pub(crate) fn py_err(e: Error) -> PyErr {
    let i = match e.kind() {
        ErrorKind::Failed => 0,
        ErrorKind::Input => 1,
        ErrorKind::Checkpoint => 2,
        ErrorKind::Device(_) => 3,
        ErrorKind::Interrupted => 4,
    };
    let message = e.to_string();
    Python::attach(|py| match types(py) {
        Ok(t) => PyErr::from_type(t[i].bind(py).clone(), message),
        Err(err) => err,
    })
}

/// An `anyhow` error of another layer as a gridnav error: the typed error
/// in its chain where there is one (its class, the whole message), else
/// `kind` (the class of the call it came from).
pub(crate) fn classify(e: anyhow::Error, kind: fn(String) -> Error) -> Error {
    Error::from_anyhow(e, kind)
}

/// A run's error: the caller's input in class `input` (the config, or a
/// checkpoint for a resume); any other class as it is.
pub(crate) fn run_error(e: Error, input: fn(String) -> Error) -> Error {
    match e {
        Error::Input(m) => input(m),
        e => e,
    }
}

/// An error of another layer as a gridnav error: a typed one as it is, an
/// untyped one ([`classify`]) in class `kind` unless it wraps a typed one.
pub(crate) trait ToGridNav {
    fn to_gridnav(self, kind: fn(String) -> Error) -> Error;
}

impl ToGridNav for Error {
    fn to_gridnav(self, _: fn(String) -> Error) -> Error {
        self
    }
}

impl ToGridNav for anyhow::Error {
    fn to_gridnav(self, kind: fn(String) -> Error) -> Error {
        classify(self, kind)
    }
}

/// [`py_err`] of [`classify`].
pub(crate) fn py_anyhow<E: ToGridNav>(kind: fn(String) -> Error) -> impl Fn(E) -> PyErr {
    move |e| py_err(e.to_gridnav(kind))
}
