//! Adapters: the one numbered list of every adapter wgpu sees ([`list`]),
//! and the choice among it for a request ([`select`]): the best GPU by
//! default, narrowed by `--backend`, `--adapter NAME` (case-insensitive
//! substring), `--adapter-index I` (an index of the list) or the variables
//! `WGPU_BACKEND`, `WGPU_ADAPTER_NAME` and `GRIDNAV_ADAPTER_INDEX`.
//!
//! The list's index is the one adapter number of every face: what
//! `gridnav adapters` prints, what `--adapter-index` and Python's
//! `adapter_index` open, and what an MPI rank's local rank or a Ray trial's
//! GPU id is mapped into ([`AdapterRequest::local_rank`]).
//!
//! Whether to open an adapter at all or the CPU backend is
//! `crate::device::open`'s choice, not this module's.

use crate::error::{DeviceFault, Error, Result};

/// Where to run: a wgpu backend, the CPU twins, or whatever is best.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum BackendChoice {
    /// The best GPU; the CPU backend when there is none or only a software rasterizer (lavapipe).
    #[default]
    Auto,
    Vulkan,
    Metal,
    Dx12,
    Gl,
    /// The CPU twins, no adapter at all.
    Cpu,
}

impl BackendChoice {
    /// "auto", "vulkan", ... as `--backend` and Python's `backend` spell it
    /// (also "vk", "mtl", "d3d12", "gles", "opengl"), in any case.
    pub fn parse(v: &str) -> Result<Self> {
        Ok(match v.trim().to_ascii_lowercase().as_str() {
            "auto" => BackendChoice::Auto,
            "vulkan" | "vk" => BackendChoice::Vulkan,
            "metal" | "mtl" => BackendChoice::Metal,
            "dx12" | "d3d12" => BackendChoice::Dx12,
            "gl" | "gles" | "opengl" => BackendChoice::Gl,
            "cpu" => BackendChoice::Cpu,
            other => crate::bail!(
                Input,
                "unknown backend '{other}': use one of auto, vulkan, metal, dx12, gl, cpu"
            ),
        })
    }

    /// The name `--backend` takes.
    pub fn name(self) -> &'static str {
        match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Vulkan => "vulkan",
            BackendChoice::Metal => "metal",
            BackendChoice::Dx12 => "dx12",
            BackendChoice::Gl => "gl",
            BackendChoice::Cpu => "cpu",
        }
    }

    /// Whether an adapter of wgpu's `backend` is one this choice may take.
    fn admits(self, backend: wgpu::Backend) -> bool {
        match self {
            BackendChoice::Auto => true,
            BackendChoice::Cpu => false,
            BackendChoice::Vulkan => backend == wgpu::Backend::Vulkan,
            BackendChoice::Metal => backend == wgpu::Backend::Metal,
            BackendChoice::Dx12 => backend == wgpu::Backend::Dx12,
            BackendChoice::Gl => backend == wgpu::Backend::Gl,
        }
    }
}

/// What the caller asked for, before any adapter is looked at: the one
/// request every face builds (the CLI from its flags and variables, Python
/// from its arguments, an MPI rank with its local rank, a Ray trial with
/// its GPU's index) and `crate::device::open` opens.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct AdapterRequest {
    pub backend: BackendChoice,
    /// Case-insensitive substring of the adapter's name.
    pub name: Option<String>,
    /// The adapter at this index of [`list`], which must also match
    /// `backend` and `name` when they are given. Asking by index (as by
    /// name or backend) takes a software rasterizer too.
    pub index: Option<usize>,
    /// When `index` is not given: one adapter per process, the
    /// `local_rank`-th of the adapters of the best one's kind (device type
    /// and backend, among those `backend` and `name` admit), counted in the
    /// order of [`list`] and wrapping round when there are more processes
    /// than adapters. An MPI rank's local rank on its node.
    pub local_rank: Option<usize>,
}

impl AdapterRequest {
    /// The request of `backend` (Python's `backend="..."` string), `name` and `index`.
    pub fn new(backend: &str, name: Option<String>, index: Option<usize>) -> Result<Self> {
        Ok(AdapterRequest {
            backend: BackendChoice::parse(backend)?,
            name: name.filter(|n| !n.trim().is_empty()),
            index,
            local_rank: None,
        })
    }

