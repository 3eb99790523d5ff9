//! The wgpu backend: runs a [`Recording`] on a device and queue it is given.

pub mod adapter;

use crate::engine::bindings::{self, Binding};
use crate::engine::contract::Ledger;
use crate::engine::recording::{
    split_workgroups, BufferId, BufferKind, Downloads, Engine, Profile, Recording, Step,
};
use crate::engine::shaders::{Kernel, ShaderDims};
use crate::error::{DeviceFault, Error, Result};
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// A kernel's bind-group layout depends on its sizes only through where the
/// parameters sit ([`Binding::Params`]: a uniform when they fit one).
type LayoutKey = (Kernel, bool);

fn layout_key(kernel: Kernel, dims: &ShaderDims) -> LayoutKey {
    (kernel, dims.params_in_uniform())
}

pub struct GpuEngine {
    device: wgpu::Device,
    queue: wgpu::Queue,
    label: String,
    /// Built on first use, for every size a dispatch asks for.
    pipelines: HashMap<(Kernel, ShaderDims), wgpu::ComputePipeline>,
    layouts: HashMap<LayoutKey, wgpu::BindGroupLayout>,
    buffers: Vec<Option<wgpu::Buffer>>,
    /// Indexed like `buffers`: what the contract checks see of each.
    ledger: Ledger,
    staging: HashMap<(usize, usize), wgpu::Buffer>,
    bind_groups: HashMap<(LayoutKey, Vec<usize>), wgpu::BindGroup>,
    /// Errors wgpu reported outside an error scope, and device loss.
    fault: Arc<Mutex<Option<(DeviceFault, String)>>>,
    /// Dispatch times from timestamp queries, while profiling.
    profile: Option<Profile>,
    /// Query set, resolve buffer and readback buffer for `capacity` dispatches.
    timestamps: Option<Timestamps>,
    /// Keep naga's bounds checks and loop guards (off by default).
    runtime_checks: bool,
}

/// At most this many dispatches of one run are timed.
const MAX_TIMED_DISPATCHES: u32 = 1024;

struct Timestamps {
    capacity: u32,
    queries: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    readback: wgpu::Buffer,
}

