//! Portability guard (docs/portability.md). Every kernel, at every size the
//! configs and presets produce, is written by naga's MSL, HLSL, SPIR-V and
//! GLSL back ends (Metal, DX12, Vulkan and GL), bound the way the engine
//! binds it; and what the engine asks of a device, computed from the kernels
//! and from real updates, is held against WebGPU's default limits.

mod common;

use gridnav::cpu::engine::CpuEngine;
use gridnav::engine::bindings::{self, Binding};
use gridnav::engine::recording::{
    split_workgroups, BufferId, BufferKind, Downloads, Engine, Recording,
};
use gridnav::engine::shaders::{Kernel, ShaderDims, MAX_AGENTS};
use naga::back::{glsl, hlsl, msl, spv};
use naga::proc::{BoundsCheckPolicies, BoundsCheckPolicy};
use naga::valid::{Capabilities, ModuleInfo, ValidationFlags, Validator};
use naga::{ResourceBinding, ShaderStage};
use rayon::prelude::*;
use std::collections::{BTreeMap, HashMap};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::sync::OnceLock;

/// Every size set: the configs' cross product, the presets, and the odd sizes of tests/shaders.rs.
fn all_sizes() -> Vec<(String, ShaderDims)> {
    let mut sizes = common::dims::config_sizes();
    for (name, _, _) in gridnav::config::PRESETS {
        let cfg = gridnav::config::Config::preset(name).unwrap();
        sizes.push((format!("--preset {name}"), cfg.shader_dims()));
    }
    for (i, d) in common::dims::odd_sizes().into_iter().enumerate() {
        sizes.push((format!("odd size {i}"), d));
    }
    sizes
}

/// [`all_sizes`], made once for every test here (240 configs resolved).
fn sizes() -> &'static [(String, ShaderDims)] {
    static SIZES: OnceLock<Vec<(String, ShaderDims)>> = OnceLock::new();
    SIZES.get_or_init(all_sizes)
}

/// What the limits test reads from one kernel's WGSL at one size.
struct Figures {
    /// Bytes of each uniform global.
    uniform_bytes: Vec<u32>,
    /// Bytes of the workgroup globals together.
    workgroup_bytes: u32,
    /// The `main` entry point's workgroup size, if there is one.
    workgroup_size: Option<[u32; 3]>,
}

/// One kernel at one size (`size` indexes [`sizes`]): its translation by
/// every back end under both bounds-check policies, and its [`Figures`]; or
/// why it does not parse.
struct Build {
    kernel: Kernel,
    size: usize,
    translated: Result<(), String>,
    figures: Result<Figures, String>,
}

/// Every kernel at every size, parsed and validated once for both tests
/// that read them (translation and limits; the same WGSL gives the same
/// module) and built on every core: the builds are independent, and they
/// come back in order.
fn builds() -> &'static [Build] {
    static BUILDS: OnceLock<Vec<Build>> = OnceLock::new();
    BUILDS.get_or_init(|| {
        let jobs: Vec<(usize, Kernel)> = (0..sizes().len())
            .flat_map(|i| Kernel::ALL.into_iter().map(move |k| (i, k)))
            .collect();
        jobs.par_iter()
            .map(|&(size, kernel)| match parse(kernel, &sizes()[size].1) {
                Err(e) => Build {
                    kernel,
                    size,
                    translated: Err(e.clone()),
                    figures: Err(e),
                },
                Ok((module, info)) => {
                    let translated = [
                        BoundsCheckPolicy::Unchecked,
                        BoundsCheckPolicy::ReadZeroSkipWrite,
                    ]
                    .into_iter()
                    .try_for_each(|policy| {
                        translate(&module, &info, kernel, &engine_bindings(kernel), policy)
                            .map_err(|e| format!("{e} (bounds checks {policy:?})"))
                    });
                    let figures = Figures {
                        uniform_bytes: global_sizes(&module, naga::AddressSpace::Uniform),
                        workgroup_bytes: global_sizes(&module, naga::AddressSpace::WorkGroup)
                            .iter()
                            .sum(),
                        workgroup_size: module
                            .entry_points
                            .iter()
                            .find(|e| e.name == "main")
                            .map(|e| e.workgroup_size),
                    };
                    Build {
                        kernel,
                        size,
                        translated,
                        figures: Ok(figures),
                    }
                }
            })
            .collect()
    })
}

