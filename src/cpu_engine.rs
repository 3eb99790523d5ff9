//! The CPU backend: buffers are plain word vectors and dispatches call the
//! kernels' CPU twins (multi-threaded over envs, blocks or entries).

use crate::contract::Ledger;
use crate::recording::{BufferId, BufferKind, Downloads, Engine, Profile, Recording, Step};
use anyhow::Context;

/// Serves kernels of any size: each dispatch names its own `ShaderDims`.
#[derive(Default)]
pub struct CpuEngine {
    /// Indexed like `buffers`: what the contract checks see of each.
    ledger: Ledger,
    buffers: Vec<Option<Vec<u32>>>,
    /// Dispatch wall times, while profiling.
    profile: Option<Profile>,
}

impl CpuEngine {
    pub fn new() -> Self {
        Self::default()
    }

    fn buffer_mut(&mut self, id: BufferId) -> anyhow::Result<&mut Vec<u32>> {
        self.buffers
            .get_mut(id.0)
            .and_then(Option::as_mut)
            .with_context(|| format!("buffer {} was released", id.0))
    }
}

impl Engine for CpuEngine {
    fn create_buffer(
        &mut self,
        label: &str,
        bytes: u64,
        kind: BufferKind,
    ) -> anyhow::Result<BufferId> {
        // As WebGPU's guaranteed uniform binding size, so both engines refuse alike.
        if kind == BufferKind::Uniform && bytes > 65536 {
            anyhow::bail!("uniform buffer '{label}' of {bytes} bytes: uniforms hold at most 65536");
        }
        let too_large = || format!("buffer '{label}' of {bytes} bytes does not fit in memory");
        let words = usize::try_from(bytes.div_ceil(16))
            .ok()
            .and_then(|w| w.checked_mul(4))
            .with_context(too_large)?
            .max(4);
        let mut buf = Vec::new();
        buf.try_reserve_exact(words).ok().with_context(too_large)?;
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

    fn run(&mut self, rec: &Recording) -> anyhow::Result<Downloads> {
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
                                anyhow::bail!(
                                    "{}: buffer {} is bound twice or was released",
                                    kernel.name(),
                                    id.0
                                );
                            }
                        }
                    }
                    let mut views: Vec<&mut [u32]> =
                        taken.iter_mut().map(|(_, b)| b.as_mut_slice()).collect();
                    let start = std::time::Instant::now();
                    crate::cpu::run_checked(*kernel, dims, &mut views);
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
        format!("CPU backend ({} threads)", rayon::current_num_threads())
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
