//! Adapter choice: the best GPU by default, narrowed by `--backend`,
//! `--adapter NAME` (case-insensitive substring) or the standard
//! `WGPU_BACKEND` / `WGPU_ADAPTER_NAME` variables.

use anyhow::{anyhow, bail};

/// Where to run: a wgpu backend, the CPU twins, or whatever is best.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    /// The best GPU; the CPU backend when there is none or only a software rasterizer (lavapipe).
    Auto,
    Vulkan,
    Metal,
    Dx12,
    Gl,
    /// The CPU twins, no adapter at all.
    Cpu,
}

impl BackendChoice {
    fn backends(self) -> wgpu::Backends {
        match self {
            BackendChoice::Auto | BackendChoice::Cpu => wgpu::Backends::all(),
            BackendChoice::Vulkan => wgpu::Backends::VULKAN,
            BackendChoice::Metal => wgpu::Backends::METAL,
            BackendChoice::Dx12 => wgpu::Backends::DX12,
            BackendChoice::Gl => wgpu::Backends::GL,
        }
    }
}

/// What the user asked for, before any adapter is looked at.
#[derive(Clone, Debug)]
pub struct AdapterRequest {
    pub backend: BackendChoice,
    /// Case-insensitive substring of the adapter's name.
    pub name: Option<String>,
}

impl AdapterRequest {
    /// `backend` and `name` from flags, falling back to `WGPU_BACKEND` and `WGPU_ADAPTER_NAME`.
    pub fn from_flags_and_env(
        backend: Option<BackendChoice>,
        name: Option<String>,
    ) -> anyhow::Result<Self> {
        let backend = match backend {
            Some(b) => b,
            None => match std::env::var("WGPU_BACKEND") {
                Ok(v) if !v.trim().is_empty() => parse_backend(&v)?,
                _ => BackendChoice::Auto,
            },
        };
        let name = name.or_else(|| {
            std::env::var("WGPU_ADAPTER_NAME")
                .ok()
                .filter(|s| !s.trim().is_empty())
        });
        Ok(AdapterRequest { backend, name })
    }
}

fn parse_backend(v: &str) -> anyhow::Result<BackendChoice> {
    Ok(match v.trim().to_ascii_lowercase().as_str() {
        "vulkan" | "vk" => BackendChoice::Vulkan,
        "metal" | "mtl" => BackendChoice::Metal,
        "dx12" | "d3d12" => BackendChoice::Dx12,
        "gl" | "gles" | "opengl" => BackendChoice::Gl,
        "cpu" => BackendChoice::Cpu,
        other => bail!("WGPU_BACKEND={other} is not one of vulkan, metal, dx12, gl, cpu"),
    })
}

pub fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::all();
    wgpu::Instance::new(desc)
}

/// Every adapter wgpu can see, best first.
pub fn enumerate(instance: &wgpu::Instance, backends: wgpu::Backends) -> Vec<wgpu::Adapter> {
    let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
    adapters.sort_by_key(|a| rank(&a.get_info()));
    adapters
}

fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let ty = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let backend = match info.backend {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    };
    (ty, backend)
}

/// One line per adapter: name, backend, type, driver.
pub fn describe(info: &wgpu::AdapterInfo) -> String {
    let driver = [info.driver.as_str(), info.driver_info.as_str()]
        .iter()
        .filter(|s| !s.is_empty())
        .cloned()
        .collect::<Vec<_>>()
        .join(" ");
    format!(
        "{} ({:?}, {:?}, driver: {})",
        info.name,
        info.backend,
        info.device_type,
        if driver.is_empty() {
            "unknown"
        } else {
            &driver
        }
    )
}

/// The adapter to run on, or `None` for the CPU backend (asked for, or no adapter at all).
/// A named adapter or an explicit backend that does not exist is an error.
pub fn select(req: &AdapterRequest) -> anyhow::Result<Option<wgpu::Adapter>> {
    select_at(req, Pick::Best)
}

/// Which of several adapters of the same kind a process takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pick {
    /// The best one.
    Best,
    /// The i-th of the adapters of the best one's kind (type and backend), in
    /// wgpu's order; an index past them is an error (`--adapter-index`).
    Index(usize),
    /// An MPI rank's local rank on its node: the i-th of them, wrapping
    /// round when there are more ranks than adapters.
    LocalRank(usize),
}

/// [`select`], taking the adapter `pick` names among those of the best kind.
pub fn select_at(req: &AdapterRequest, pick: Pick) -> anyhow::Result<Option<wgpu::Adapter>> {
    if req.backend == BackendChoice::Cpu {
        return Ok(None);
    }
    let instance = instance();
    let all = enumerate(&instance, req.backend.backends());
    let matching: Vec<wgpu::Adapter> = match &req.name {
        Some(name) => {
            let needle = name.to_lowercase();
            all.iter()
                .filter(|a| a.get_info().name.to_lowercase().contains(&needle))
                .cloned()
                .collect()
        }
        None => all.clone(),
    };
    if let Some(best) = matching.first().map(|a| a.get_info()) {
        let kind: Vec<&wgpu::Adapter> = matching
            .iter()
            .filter(|a| {
                let i = a.get_info();
                (i.device_type, i.backend) == (best.device_type, best.backend)
            })
            .collect();
        let i = match pick {
            Pick::Best => 0,
            Pick::LocalRank(r) => r % kind.len(),
            Pick::Index(i) if i < kind.len() => i,
            Pick::Index(i) => {
                return Err(anyhow!(
                    "--adapter-index {i}: there are {} adapters of the kind {} ({:?}, {:?}); use 0..={}",
                    kind.len(),
                    best.name,
                    best.device_type,
                    best.backend,
                    kind.len() - 1
                ))
            }
        };
        return Ok(Some(kind[i].clone()));
    }
    let seen = if all.is_empty() {
        "none".to_string()
    } else {
        all.iter()
            .map(|a| a.get_info().name)
            .collect::<Vec<_>>()
            .join(", ")
    };
    match (&req.name, req.backend) {
        (Some(name), _) => Err(anyhow!(
            "no adapter matches '{name}' (adapters: {seen}); see `gridnav adapters`"
        )),
        (None, BackendChoice::Auto) => Ok(None),
        (None, b) => Err(anyhow!(
            "no {b:?} adapter found (adapters: {seen}); see `gridnav adapters`"
        )),
    }
}

/// A device with the adapter's own limits (wgpu's defaults cap storage
/// buffers at 128 MiB and 8 per stage) and timestamp queries when the adapter
/// has them (for `gridnav bench`); nothing else optional.
pub fn open_device(adapter: &wgpu::Adapter) -> anyhow::Result<(wgpu::Device, wgpu::Queue)> {
    let desc = wgpu::DeviceDescriptor {
        label: Some("gridnav"),
        required_features: adapter.features() & wgpu::Features::TIMESTAMP_QUERY,
        required_limits: adapter.limits(),
        experimental_features: Default::default(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: Default::default(),
    };
    pollster::block_on(adapter.request_device(&desc))
        .map_err(|e| anyhow!("could not open {}: {e}", adapter.get_info().name))
}
