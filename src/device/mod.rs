//! Opening an engine for a request: the one place that chooses between a
//! wgpu adapter and the CPU backend. Every face builds an
//! [`AdapterRequest`] and calls [`open`]: the CLI (`--backend`, `--adapter`,
//! `--adapter-index`, an MPI rank's local rank), the Python package (envs,
//! `Policy`, `Run`, its bench; a Ray trial's GPU as an index).
//!
//! May import: error, engine, cpu, gpu.

use crate::cpu::engine::CpuEngine;
use crate::engine::recording::Engine;
use crate::error::Result;
use crate::gpu::adapter;
use crate::gpu::GpuEngine;

pub use crate::gpu::adapter::{AdapterRequest, BackendChoice};

pub struct Opened {
    pub engine: Box<dyn Engine>,
    /// Set when the CPU backend was chosen for want of an adapter (none,
    /// or only a software rasterizer under `auto`).
    pub fallback_note: Option<String>,
    /// The adapter's name ("CPU backend" for the CPU twins).
    pub adapter: String,
    /// The wgpu backend ("Vulkan", ...) or "cpu".
    pub backend: String,
    /// The adapter's index in [`adapter::list`]; `None` on the CPU backend.
    pub index: Option<usize>,
    /// The driver, in words (the CPU backend: its threads).
    pub driver: String,
}

// Faces hold an engine in objects other threads reach (Python's classes).
const _: fn() = || {
    fn send<T: Send>() {}
    send::<Opened>();
};

impl Opened {
    fn cpu(fallback_note: Option<String>) -> Self {
        Opened {
            engine: Box::new(CpuEngine::new()),
            fallback_note,
            adapter: "CPU backend".to_string(),
            backend: "cpu".to_string(),
            index: None,
            driver: format!("{} rayon threads", rayon::current_num_threads()),
        }
    }
}

/// The engine `req` asks for; it runs kernels of any network or map size.
///
/// `auto` with no adapter named (by name or index) takes the best adapter
/// ([`adapter::select`]), but prefers the CPU twins to a software
/// rasterizer: on lavapipe whole training runs several times slower than on
/// the twins. With no adapter at all it is the CPU backend too, with a note.
/// Errors: the caller's input ([`crate::Error::Input`]: an index out of
/// range, a name no adapter has) or the device
/// ([`crate::error::DeviceFault::Unavailable`]: no adapter of an explicit
/// backend, or one that would not open).
pub fn open(req: &AdapterRequest) -> Result<Opened> {
    let Some(a) = adapter::select(req)? else {
        let note = (req.backend != BackendChoice::Cpu)
            .then(|| "no GPU adapter found: training on the CPU backend".to_string());
        return Ok(Opened::cpu(note));
    };
    if !req.names_an_adapter() && a.info.device_type == wgpu::DeviceType::Cpu {
        return Ok(Opened::cpu(Some(format!(
            "{} is a software rasterizer: running on the faster CPU backend (--backend {} uses it anyway)",
            a.info.name,
            adapter::backend_name(a.info.backend)
        ))));
    }
    open_listed(a)
}

/// The adapter `req` names, software rasterizers included (`gridnav bench`
/// measures them); `None` where `req` asks for the CPU backend, or for
/// `auto` on a machine with no adapter. Errors as [`open`]'s.
pub fn open_adapter(req: &AdapterRequest) -> Result<Option<Opened>> {
    adapter::select(req)?.map(open_listed).transpose()
}

fn open_listed(a: adapter::Listed) -> Result<Opened> {
    let (device, queue) = adapter::open_device(&a.adapter)?;
    Ok(Opened {
        engine: Box::new(GpuEngine::new(device, queue, a.label())),
        fallback_note: None,
        adapter: a.info.name.clone(),
        backend: format!("{:?}", a.info.backend),
        index: Some(a.index),
        driver: format!("{} {}", a.info.driver, a.info.driver_info)
            .trim()
            .to_string(),
    })
}
