//! Opening an engine for a request: a wgpu adapter when there is one, the CPU
//! backend when asked or when there is none.

use crate::cpu::engine::CpuEngine;
use crate::engine::recording::Engine;
use crate::gpu::adapter::{self, AdapterRequest};
use crate::gpu::GpuEngine;

pub struct Opened {
    pub engine: Box<dyn Engine>,
    /// Set when the CPU backend was chosen because no adapter exists.
    pub fallback_note: Option<String>,
    /// The adapter's name ("CPU backend" for the CPU twins).
    pub adapter: String,
    /// The wgpu backend ("Vulkan", ...) or "cpu".
    pub backend: String,
}

/// The engine `req` asks for; it runs kernels of any network or map size.
pub fn open(req: &AdapterRequest) -> anyhow::Result<Opened> {
    open_at(req, adapter::Pick::Best)
}

/// [`open`] on the adapter `pick` names among those of the best kind (one
/// GPU per MPI rank).
pub fn open_at(req: &AdapterRequest, pick: adapter::Pick) -> anyhow::Result<Opened> {
    let adapter = adapter::select_at(req, pick)?;
    // Left to choose, prefer the CPU twins to a software rasterizer: on
    // lavapipe whole training runs several times slower than on the twins.
    let software = adapter
        .as_ref()
        .filter(|a| {
            req.backend == adapter::BackendChoice::Auto
                && req.name.is_none()
                && a.get_info().device_type == wgpu::DeviceType::Cpu
        })
        .map(|a| a.get_info().name);
    if let Some(name) = software {
        return Ok(Opened {
            engine: Box::new(CpuEngine::new()),
            fallback_note: Some(format!(
                "{name} is a software rasterizer: running on the faster CPU backend (--backend vulkan uses it anyway)"
            )),
            adapter: "CPU backend".to_string(),
            backend: "cpu".to_string(),
        });
    }
    match adapter {
        Some(a) => {
            let info = a.get_info();
            let (device, queue) = adapter::open_device(&a)?;
            let label = format!("{} ({:?})", info.name, info.backend);
            Ok(Opened {
                engine: Box::new(GpuEngine::new(device, queue, label)),
                fallback_note: None,
                adapter: info.name.clone(),
                backend: format!("{:?}", info.backend),
            })
        }
        None => {
            let note = (req.backend != adapter::BackendChoice::Cpu)
                .then(|| "no GPU adapter found: training on the CPU backend".to_string());
            Ok(Opened {
                engine: Box::new(CpuEngine::new()),
                fallback_note: note,
                adapter: "CPU backend".to_string(),
                backend: "cpu".to_string(),
            })
        }
    }
}