impl GpuEngine {
    /// An engine on `device` and `queue`, which the caller chose (tests and
    /// benchmarks pick the adapter); `label` names it in logs. It runs
    /// kernels of any size: each dispatch names its own.
    pub fn new(device: wgpu::Device, queue: wgpu::Queue, label: String) -> Self {
        let fault = Arc::new(Mutex::new(None::<(DeviceFault, String)>));
        let f = fault.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            let kind = match e {
                wgpu::Error::OutOfMemory { .. } => DeviceFault::OutOfMemory,
                _ => DeviceFault::Failed,
            };
            f.lock()
                .unwrap()
                .get_or_insert_with(|| (kind, format!("wgpu error: {e}")));
        }));
        let f = fault.clone();
        device.set_device_lost_callback(move |reason, msg| {
            f.lock().unwrap().get_or_insert_with(|| {
                (
                    DeviceFault::Lost,
                    format!("GPU device lost ({reason:?}): {msg}"),
                )
            });
        });
        GpuEngine {
            device,
            queue,
            label,
            pipelines: HashMap::new(),
            layouts: HashMap::new(),
            buffers: Vec::new(),
            ledger: Ledger::default(),
            staging: HashMap::new(),
            bind_groups: HashMap::new(),
            fault,
            profile: None,
            timestamps: None,
            runtime_checks: std::env::var_os("GRIDNAV_SHADER_CHECKS").is_some_and(|v| v == "1"),
        }
    }

    /// Builds kernels with naga's bounds checks and loop guards (slower; for
    /// debugging a kernel and for the test that holds both builds equal).
    /// Applies to kernels not built yet.
    pub fn with_runtime_checks(mut self, on: bool) -> Self {
        self.runtime_checks = on;
        self.pipelines.clear();
        self
    }

    /// Query buffers for `n` dispatches, when profiling on an adapter with timestamp queries.
    fn timestamps_for(&mut self, n: u32) -> Option<&Timestamps> {
        let timing = self.profile.is_some()
            && self
                .device
                .features()
                .contains(wgpu::Features::TIMESTAMP_QUERY);
        if !timing || n == 0 {
            return None;
        }
        let n = n.min(MAX_TIMED_DISPATCHES);
        if self.timestamps.as_ref().is_none_or(|t| t.capacity < n) {
            let capacity = n.next_power_of_two();
            let bytes = 2 * capacity as u64 * 8;
            self.timestamps = Some(Timestamps {
                capacity,
                queries: self.device.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("dispatch times"),
                    ty: wgpu::QueryType::Timestamp,
                    count: 2 * capacity,
                }),
                resolve: self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamp resolve"),
                    size: bytes,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                readback: self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamp readback"),
                    size: bytes,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
            });
        }
        self.timestamps.as_ref()
    }

    fn check_fault(&self) -> Result<()> {
        match self.fault.lock().unwrap().as_ref() {
            Some((fault, msg)) => Err(Error::device(*fault, msg)),
            None => Ok(()),
        }
    }

    fn scoped<T>(&self, what: &str, f: impl FnOnce(&Self) -> T) -> Result<T> {
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f(self);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::device(DeviceFault::Failed, format!("{what}: {e}")));
        }
        self.check_fault()?;
        Ok(out)
    }

    fn layout(&mut self, kernel: Kernel, dims: &ShaderDims) -> Result<wgpu::BindGroupLayout> {
        let key = layout_key(kernel, dims);
        if let Some(l) = self.layouts.get(&key) {
            return Ok(l.clone());
        }
        let params_uniform = key.1;
        let entries: Vec<wgpu::BindGroupLayoutEntry> = bindings::table(kernel)
            .iter()
            .enumerate()
            .map(|(i, slot)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match slot.binding {
                        Binding::Uniform => wgpu::BufferBindingType::Uniform,
                        Binding::ReadOnly => wgpu::BufferBindingType::Storage { read_only: true },
                        Binding::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                        Binding::Params if params_uniform => wgpu::BufferBindingType::Uniform,
                        Binding::Params => wgpu::BufferBindingType::Storage { read_only: true },
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let layout = self.scoped(kernel.name(), |e| {
            e.device
                .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                    label: Some(kernel.name()),
                    entries: &entries,
                })
        })?;
        self.layouts.insert(key, layout.clone());
        Ok(layout)
    }

    fn pipeline(&mut self, kernel: Kernel, dims: &ShaderDims) -> Result<wgpu::ComputePipeline> {
        if let Some(p) = self.pipelines.get(&(kernel, *dims)) {
            return Ok(p.clone());
        }
        let layout = self.layout(kernel, dims)?;
        let p = self.scoped(kernel.name(), |e| e.build_pipeline(kernel, dims, &layout))?;
        self.pipelines.insert((kernel, *dims), p.clone());
        Ok(p)
    }

    fn build_pipeline(
        &self,
        kernel: Kernel,
        dims: &ShaderDims,
        layout: &wgpu::BindGroupLayout,
    ) -> wgpu::ComputePipeline {
        let source = kernel.source(dims);
        let desc = wgpu::ShaderModuleDescriptor {
            label: Some(kernel.name()),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        };
        let module = if self.runtime_checks {
            self.device.create_shader_module(desc)
        } else {
            // SAFETY: every index a kernel computes is bounded by its sizes
            // (`dims`, compiled in) and its uniforms, and every index it reads
            // from a buffer by what that buffer indexes: `Engine::run` checks
            // both against the buffers bound before anything runs
            // (crate::engine::contract); every loop is bounded by a constant or a
            // uniform. The tests hold every kernel against its CPU twin at odd
            // sizes, the rollout with and without naga's checks, and hand each
            // contract mismatched buffers. Removing the checks is worth 1.1-1.3x.
            unsafe {
                self.device
                    .create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked())
            }
        };
        let pipeline_layout = self
            .device
            .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(kernel.name()),
                bind_group_layouts: &[Some(layout)],
                immediate_size: 0,
            });
        self.device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(kernel.name()),
                layout: Some(&pipeline_layout),
                module: &module,
                entry_point: Some("main"),
                compilation_options: wgpu::PipelineCompilationOptions {
                    // Every kernel writes each element of its workgroup arrays
                    // before the barrier that precedes any read, so the zeroing
                    // is never observed. Where the backend must polyfill it (GL),
                    // it is a store per element ahead of the kernel, and it made
                    // llvmpipe's GL driver spend over a minute compiling grad.
                    zero_initialize_workgroup_memory: false,
                    ..Default::default()
                },
                cache: None,
            })
    }

    fn buffer(&self, id: BufferId) -> Result<&wgpu::Buffer> {
        self.buffers
            .get(id.0)
            .and_then(Option::as_ref)
            .ok_or_else(|| Error::input(format!("buffer {} was released", id.0)))
    }

    fn bind_group(
        &mut self,
        kernel: Kernel,
        dims: &ShaderDims,
        bindings: &[BufferId],
    ) -> Result<wgpu::BindGroup> {
        let key = (
            layout_key(kernel, dims),
            bindings.iter().map(|b| b.0).collect::<Vec<_>>(),
        );
        if let Some(bg) = self.bind_groups.get(&key) {
            return Ok(bg.clone());
        }
        let layout = self.layout(kernel, dims)?;
        let mut entries = Vec::with_capacity(bindings.len());
        for (i, id) in bindings.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: i as u32,
                resource: self.buffer(*id)?.as_entire_binding(),
            });
        }
        let bg = self.scoped(kernel.name(), |e| {
            e.device.create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(kernel.name()),
                layout: &layout,
                entries: &entries,
            })
        })?;
        self.bind_groups.insert(key, bg.clone());
        Ok(bg)
    }
}