fn parse(kernel: Kernel, d: &ShaderDims) -> Result<(naga::Module, ModuleInfo), String> {
    let src = kernel.source(d);
    let module = naga::front::wgsl::parse_str(&src)
        .map_err(|e| format!("WGSL does not parse: {}", e.emit_to_string(&src)))?;
    let info = Validator::new(ValidationFlags::all(), Capabilities::default())
        .validate(&module)
        .map_err(|e| format!("does not validate: {e:?}"))?;
    Ok((module, info))
}

/// The resource bindings the engine's bind group layout provides: group 0,
/// one per entry of `bindings::table`.
fn engine_bindings(kernel: Kernel) -> Vec<ResourceBinding> {
    (0..bindings::table(kernel).len() as u32)
        .map(|binding| ResourceBinding { group: 0, binding })
        .collect()
}

/// Writes `module`'s `main` with every back end, under `policy` (the engine
/// builds kernels unchecked, or checked with GRIDNAV_SHADER_CHECKS=1).
/// Only `bound` is mapped to slots and registers, and the MSL and HLSL
/// writers are told not to invent the rest, so a kernel that declares a
/// binding the engine does not provide fails here. Errors name the back end.
fn translate(
    module: &naga::Module,
    info: &ModuleInfo,
    kernel: Kernel,
    bound: &[ResourceBinding],
    policy: BoundsCheckPolicy,
) -> Result<(), String> {
    let policies = BoundsCheckPolicies {
        index: policy,
        buffer: policy,
        image_load: policy,
        binding_array: BoundsCheckPolicy::Unchecked,
    };
    let mutable = |rb: &ResourceBinding| {
        matches!(
            bindings::table(kernel)
                .get(rb.binding as usize)
                .map(|s| s.binding),
            Some(Binding::ReadWrite)
        )
    };

    // Metal: one buffer slot per binding, then the buffer-sizes slot that
    // checked runtime-sized arrays read, as wgpu's Metal backend lays them out.
    let resources: msl::BindingMap = bound
        .iter()
        .enumerate()
        .map(|(slot, rb)| {
            let target = msl::BindTarget {
                buffer: Some(slot as msl::Slot),
                mutable: mutable(rb),
                ..Default::default()
            };
            (*rb, target)
        })
        .collect();
    let msl_options = msl::Options {
        // The oldest Metal Shading Language wgpu's Metal backend targets.
        lang_version: (2, 0),
        fake_missing_bindings: false,
        per_entry_point_map: BTreeMap::from([(
            "main".to_string(),
            msl::EntryPointResources {
                resources,
                immediates_buffer: None,
                sizes_buffer: Some(bound.len() as msl::Slot),
            },
        )]),
        bounds_check_policies: policies,
        ..Default::default()
    };
    let msl_pipeline = msl::PipelineOptions {
        entry_point: Some((ShaderStage::Compute, "main".into())),
        ..Default::default()
    };
    let (text, _) = msl::write_string(module, info, &msl_options, &msl_pipeline)
        .map_err(|e| format!("MSL: {e}"))?;
    if !text.contains("kernel void") {
        return Err("MSL: no kernel function in the output".into());
    }

    // DX12: registers numbered by binding (each class has its own registers),
    // shader model 5.1, the lowest wgpu's DX12 backend compiles for.
    let binding_map: hlsl::BindingMap = bound
        .iter()
        .map(|rb| {
            let target = hlsl::BindTarget {
                space: rb.group as u8,
                register: rb.binding,
                binding_array_size: None,
                dynamic_storage_buffer_offsets_index: None,
                restrict_indexing: false,
            };
            (*rb, target)
        })
        .collect();
    let hlsl_options = hlsl::Options {
        shader_model: hlsl::ShaderModel::V5_1,
        binding_map,
        fake_missing_bindings: false,
        restrict_indexing: policy != BoundsCheckPolicy::Unchecked,
        ..Default::default()
    };
    let hlsl_pipeline = hlsl::PipelineOptions {
        entry_point: Some((ShaderStage::Compute, "main".into())),
    };
    let mut text = String::new();
    hlsl::Writer::new(&mut text, &hlsl_options, &hlsl_pipeline)
        .write(module, info, None)
        .map_err(|e| format!("HLSL: {e}"))?;
    if !text.contains("[numthreads(") {
        return Err("HLSL: no compute entry point in the output".into());
    }

    // Vulkan: SPIR-V 1.0 (wgpu's Vulkan backend writes no newer unless the device asks).
    let spv_options = spv::Options {
        bounds_check_policies: policies,
        ..Default::default()
    };
    let spv_pipeline = spv::PipelineOptions {
        shader_stage: ShaderStage::Compute,
        entry_point: "main".into(),
    };
    let words = spv::write_vec(module, info, &spv_options, Some(&spv_pipeline))
        .map_err(|e| format!("SPIR-V: {e}"))?;
    if words.first() != Some(&0x0723_0203) {
        return Err("SPIR-V: output does not start with the SPIR-V magic number".into());
    }

    // GL: GLSL ES 3.10, the first with compute shaders, as wgpu's GL backend writes it.
    let glsl_options = glsl::Options {
        version: glsl::Version::Embedded {
            version: 310,
            is_webgl: false,
        },
        writer_flags: glsl::WriterFlags::empty(),
        binding_map: bound.iter().map(|rb| (*rb, rb.binding as u8)).collect(),
        zero_initialize_workgroup_memory: true,
    };
    let glsl_pipeline = glsl::PipelineOptions {
        shader_stage: ShaderStage::Compute,
        entry_point: "main".into(),
        multiview: None,
    };
    let mut text = String::new();
    glsl::Writer::new(
        &mut text,
        module,
        info,
        &glsl_options,
        &glsl_pipeline,
        policies,
    )
    .and_then(|mut w| w.write())
    .map_err(|e| format!("GLSL: {e}"))?;
    if !text.contains("layout(local_size_x") {
        return Err("GLSL: no compute layout in the output".into());
    }
    Ok(())
}