    /// The request of the CLI's flags, each falling back to its variable:
    /// `--backend` to `WGPU_BACKEND`, `--adapter` to `WGPU_ADAPTER_NAME`,
    /// `--adapter-index` to `GRIDNAV_ADAPTER_INDEX`.
    pub fn from_flags_and_env(
        backend: Option<BackendChoice>,
        name: Option<String>,
        index: Option<usize>,
    ) -> Result<Self> {
        let var = |key: &str| {
            std::env::var(key)
                .ok()
                .map(|v| v.trim().to_string())
                .filter(|v| !v.is_empty())
        };
        let backend = match (backend, var("WGPU_BACKEND")) {
            (Some(b), _) => b,
            (None, Some(v)) => {
                BackendChoice::parse(&v).map_err(|e| e.context(format!("WGPU_BACKEND={v}")))?
            }
            (None, None) => BackendChoice::Auto,
        };
        let name = name.or_else(|| var("WGPU_ADAPTER_NAME"));
        let index = match (index, var("GRIDNAV_ADAPTER_INDEX")) {
            (Some(i), _) => Some(i),
            (None, Some(v)) => Some(v.parse().map_err(|_| {
                Error::input(format!(
                    "GRIDNAV_ADAPTER_INDEX={v} is not an adapter index (0, 1, ...: see `gridnav adapters`)"
                ))
            })?),
            (None, None) => None,
        };
        Ok(AdapterRequest {
            backend,
            name,
            index,
            local_rank: None,
        })
    }

    /// Whether the caller named the adapter (by backend, name or index)
    /// rather than leaving the choice to gridnav.
    pub fn names_an_adapter(&self) -> bool {
        self.backend != BackendChoice::Auto || self.name.is_some() || self.index.is_some()
    }

    fn admits(&self, info: &wgpu::AdapterInfo) -> bool {
        self.backend.admits(info.backend)
            && self
                .name
                .as_ref()
                .is_none_or(|n| info.name.to_lowercase().contains(&n.to_lowercase()))
    }
}

pub fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::all();
    wgpu::Instance::new(desc)
}

/// One adapter of [`list`], at its index.
#[derive(Clone, Debug)]
pub struct Listed {
    pub index: usize,
    pub info: wgpu::AdapterInfo,
    pub adapter: wgpu::Adapter,
}

impl Listed {
    /// "llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)": the engine's label.
    pub fn label(&self) -> String {
        label(&self.info)
    }

    /// The entry as `gridnav adapters --json` prints it and Python's
    /// `gridnav.adapters()` gives it: index, name, backend (as `--backend`
    /// names it), type, PCI bus id ("" where the driver gives none), driver.
    pub fn json(&self) -> serde_json::Value {
        let i = &self.info;
        serde_json::json!({
            "index": self.index,
            "name": i.name,
            "backend": backend_name(i.backend),
            "type": type_name(i.device_type),
            "pci_bus_id": i.device_pci_bus_id,
            "driver": driver(i),
        })
    }
}

/// `--backend`'s name of wgpu's `backend`.
pub fn backend_name(backend: wgpu::Backend) -> String {
    format!("{backend:?}").to_lowercase()
}

fn type_name(t: wgpu::DeviceType) -> &'static str {
    match t {
        wgpu::DeviceType::DiscreteGpu => "discrete_gpu",
        wgpu::DeviceType::IntegratedGpu => "integrated_gpu",
        wgpu::DeviceType::VirtualGpu => "virtual_gpu",
        wgpu::DeviceType::Cpu => "cpu",
        wgpu::DeviceType::Other => "other",
    }
}

fn driver(info: &wgpu::AdapterInfo) -> String {
    [info.driver.as_str(), info.driver_info.as_str()]
        .iter()
        .filter(|s| !s.is_empty())
        .cloned()
        .collect::<Vec<_>>()
        .join(" ")
}