impl Engine for GpuEngine {
    fn create_buffer(&mut self, label: &str, bytes: u64, kind: BufferKind) -> Result<BufferId> {
        let size = bytes.div_ceil(16).max(1) * 16;
        let limits = self.device.limits();
        let max = match kind {
            BufferKind::Uniform => limits.max_uniform_buffer_binding_size,
            BufferKind::Storage => limits.max_storage_buffer_binding_size,
        };
        if size > max {
            return Err(Error::device(
                DeviceFault::Limit,
                format!("buffer '{label}' needs {size} bytes, more than the {max} this adapter can bind"),
            ));
        }
        let usage = match kind {
            BufferKind::Uniform => wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            // Small storage buffers may also be bound as uniforms (the rollout's parameters).
            BufferKind::Storage if size <= limits.max_uniform_buffer_binding_size => {
                wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::UNIFORM
                    | wgpu::BufferUsages::COPY_DST
                    | wgpu::BufferUsages::COPY_SRC
            }
            BufferKind::Storage => {
                wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_DST
                    | wgpu::BufferUsages::COPY_SRC
            }
        };
        let buffer = self.scoped(label, |e| {
            e.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage,
                mapped_at_creation: false,
            })
        })?;
        self.buffers.push(Some(buffer));
        let id = self.ledger.create(bytes, kind);
        debug_assert_eq!(id.0, self.buffers.len() - 1);
        Ok(id)
    }

    fn release(&mut self, buffer: BufferId) {
        if let Some(slot) = self.buffers.get_mut(buffer.0) {
            if let Some(b) = slot.take() {
                b.destroy();
            }
        }
        self.ledger.release(buffer);
        self.bind_groups
            .retain(|(_, ids), _| !ids.contains(&buffer.0));
        self.staging.retain(|(id, _), _| *id != buffer.0);
    }

    fn run(&mut self, rec: &Recording) -> Result<Downloads> {
        self.check_fault()?;
        self.check_params_uniform(rec)?;
        // Nothing runs unless every step keeps its contract and every
        // pipeline and bind group it needs is built: past that point only a
        // lost device stops a run part way, and that error sticks.
        let checked = self.ledger.check_only(rec)?;
        let prepared = self.prepare(rec)?;
        self.ledger.commit(checked);
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let result = self.run_steps(rec, prepared);
        let scope_error = pollster::block_on(scope.pop());
        if let Some(e) = scope_error {
            return Err(Error::device(
                DeviceFault::Failed,
                format!("wgpu validation error: {e}"),
            ));
        }
        self.check_fault()?;
        result
    }

    fn describe(&self) -> String {
        self.label.clone()
    }

    fn set_profiling(&mut self, on: bool) {
        let source = if self
            .device
            .features()
            .contains(wgpu::Features::TIMESTAMP_QUERY)
        {
            "gpu timestamps"
        } else {
            "none"
        };
        self.profile = on.then(|| Profile {
            source,
            kernels: Vec::new(),
        });
    }

    fn take_profile(&mut self) -> Profile {
        Profile::take_from(&mut self.profile)
    }

    fn max_storage_bytes(&self) -> u64 {
        let l = self.device.limits();
        l.max_storage_buffer_binding_size.min(l.max_buffer_size)
    }
}