#[test]
fn every_kernel_translates_to_every_backend() {
    let sizes = sizes();
    // The size sets cover what they claim to.
    let covers = |what: &str, f: &dyn Fn(&ShaderDims) -> bool| {
        assert!(sizes.iter().any(|(_, d)| f(d)), "no size set with {what}");
    };
    covers("grid dynamics", &|d| !d.turtlebot);
    covers("turtlebot dynamics", &|d| d.turtlebot);
    covers("the maze generator", &|d| d.maze);
    covers("no rays", &|d| d.rays == 0);
    covers("8 rays", &|d| d.rays == 8);
    covers("hidden 8-8", &|d| d.h1 == 8 && d.h2 == 8);
    covers("hidden 64-64", &|d| d.h1 == 64 && d.h2 == 64);
    covers("parameters in a uniform", &|d| d.params_in_uniform());
    covers("parameters in storage", &|d| !d.params_in_uniform());
    covers("a population", &|d| d.agents > 1);
    covers("the largest population", &|d| d.agents == MAX_AGENTS);

    let mut failures = Vec::new();
    let mut written = 0;
    for b in builds() {
        let (name, d) = &sizes[b.size];
        match &b.translated {
            Ok(()) => written += 1,
            Err(e) => failures.push(format!("{} at {name} ({d:?}): {e}", b.kernel.name())),
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} kernel builds do not translate:\n{}",
        failures.len(),
        failures.len() + written,
        failures.join("\n")
    );
    assert_eq!(written, sizes.len() * Kernel::ALL.len());
}

/// The check above can fail: a kernel that declares a binding the engine
/// does not bind is refused by the MSL writer, which is first.
#[test]
fn a_binding_the_engine_does_not_provide_fails_translation() {
    let d = common::dims::odd_sizes()[0];
    for kernel in Kernel::ALL {
        let (module, info) = parse(kernel, &d).unwrap();
        let all = engine_bindings(kernel);
        let err = translate(
            &module,
            &info,
            kernel,
            &all[..all.len() - 1],
            BoundsCheckPolicy::Unchecked,
        )
        .expect_err(kernel.name());
        assert!(err.starts_with("MSL:"), "{}: {err}", kernel.name());
    }
}

/// Storage and uniform buffers one kernel binds at `d`.
fn buffers_per_stage(kernel: Kernel, d: &ShaderDims) -> (u32, u32) {
    bindings::table(kernel)
        .iter()
        .fold((0, 0), |(storage, uniform), s| match s.binding {
            Binding::Uniform => (storage, uniform + 1),
            Binding::ReadOnly | Binding::ReadWrite => (storage + 1, uniform),
            Binding::Params if d.params_in_uniform() => (storage, uniform + 1),
            Binding::Params => (storage + 1, uniform),
        })
}