/// Every adapter wgpu enumerates on every backend, numbered in one order
/// that is stable across runs on one machine: the adapters whose driver
/// gives a PCI bus id first, by bus id (the order of `nvidia-smi`, NVML,
/// and CUDA's under `CUDA_DEVICE_ORDER=PCI_BUS_ID`); then by backend
/// (Vulkan, Metal, DX12, GL), then by name; adapters equal in all three
/// keep wgpu's order. Entry i has `index` i.
pub fn list() -> Vec<Listed> {
    let instance = instance();
    let mut adapters: Vec<(wgpu::AdapterInfo, wgpu::Adapter)> =
        pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
            .into_iter()
            .map(|a| (a.get_info(), a))
            .collect();
    adapters.sort_by(|(a, _), (b, _)| list_order(a, b));
    adapters
        .into_iter()
        .enumerate()
        .map(|(index, (info, adapter))| Listed {
            index,
            info,
            adapter,
        })
        .collect()
}

/// [`list`]'s order: bus id (those with one first), backend, name.
fn list_order(a: &wgpu::AdapterInfo, b: &wgpu::AdapterInfo) -> std::cmp::Ordering {
    let key = |i: &wgpu::AdapterInfo| {
        (
            i.device_pci_bus_id.is_empty(),
            i.device_pci_bus_id.clone(),
            i.backend as u8,
            i.name.clone(),
        )
    };
    key(a).cmp(&key(b))
}

/// How good an adapter is to train on, best lowest: hardware before
/// software, Vulkan, Metal and DX12 before GL.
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
    let driver = driver(info);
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

fn label(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?})", info.name, info.backend)
}

/// "0: llvmpipe (Vulkan), 1: llvmpipe (Gl)", or "none".
fn seen(all: &[wgpu::AdapterInfo]) -> String {
    if all.is_empty() {
        return "none".to_string();
    }
    all.iter()
        .enumerate()
        .map(|(i, a)| format!("{i}: {}", label(a)))
        .collect::<Vec<_>>()
        .join(", ")
}

/// The adapter `req` names, or `None` for the CPU backend (asked for, or no
/// adapter at all under `auto`). An index past the list, an index whose
/// adapter the backend or name refuses, and a name no adapter has are the
/// caller's input ([`Error::Input`]); an explicit backend with no adapter
/// on this machine is [`DeviceFault::Unavailable`].
pub fn select(req: &AdapterRequest) -> Result<Option<Listed>> {
    if req.backend == BackendChoice::Cpu {
        crate::ensure!(
            req.index.is_none() && req.name.is_none(),
            Input,
            "the CPU backend opens no adapter: drop the adapter {} or the backend 'cpu'",
            if req.index.is_some() { "index" } else { "name" }
        );
        return Ok(None);
    }
    let mut all = list();
    let infos: Vec<wgpu::AdapterInfo> = all.iter().map(|a| a.info.clone()).collect();
    Ok(choose(req, &infos)?.map(|i| all.swap_remove(i)))
}

/// The index into `all` (the infos of [`list`], in its order) that
/// [`select`] takes for `req`.
fn choose(req: &AdapterRequest, all: &[wgpu::AdapterInfo]) -> Result<Option<usize>> {
    if let Some(i) = req.index {
        let Some(a) = all.get(i) else {
            crate::bail!(
                Input,
                "adapter index {i} is out of range: there {} (see `gridnav adapters`)",
                match all.len() {
                    0 => "are no adapters".to_string(),
                    1 => format!("is 1 adapter, 0: {}", label(&all[0])),
                    n => format!("are {n} adapters ({}), use 0..={}", seen(all), n - 1),
                }
            );
        };
        if !req.backend.admits(a.backend) {
            crate::bail!(
                Input,
                "adapter {i} is {}, not a {} adapter (see `gridnav adapters`)",
                label(a),
                req.backend.name()
            );
        }
        if let Some(name) = req.name.as_ref().filter(|_| !req.admits(a)) {
            crate::bail!(
                Input,
                "adapter {i} is {}, which does not match '{name}' (see `gridnav adapters`)",
                label(a)
            );
        }
        return Ok(Some(i));
    }
    let admitted: Vec<usize> = (0..all.len()).filter(|&i| req.admits(&all[i])).collect();
    // The first of the best rank, in the list's order.
    let Some(best) = admitted.iter().copied().min_by_key(|&i| rank(&all[i])) else {
        return match (&req.name, req.backend) {
            (Some(name), _) => Err(Error::input(format!(
                "no adapter matches '{name}' (adapters: {}); see `gridnav adapters`",
                seen(all)
            ))),
            (None, BackendChoice::Auto) => Ok(None),
            (None, b) => Err(Error::device(
                DeviceFault::Unavailable,
                format!(
                    "no {} adapter found (adapters: {}); see `gridnav adapters`",
                    b.name(),
                    seen(all)
                ),
            )),
        };
    };
    let Some(r) = req.local_rank else {
        return Ok(Some(best));
    };
    let kind = |i: usize| (all[i].device_type, all[i].backend);
    let same: Vec<usize> = admitted
        .into_iter()
        .filter(|&i| kind(i) == kind(best))
        .collect();
    Ok(Some(same[r % same.len()]))
}