impl GpuEngine {
    /// Parameters bound as a uniform must sit in a buffer made to be one
    /// (storage buffers up to the adapter's uniform size are).
    fn check_params_uniform(&self, rec: &Recording) -> Result<()> {
        for step in &rec.steps {
            let Step::Dispatch {
                kernel,
                dims,
                bindings,
                ..
            } = step
            else {
                continue;
            };
            if !dims.params_in_uniform() {
                continue;
            }
            for (i, (id, slot)) in bindings.iter().zip(bindings::table(*kernel)).enumerate() {
                if slot.binding != Binding::Params {
                    continue;
                }
                if let Some(buf) = self.buffers.get(id.0).and_then(Option::as_ref) {
                    if !buf.usage().contains(wgpu::BufferUsages::UNIFORM) {
                        crate::bail!(
                            Input,
                            "{} binding {i} (params): a buffer of {} bytes cannot be bound as the uniform these kernel sizes read it from",
                            kernel.name(),
                            buf.size()
                        );
                    }
                }
            }
        }
        Ok(())
    }

    /// The pipeline and bind group of every dispatch of `rec`, in order.
    fn prepare(
        &mut self,
        rec: &Recording,
    ) -> Result<Vec<(wgpu::ComputePipeline, wgpu::BindGroup)>> {
        let mut out = Vec::new();
        for step in &rec.steps {
            if let Step::Dispatch {
                kernel,
                dims,
                bindings,
                ..
            } = step
            {
                let bg = self.bind_group(*kernel, dims, bindings)?;
                out.push((self.pipeline(*kernel, dims)?, bg));
            }
        }
        Ok(out)
    }