/// Bytes of `module`'s globals in `space`, one entry per global.
fn global_sizes(module: &naga::Module, space: naga::AddressSpace) -> Vec<u32> {
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(module.to_ctx()).unwrap();
    module
        .global_variables
        .iter()
        .filter(|(_, g)| g.space == space)
        .map(|(_, g)| layouter[g.ty].size)
        .collect()
}

/// What the kernels ask of a device, from their bindings, their WGSL and
/// their workgroup sizes, against `wgpu::Limits::default()` (WebGPU's
/// guaranteed limits). docs/portability.md lists the results.
#[test]
fn kernels_stay_within_webgpu_default_limits() {
    let webgpu = wgpu::Limits::default();
    let (mut most_storage, mut most_uniform, mut most_wg, mut most_uniform_bytes) = (0, 0, 0, 0);
    let builds = builds();
    assert_eq!(builds.len(), sizes().len() * Kernel::ALL.len());
    for b in builds {
        let ((name, d), kernel) = (&sizes()[b.size], b.kernel);
        let (storage, uniform) = buffers_per_stage(kernel, d);
        most_storage = most_storage.max(storage);
        most_uniform = most_uniform.max(uniform);
        let what = format!("{} at {name}", kernel.name());
        assert!(
            storage <= webgpu.max_storage_buffers_per_shader_stage,
            "{what}: {storage} storage buffers"
        );
        assert!(
            uniform <= webgpu.max_uniform_buffers_per_shader_stage,
            "{what}: {uniform} uniform buffers"
        );
        assert!(bindings::table(kernel).len() as u32 <= webgpu.max_bindings_per_bind_group);

        let figures = b.figures.as_ref().unwrap_or_else(|e| panic!("{what}: {e}"));
        // Every uniform, the parameters and the agents' settings included, as naga lays it out.
        for &bytes in &figures.uniform_bytes {
            most_uniform_bytes = most_uniform_bytes.max(bytes);
            assert!(
                u64::from(bytes) <= webgpu.max_uniform_buffer_binding_size,
                "{what}: a {bytes}-byte uniform"
            );
        }
        let wg = figures.workgroup_bytes;
        most_wg = most_wg.max(wg);
        assert!(
            wg <= webgpu.max_compute_workgroup_storage_size,
            "{what}: {wg} bytes of workgroup memory"
        );

        let [x, y, z] = figures.workgroup_size.unwrap();
        assert_eq!(x, kernel.workgroup_size(), "{what}");
        assert!(x <= webgpu.max_compute_workgroup_size_x, "{what}: {x} wide");
        assert!(
            x * y * z <= webgpu.max_compute_invocations_per_workgroup,
            "{what}: {} invocations",
            x * y * z
        );
    }
    // grad's blocks fill the workgroup memory exactly when a sample takes
    // 256 bytes (rays 6, hidden 5-6): the most any size can use.
    let full = ShaderDims {
        rays: 6,
        h1: 5,
        h2: 6,
        ..common::dims::odd_sizes()[0]
    };
    let (module, _) = parse(Kernel::Grad, &full).unwrap();
    let grad_wg: u32 = global_sizes(&module, naga::AddressSpace::WorkGroup)
        .iter()
        .sum();
    assert_eq!(grad_wg, gridnav::engine::shaders::GRAD_WORKGROUP_BYTES);
    assert_eq!(grad_wg, webgpu.max_compute_workgroup_storage_size);
    // Parameters move to storage past this size, so no network's can exceed it.
    assert!(
        u64::from(gridnav::engine::shaders::PARAMS_UNIFORM_BYTES)
            <= webgpu.max_uniform_buffer_binding_size
    );
    // docs/portability.md quotes these (cargo test --test portability -- --nocapture).
    eprintln!(
        "most per kernel: {most_storage} storage buffers, {most_uniform} uniform buffers, \
         a {most_uniform_bytes}-byte uniform, {most_wg} bytes of workgroup memory"
    );
    // The engine uses every storage slot WebGPU guarantees: one more binding
    // in the busiest kernel needs an adapter limit past the default.
    assert_eq!(most_storage, webgpu.max_storage_buffers_per_shader_stage);
    assert!(most_uniform <= 4, "{most_uniform} uniform buffers");
}

