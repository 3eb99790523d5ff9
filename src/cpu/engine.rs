//! The CPU backend: buffers are plain word vectors and dispatches call the
//! kernels' CPU twins (multi-threaded over envs, blocks or entries), but for
//! `rollout`, `env_step` and `grad`, which run on the lane engine
//! ([`crate::cpu::lanes`]): the same bits, W envs at a time.

use crate::bail;
use crate::cpu::lanes::width::Width;
use crate::engine::contract::Ledger;
use crate::engine::recording::{BufferId, BufferKind, Downloads, Engine, Profile, Recording, Step};
use crate::error::{DeviceFault, Error, Result};

/// Serves kernels of any size: each dispatch names its own `ShaderDims`.
pub struct CpuEngine {
    /// The lane engine's width; None runs every kernel on its scalar twin.
    lanes: Option<Width>,
    /// Indexed like `buffers`: what the contract checks see of each.
    ledger: Ledger,
    buffers: Vec<Option<Vec<u32>>>,
    /// Dispatch wall times, while profiling.
    profile: Option<Profile>,
    /// A pool of its own (the bench's thread scaling); None: rayon's global pool.
    pool: Option<std::sync::Arc<rayon::ThreadPool>>,
}

impl Default for CpuEngine {
    fn default() -> Self {
        Self::with_lanes(Some(crate::cpu::lanes::preferred()))
    }
}

impl CpuEngine {
    /// The lane engine at the width that runs fastest here ([`crate::cpu::lanes::preferred`]).
    pub fn new() -> Self {
        Self::default()
    }

    /// Lanes at `lanes` (one of [`Width::available`]), or None: every kernel
    /// on its scalar twin (the reference the lane tests compare against).
    pub fn with_lanes(lanes: Option<Width>) -> Self {
        CpuEngine {
            lanes,
            ledger: Ledger::default(),
            buffers: Vec::new(),
            profile: None,
            pool: None,
        }
    }

    /// The lane engine on a pool of `threads` threads of its own.
    pub fn with_threads(threads: usize) -> Result<Self> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .map_err(|e| {
                Error::device(
                    DeviceFault::Unavailable,
                    format!("starting {threads} CPU threads: {e}"),
                )
            })?;
        Ok(CpuEngine {
            pool: Some(std::sync::Arc::new(pool)),
            ..Self::default()
        })
    }

    fn buffer_mut(&mut self, id: BufferId) -> Result<&mut Vec<u32>> {
        self.buffers
            .get_mut(id.0)
            .and_then(Option::as_mut)
            .ok_or_else(|| Error::input(format!("buffer {} was released", id.0)))
    }
}

impl Engine for CpuEngine {
    fn create_buffer(&mut self, label: &str, bytes: u64, kind: BufferKind) -> Result<BufferId> {
        // As WebGPU's guaranteed uniform binding size, so both engines refuse alike.
        if kind == BufferKind::Uniform && bytes > 65536 {
            return Err(Error::device(
                DeviceFault::Limit,
                format!("uniform buffer '{label}' of {bytes} bytes: uniforms hold at most 65536"),
            ));
        }
        let too_large = || {
            Error::device(
                DeviceFault::OutOfMemory,
                format!("buffer '{label}' of {bytes} bytes does not fit in memory"),
            )
        };
        let words = usize::try_from(bytes.div_ceil(16))
            .ok()
            .and_then(|w| w.checked_mul(4))
            .ok_or_else(too_large)?
            .max(4);
        let mut buf = Vec::new();
        buf.try_reserve_exact(words).map_err(|_| too_large())?;
        buf.resize(words, 0);
        self.buffers.push(Some(buf));
        let id = self.ledger.create(bytes, kind);
        debug_assert_eq!(id.0, self.buffers.len() - 1);
        Ok(id)
    }

    fn release(&mut self, buffer: BufferId) {
        if let Some(b) = self.buffers.get_mut(buffer.0) {
            *b = None;
        }
        self.ledger.release(buffer);
    }

    fn run(&mut self, rec: &Recording) -> Result<Downloads> {
        // Nothing runs unless every step keeps its contract.
        self.ledger.check(rec)?;
        let mut out = Vec::new();
        for step in &rec.steps {
            match step {
                Step::Upload { buffer, data } => {
                    let buf = self.buffer_mut(*buffer)?;
                    let bytes: &mut [u8] = bytemuck::cast_slice_mut(buf);
                    bytes[..data.len()].copy_from_slice(data);
                }
                Step::Copy { src, dst } => {
                    let from = std::mem::take(self.buffer_mut(*src)?);
                    let copied = self
                        .buffer_mut(*dst)
                        .map(|to| to[..from.len()].copy_from_slice(&from));
                    self.buffers[src.0] = Some(from);
                    copied?;
                }
                Step::Dispatch {
                    kernel,
                    dims,
                    workgroups: _,
                    bindings,
                } => {
                    let mut taken = Vec::with_capacity(bindings.len());
                    for id in bindings {
                        match self.buffers.get_mut(id.0).and_then(Option::take) {
                            Some(b) => taken.push((*id, b)),
                            None => {
                                for (id, b) in taken {
                                    self.buffers[id.0] = Some(b);
                                }
                                bail!(
                                    Input,
                                    "{}: buffer {} is bound twice or was released",
                                    kernel.name(),
                                    id.0
                                );
                            }
                        }
                    }
                    let views: Vec<&mut [u32]> =
                        taken.iter_mut().map(|(_, b)| b.as_mut_slice()).collect();
                    let start = std::time::Instant::now();
                    let lanes = self.lanes;
                    let go = move || {
                        let mut views = views;
                        crate::cpu::run_engine(*kernel, dims, &mut views, lanes)
                    };
                    match &self.pool {
                        Some(pool) => pool.install(go),
                        None => go(),
                    }
                    if let Some(p) = &mut self.profile {
                        p.add(*kernel, start.elapsed().as_secs_f64());
                    }
                    for (id, b) in taken {
                        self.buffers[id.0] = Some(b);
                    }
                }
                Step::Download { buffer } => {
                    let buf = self.buffer_mut(*buffer)?;
                    out.push((*buffer, bytemuck::cast_slice(buf).to_vec()));
                }
            }
        }
        Ok(Downloads::new(out))
    }

    fn describe(&self) -> String {
        let threads = match &self.pool {
            Some(p) => p.current_num_threads(),
            None => rayon::current_num_threads(),
        };
        format!("CPU backend ({threads} threads)")
    }

    fn max_storage_bytes(&self) -> u64 {
        u64::MAX
    }

    /// The twins give the same bits on any number of threads.
    fn results_id(&self) -> String {
        "CPU backend".into()
    }

    fn set_profiling(&mut self, on: bool) {
        self.profile = on.then(|| Profile {
            source: "cpu wall clock",
            kernels: Vec::new(),
        });
    }

    fn take_profile(&mut self) -> Profile {
        Profile::take_from(&mut self.profile)
    }
}