/// The index of [`list`] an MPI rank or a Ray trial of local rank `rank`
/// takes under `req` (its `index` unset): the `rank`-th adapter of the best
/// kind, as [`AdapterRequest::local_rank`] counts; `None` for the CPU
/// backend.
pub fn index_for_local_rank(req: &AdapterRequest, rank: usize) -> Result<Option<usize>> {
    let req = AdapterRequest {
        index: None,
        local_rank: Some(rank),
        ..req.clone()
    };
    Ok(select(&req)?.map(|a| a.index))
}

/// A device with the adapter's own limits (wgpu's defaults cap storage
/// buffers at 128 MiB and 8 per stage) and timestamp queries when the adapter
/// has them (for `gridnav bench`); nothing else optional.
pub fn open_device(adapter: &wgpu::Adapter) -> Result<(wgpu::Device, wgpu::Queue)> {
    let desc = wgpu::DeviceDescriptor {
        label: Some("gridnav"),
        required_features: adapter.features() & wgpu::Features::TIMESTAMP_QUERY,
        required_limits: adapter.limits(),
        experimental_features: Default::default(),
        memory_hints: wgpu::MemoryHints::Performance,
        trace: Default::default(),
    };
    pollster::block_on(adapter.request_device(&desc)).map_err(|e| {
        Error::device(
            DeviceFault::Unavailable,
            format!("could not open {}: {e}", adapter.get_info().name),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use wgpu::{Backend, DeviceType};

    fn info(name: &str, ty: DeviceType, backend: Backend, bus: &str) -> wgpu::AdapterInfo {
        wgpu::AdapterInfo {
            name: name.to_string(),
            device_pci_bus_id: bus.to_string(),
            ..wgpu::AdapterInfo::new(ty, backend)
        }
    }

    /// Two GPUs on Vulkan (with bus ids) and GL (without), and lavapipe on
    /// both, in the order wgpu might enumerate them.
    fn machine() -> Vec<wgpu::AdapterInfo> {
        let mut all = vec![
            info("llvmpipe", DeviceType::Cpu, Backend::Gl, ""),
            info("NVIDIA B", DeviceType::DiscreteGpu, Backend::Gl, ""),
            info(
                "NVIDIA B",
                DeviceType::DiscreteGpu,
                Backend::Vulkan,
                "0000:41:00.0",
            ),
            info("llvmpipe", DeviceType::Cpu, Backend::Vulkan, ""),
            info(
                "NVIDIA A",
                DeviceType::DiscreteGpu,
                Backend::Vulkan,
                "0000:01:00.0",
            ),
        ];
        all.sort_by(list_order);
        all
    }

    fn req(backend: BackendChoice) -> AdapterRequest {
        AdapterRequest {
            backend,
            ..Default::default()
        }
    }

    #[test]
    fn the_list_is_by_bus_id_then_backend_then_name() {
        let names: Vec<String> = machine().iter().map(label).collect();
        assert_eq!(
            names,
            [
                "NVIDIA A (Vulkan)",
                "NVIDIA B (Vulkan)",
                "llvmpipe (Vulkan)",
                "NVIDIA B (Gl)",
                "llvmpipe (Gl)"
            ]
        );
        // Whatever order wgpu gives, the same list.
        let mut reversed: Vec<_> = machine().into_iter().rev().collect();
        reversed.sort_by(list_order);
        assert_eq!(reversed, machine());
    }

    #[test]
    fn the_best_and_an_index_and_a_local_rank_are_entries_of_the_list() {
        let all = machine();
        assert_eq!(choose(&req(BackendChoice::Auto), &all).unwrap(), Some(0));
        assert_eq!(choose(&req(BackendChoice::Gl), &all).unwrap(), Some(3));
        for i in 0..all.len() {
            let r = AdapterRequest {
                index: Some(i),
                ..Default::default()
            };
            assert_eq!(choose(&r, &all).unwrap(), Some(i));
        }
        // Local ranks count the best kind (discrete Vulkan GPUs) in list order, wrapping.
        let ranks: Vec<_> = (0..3)
            .map(|r| {
                let q = AdapterRequest {
                    local_rank: Some(r),
                    ..Default::default()
                };
                choose(&q, &all).unwrap().unwrap()
            })
            .collect();
        assert_eq!(ranks, [0, 1, 0]);
        // An index wins over the local rank.
        let q = AdapterRequest {
            index: Some(4),
            local_rank: Some(1),
            ..Default::default()
        };
        assert_eq!(choose(&q, &all).unwrap(), Some(4));
        // A name narrows the best kind.
        let q = AdapterRequest {
            name: Some("llvm".into()),
            local_rank: Some(1),
            ..Default::default()
        };
        assert_eq!(choose(&q, &all).unwrap(), Some(2));
    }

    #[test]
    fn bad_requests_are_one_line_of_their_class() {
        let all = machine();
        let at = |i, backend, name: Option<&str>| AdapterRequest {
            backend,
            name: name.map(String::from),
            index: Some(i),
            local_rank: None,
        };
        let e = choose(&at(5, BackendChoice::Auto, None), &all).unwrap_err();
        assert_eq!(e.kind(), crate::ErrorKind::Input);
        assert!(
            e.to_string().contains(
                "adapter index 5 is out of range: there are 5 adapters (0: NVIDIA A (Vulkan), "
            ),
            "{e}"
        );
        assert!(
            e.to_string()
                .ends_with("use 0..=4 (see `gridnav adapters`)"),
            "{e}"
        );
        let e = choose(&at(3, BackendChoice::Vulkan, None), &all).unwrap_err();
        assert_eq!(
            e.to_string(),
            "adapter 3 is NVIDIA B (Gl), not a vulkan adapter (see `gridnav adapters`)"
        );
        let e = choose(&at(0, BackendChoice::Auto, Some("llvm")), &all).unwrap_err();
        assert!(e.to_string().contains("which does not match 'llvm'"), "{e}");
        let e = choose(&at(0, BackendChoice::Auto, None), &[]).unwrap_err();
        assert!(e.to_string().contains("there are no adapters"), "{e}");
        let e = choose(&req(BackendChoice::Metal), &all).unwrap_err();
        assert_eq!(e.kind(), crate::ErrorKind::Device(DeviceFault::Unavailable));
        assert!(
            e.to_string()
                .starts_with("no metal adapter found (adapters: 0: "),
            "{e}"
        );
        let q = AdapterRequest {
            name: Some("radeon".into()),
            ..Default::default()
        };
        let e = choose(&q, &all).unwrap_err();
        assert_eq!(e.kind(), crate::ErrorKind::Input);
        assert!(
            e.to_string().starts_with("no adapter matches 'radeon'"),
            "{e}"
        );
        // No adapter at all: auto is the CPU backend, not an error.
        assert_eq!(choose(&req(BackendChoice::Auto), &[]).unwrap(), None);
        let e = select(&AdapterRequest {
            backend: BackendChoice::Cpu,
            index: Some(0),
            ..Default::default()
        })
        .unwrap_err();
        assert_eq!(e.kind(), crate::ErrorKind::Input);
    }

    #[test]
    fn backends_parse_as_the_flags_spell_them() {
        for b in [
            BackendChoice::Auto,
            BackendChoice::Vulkan,
            BackendChoice::Metal,
            BackendChoice::Dx12,
            BackendChoice::Gl,
            BackendChoice::Cpu,
        ] {
            assert_eq!(BackendChoice::parse(b.name()).unwrap(), b);
            assert_eq!(BackendChoice::parse(&b.name().to_uppercase()).unwrap(), b);
        }
        let e = BackendChoice::parse("nope").unwrap_err();
        assert_eq!(e.kind(), crate::ErrorKind::Input);
        assert_eq!(
            e.to_string(),
            "unknown backend 'nope': use one of auto, vulkan, metal, dx12, gl, cpu"
        );
    }
}