/// Dispatches wider than one dimension allows are split over y.
#[test]
fn workgroup_counts_split_within_the_per_dimension_limit() {
    let per_dim = wgpu::Limits::default().max_compute_workgroups_per_dimension;
    // The largest single dispatch: grad_reduce's one workgroup per agent and
    // gradient element, for the largest population of the largest network.
    let largest = sizes()
        .iter()
        .map(|(_, d)| d.agents as u64 * d.grad_row() as u64)
        .max()
        .unwrap();
    let million_envs = 1_000_000u64.div_ceil(64);
    for n in [1, per_dim - 1, per_dim, per_dim + 1, 2 * per_dim + 7]
        .into_iter()
        .map(u64::from)
        .chain([largest, million_envs])
    {
        let n = u32::try_from(n).expect("a dispatch count fits u32");
        let (x, y) = split_workgroups(n);
        assert!(x <= per_dim && y <= per_dim, "{n} -> ({x}, {y})");
        assert!(x as u64 * y as u64 >= n as u64, "{n} -> ({x}, {y})");
    }
}

/// The CPU backend, reporting WebGPU's default storage binding size and
/// checking every dispatch of what it runs against WebGPU's default limits.
struct WebGpuDefaults {
    inner: CpuEngine,
    /// Each buffer's size, as created.
    buffers: HashMap<BufferId, u64>,
    limits: wgpu::Limits,
    /// Dispatches checked so far, shared with the test.
    dispatches: Arc<AtomicUsize>,
}

impl WebGpuDefaults {
    fn new() -> Self {
        WebGpuDefaults {
            inner: CpuEngine::new(),
            buffers: HashMap::new(),
            limits: wgpu::Limits::default(),
            dispatches: Arc::default(),
        }
    }
}

impl Engine for WebGpuDefaults {
    fn create_buffer(
        &mut self,
        label: &str,
        bytes: u64,
        kind: BufferKind,
    ) -> gridnav::Result<BufferId> {
        let id = self.inner.create_buffer(label, bytes, kind)?;
        self.buffers.insert(id, bytes);
        Ok(id)
    }
    fn release(&mut self, buffer: BufferId) {
        self.buffers.remove(&buffer);
        self.inner.release(buffer)
    }
    fn run(&mut self, rec: &Recording) -> gridnav::Result<Downloads> {
        let l = &self.limits;
        for step in &rec.steps {
            let gridnav::engine::recording::Step::Dispatch {
                kernel,
                dims,
                workgroups,
                bindings,
            } = step
            else {
                continue;
            };
            self.dispatches.fetch_add(1, Ordering::Relaxed);
            let (x, y) = split_workgroups(*workgroups);
            assert!(
                x <= l.max_compute_workgroups_per_dimension
                    && y <= l.max_compute_workgroups_per_dimension,
                "{}: {workgroups} workgroups",
                kernel.name()
            );
            let (storage, uniform) = buffers_per_stage(*kernel, dims);
            assert!(
                storage <= l.max_storage_buffers_per_shader_stage
                    && uniform <= l.max_uniform_buffers_per_shader_stage,
                "{}: {storage} storage and {uniform} uniform buffers",
                kernel.name()
            );
            let table = bindings::table(*kernel);
            for (i, (id, slot)) in bindings.iter().zip(table).enumerate() {
                let bytes = self.buffers[id];
                // As the engine binds it: the parameters are a uniform while they fit one.
                let max = match slot.binding {
                    Binding::Uniform => l.max_uniform_buffer_binding_size,
                    Binding::Params if dims.params_in_uniform() => {
                        l.max_uniform_buffer_binding_size
                    }
                    _ => l.max_storage_buffer_binding_size,
                };
                assert!(
                    bytes <= max && bytes <= l.max_buffer_size,
                    "{} binding {i}: {bytes} bytes",
                    kernel.name()
                );
            }
        }
        self.inner.run(rec)
    }
    fn describe(&self) -> String {
        "the CPU backend within WebGPU's default limits".into()
    }
    fn max_storage_bytes(&self) -> u64 {
        self.limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size)
    }
    pass_to_inner!(profiling);
}

