//! Opening an engine for a request: a wgpu adapter when there is one, the CPU
//! backend when asked or when there is none.

use crate::cpu_engine::CpuEngine;
use crate::gpu::adapter::{self, AdapterRequest};
use crate::gpu::GpuEngine;
use crate::recording::Engine;
use crate::shaders::ShaderDims;

pub struct Opened {
    pub engine: Box<dyn Engine>,
    /// Set when the CPU backend was chosen because no adapter exists.
    pub fallback_note: Option<String>,
}

pub fn open(req: &AdapterRequest, dims: ShaderDims) -> anyhow::Result<Opened> {
    match adapter::select(req)? {
        Some(a) => {
            let info = a.get_info();
            let (device, queue) = adapter::open_device(&a)?;
            let label = format!("{} ({:?})", info.name, info.backend);
            Ok(Opened {
                engine: Box::new(GpuEngine::new(device, queue, dims, label)),
                fallback_note: None,
            })
        }
        None => {
            let note = (req.backend != adapter::BackendChoice::Cpu)
                .then(|| "no GPU adapter found: training on the CPU backend".to_string());
            Ok(Opened {
                engine: Box::new(CpuEngine::new(dims)),
                fallback_note: note,
            })
        }
    }
}
