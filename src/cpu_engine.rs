//! The CPU backend: buffers are plain word vectors and dispatches call the
//! kernels' CPU twins (multi-threaded over envs, blocks or entries).

use crate::recording::{BufferId, BufferKind, Engine, Profile, Recording, Step};
use crate::shaders::ShaderDims;
use anyhow::{bail, Context};

pub struct CpuEngine {
    dims: ShaderDims,
    buffers: Vec<Option<Vec<u32>>>,
    /// Dispatch wall times, while profiling.
    profile: Option<Profile>,
}

impl CpuEngine {
    pub fn new(dims: ShaderDims) -> Self {
        CpuEngine {
            dims,
            buffers: Vec::new(),
            profile: None,
        }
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
        _label: &str,
        bytes: u64,
        _kind: BufferKind,
    ) -> anyhow::Result<BufferId> {
        let words = bytes.div_ceil(16) as usize * 4;
        self.buffers.push(Some(vec![0; words.max(4)]));
        Ok(BufferId(self.buffers.len() - 1))
    }

    fn release(&mut self, buffer: BufferId) {
        if let Some(b) = self.buffers.get_mut(buffer.0) {
            *b = None;
        }
    }

    fn run(&mut self, rec: &Recording) -> anyhow::Result<Vec<Vec<u8>>> {
        let mut out = Vec::new();
        for step in &rec.steps {
            match step {
                Step::Upload { buffer, data } => {
                    let buf = self.buffer_mut(*buffer)?;
                    let bytes: &mut [u8] = bytemuck::cast_slice_mut(buf);
                    if data.len() > bytes.len() {
                        bail!(
                            "upload of {} bytes into a {}-byte buffer",
                            data.len(),
                            bytes.len()
                        );
                    }
                    bytes[..data.len()].copy_from_slice(data);
                }
                Step::Dispatch {
                    kernel,
                    workgroups,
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
                    crate::cpu::dispatch(*kernel, &self.dims, *workgroups, &mut views);
                    if let Some(p) = &mut self.profile {
                        p.add(*kernel, start.elapsed().as_secs_f64());
                    }
                    for (id, b) in taken {
                        self.buffers[id.0] = Some(b);
                    }
                }
                Step::Download { buffer } => {
                    let buf = self.buffer_mut(*buffer)?;
                    out.push(bytemuck::cast_slice(buf).to_vec());
                }
            }
        }
        Ok(out)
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