/// Every preset's run (and a population's) binds buffers and dispatches
/// workgroups within WebGPU's defaults: one update of each, on the CPU twins.
#[test]
fn preset_updates_stay_within_webgpu_default_limits() {
    let mut cfgs: Vec<(String, gridnav::config::Checked)> = gridnav::config::PRESETS
        .iter()
        .map(|(name, _, _)| {
            (
                format!("--preset {name}"),
                gridnav::config::Config::preset(name).unwrap(),
            )
        })
        .collect();
    cfgs.push((
        "a population of 3".into(),
        common::config_with(
            &[
                "population.agents=3",
                "train.num_envs=192",
                "train.rollout_len=16",
            ],
            &[],
        ),
    ));
    for (name, cfg) in cfgs {
        // One update is enough: every update records the same dispatches.
        let cfg = cfg.with_overrides(&["train.updates=1".into()]).unwrap();
        let engine = WebGpuDefaults::new();
        let dispatches = engine.dispatches.clone();
        gridnav::learn::trainer::check_fits(&cfg, &engine)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let mut trainer = gridnav::learn::trainer::Trainer::new(cfg, Box::new(engine))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        trainer.update().unwrap_or_else(|e| panic!("{name}: {e}"));
        assert!(
            dispatches.load(Ordering::Relaxed) > 0,
            "{name}: no dispatch was checked"
        );
    }
}

/// Past WebGPU's default 128 MiB storage binding, a run needs an adapter
/// that binds more (the device asks for the adapter's own limits), and on
/// one that does not, it is refused with the largest train.num_envs that fits.
#[test]
fn runs_past_the_default_storage_binding_are_refused_with_what_fits() {
    let cfg = common::config_with(&["train.num_envs=65536"], &[]);
    let engine = WebGpuDefaults::new();
    let err = gridnav::learn::trainer::check_fits(&cfg, &engine)
        .expect_err("65,536 envs x 128 steps of 12 observations exceed 128 MiB")
        .to_string();
    assert!(
        err.contains("the largest train.num_envs that fits"),
        "{err}"
    );
}

/// The fixture of scripts/test-validation.sh's self-check, run by it under
/// the Khronos validation layer (ignored otherwise): a SPIR-V module whose
/// ID bound is too small, handed to the driver through wgpu's passthrough,
/// so that the layer must print a validation error. The script fails unless
/// its error search finds that message, proving that the layer is loaded,
/// that it read the settings file and that the search matches its messages.
#[test]
#[ignore = "run by scripts/test-validation.sh under the validation layer"]
fn invalid_spirv_is_reported_by_the_validation_layer() {
    let layers = std::env::var("VK_INSTANCE_LAYERS").unwrap_or_default();
    assert!(
        layers.contains("VK_LAYER_KHRONOS_validation")
            && std::env::var_os("VK_LAYER_SETTINGS_PATH").is_some(),
        "run under scripts/test-validation.sh (VK_INSTANCE_LAYERS, VK_LAYER_SETTINGS_PATH)"
    );
    let req = gridnav::gpu::adapter::AdapterRequest {
        backend: gridnav::gpu::adapter::BackendChoice::Vulkan,
        ..Default::default()
    };
    let adapter = gridnav::gpu::adapter::select(&req)
        .unwrap()
        .expect("a Vulkan adapter")
        .adapter;
    assert!(
        adapter
            .features()
            .contains(wgpu::Features::PASSTHROUGH_SHADERS),
        "{} takes no passthrough shaders",
        adapter.get_info().name
    );
    let desc = wgpu::DeviceDescriptor {
        required_features: wgpu::Features::PASSTHROUGH_SHADERS,
        ..Default::default()
    };
    let (device, _queue) = pollster::block_on(adapter.request_device(&desc)).unwrap();
    let (module, info) = parse(Kernel::GaeLoop, &common::dims::odd_sizes()[0]).unwrap();
    let mut words = spv::write_vec(&module, &info, &spv::Options::default(), None).unwrap();
    // Word 3 of the header bounds every ID in the module; 2 is far too few.
    assert!(words[3] > 2);
    words[3] = 2;
    let passthrough = wgpu::ShaderModuleDescriptorPassthrough {
        entry_points: vec![wgpu::PassthroughShaderEntryPoint {
            name: "main".into(),
            workgroup_size: (Kernel::GaeLoop.workgroup_size(), 1, 1),
        }]
        .into(),
        spirv: Some(words.into()),
        ..Default::default()
    };
    // SAFETY: the module is only created, never built into a pipeline, so the
    // driver stores the words and does not compile them.
    let _module = unsafe { device.create_shader_module_passthrough(passthrough) };
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .expect("device idle");
}