    fn run_steps(
        &mut self,
        rec: &Recording,
        prepared: Vec<(wgpu::ComputePipeline, wgpu::BindGroup)>,
    ) -> Result<Downloads> {
        let mut prepared = prepared.into_iter();
        let new_encoder = |d: &wgpu::Device| {
            d.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("gridnav"),
            })
        };
        let dispatches = rec
            .steps
            .iter()
            .filter(|s| matches!(s, Step::Dispatch { .. }))
            .count() as u32;
        let timer = self.timestamps_for(dispatches).map(|t| {
            (
                t.queries.clone(),
                t.resolve.clone(),
                t.readback.clone(),
                t.capacity,
            )
        });
        let mut timed: Vec<Kernel> = Vec::new();
        let mut encoder = new_encoder(&self.device);
        let mut encoded = false;
        let mut downloads: Vec<(usize, usize)> = Vec::new();
        for step in &rec.steps {
            match step {
                Step::Upload { buffer, data } => {
                    // write_buffer lands before the next submit's commands, so
                    // commands already encoded must go first.
                    if encoded {
                        let done = std::mem::replace(&mut encoder, new_encoder(&self.device));
                        self.queue.submit([done.finish()]);
                        encoded = false;
                    }
                    self.queue.write_buffer(self.buffer(*buffer)?, 0, data);
                }
                Step::Copy { src, dst } => {
                    let (src, dst) = (self.buffer(*src)?, self.buffer(*dst)?);
                    encoder.copy_buffer_to_buffer(src, 0, dst, 0, src.size());
                    encoded = true;
                }
                Step::Dispatch {
                    kernel, workgroups, ..
                } => {
                    let (pipeline, bg) = prepared.next().ok_or_else(|| {
                        Error::failed("a dispatch prepared for every one recorded")
                    })?;
                    let (x, y) = split_workgroups(*workgroups);
                    let i = timed.len() as u32;
                    let timestamp_writes = timer.as_ref().filter(|t| i < t.3).map(|t| {
                        timed.push(*kernel);
                        wgpu::ComputePassTimestampWrites {
                            query_set: &t.0,
                            beginning_of_pass_write_index: Some(2 * i),
                            end_of_pass_write_index: Some(2 * i + 1),
                        }
                    });
                    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
                        label: Some(kernel.name()),
                        timestamp_writes,
                    });
                    pass.set_pipeline(&pipeline);
                    pass.set_bind_group(0, &bg, &[]);
                    pass.dispatch_workgroups(x, y, 1);
                    drop(pass);
                    encoded = true;
                }
                Step::Download { buffer } => {
                    self.encode_download(&mut encoder, *buffer, &mut downloads)?;
                    encoded = true;
                }
            }
        }
        let times = timer
            .filter(|_| !timed.is_empty())
            .map(|(queries, resolve, readback, _)| {
                let n = 2 * timed.len() as u32;
                encoder.resolve_query_set(&queries, 0..n, &resolve, 0);
                encoder.copy_buffer_to_buffer(&resolve, 0, &readback, 0, n as u64 * 8);
                readback
            });
        self.queue.submit([encoder.finish()]);
        self.read_back(&downloads, times, &timed)
    }

    /// A copy of `buffer` into its staging buffer (the `nth` download of it
    /// in this recording has its own), to map after the submit.
    fn encode_download(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        buffer: BufferId,
        downloads: &mut Vec<(usize, usize)>,
    ) -> Result<()> {
        let nth = downloads.iter().filter(|(id, _)| *id == buffer.0).count();
        let src = self.buffer(buffer)?.clone();
        let staging = self
            .staging
            .entry((buffer.0, nth))
            .or_insert_with(|| {
                self.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("staging"),
                    size: src.size(),
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                })
            })
            .clone();
        encoder.copy_buffer_to_buffer(&src, 0, &staging, 0, src.size());
        downloads.push((buffer.0, nth));
        Ok(())
    }

    /// Waits for the submitted work, then reads every download (and the
    /// dispatch timestamps into the profile).
    fn read_back(
        &mut self,
        downloads: &[(usize, usize)],
        times: Option<wgpu::Buffer>,
        timed: &[Kernel],
    ) -> Result<Downloads> {
        let staged: Vec<wgpu::Buffer> = downloads.iter().map(|k| self.staging[k].clone()).collect();
        for b in staged.iter().chain(&times) {
            b.slice(..).map_async(wgpu::MapMode::Read, |_| {});
        }
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::device(DeviceFault::Lost, format!("waiting for the GPU: {e}")))?;
        let mut out = Vec::with_capacity(staged.len());
        for (b, (id, _)) in staged.iter().zip(downloads) {
            let bytes = b
                .slice(..)
                .get_mapped_range()
                .map_err(|e| {
                    Error::device(DeviceFault::Failed, format!("reading back a buffer: {e}"))
                })?
                .to_vec();
            b.unmap();
            out.push((BufferId(*id), bytes));
        }
        if let Some(readback) = times {
            let ticks: Vec<u64> = bytemuck::pod_collect_to_vec(
                &readback.slice(..).get_mapped_range().map_err(|e| {
                    Error::device(DeviceFault::Failed, format!("reading back timestamps: {e}"))
                })?[..timed.len() * 16],
            );
            readback.unmap();
            let period = self.queue.get_timestamp_period() as f64 * 1e-9;
            if let Some(p) = &mut self.profile {
                for (k, t) in timed.iter().zip(ticks.chunks(2)) {
                    p.add(*k, t[1].saturating_sub(t[0]) as f64 * period);
                }
            }
        }
        Ok(Downloads::new(out))
    }
}
