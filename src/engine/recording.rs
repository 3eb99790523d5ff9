//! An update recorded as a plain list of steps (upload, dispatch, download)
//! that either backend runs: [`crate::gpu::GpuEngine`] on a wgpu device, or
//! [`crate::cpu::engine::CpuEngine`] on the CPU twins.

use crate::bail;
use crate::engine::bindings::KernelCall;
use crate::engine::shaders::{Kernel, ShaderDims};
use crate::error::{Classify, Result};
use bytemuck::Pod;

pub use super::buffer::{BufferId, BufferKind};

#[derive(Clone, Debug)]
pub enum Step {
    /// Write `data` at the start of `buffer`.
    Upload { buffer: BufferId, data: Vec<u8> },
    /// Run `kernel`, built for `dims`, over `workgroups` workgroups with
    /// `bindings` in `@binding` order.
    Dispatch {
        kernel: Kernel,
        dims: ShaderDims,
        workgroups: u32,
        bindings: Vec<BufferId>,
    },
    /// Read the whole buffer back (into [`Downloads`], at this step's [`DownloadId`]).
    Download { buffer: BufferId },
    /// Copy all of storage buffer `src` to the start of storage buffer `dst` (at least as large).
    Copy { src: BufferId, dst: BufferId },
}

#[derive(Clone, Debug, Default)]
pub struct Recording {
    pub steps: Vec<Step>,
}

/// Where a download's bytes sit in the [`Downloads`] of the run of its recording.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DownloadId {
    /// Downloads before it in its recording.
    index: usize,
    buffer: BufferId,
}

/// What a run's downloads read back, in recording order; look one up by the
/// [`DownloadId`] that [`Recording::download`] gave.
#[derive(Debug, Default)]
pub struct Downloads {
    items: Vec<(BufferId, Option<Vec<u8>>)>,
}

impl Downloads {
    /// The bytes each download step read, in recording order (for engines).
    pub fn new(items: Vec<(BufferId, Vec<u8>)>) -> Self {
        Downloads {
            items: items.into_iter().map(|(b, d)| (b, Some(d))).collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The raw bytes of download `id` (the whole buffer, rounded up to 16 bytes).
    pub fn bytes(&self, id: DownloadId) -> Result<&[u8]> {
        match self.items.get(id.index) {
            Some((b, Some(bytes))) if *b == id.buffer => Ok(bytes),
            Some((b, None)) if *b == id.buffer => {
                bail!(
                    Input,
                    "download {} of buffer {} was already taken",
                    id.index,
                    b.0
                )
            }
            _ => bail!(
                Input,
                "download {} of buffer {} is not in this run's downloads",
                id.index,
                id.buffer.0
            ),
        }
    }

    /// The first `len` elements of download `id`.
    pub fn get<T: Pod>(&self, id: DownloadId, len: usize) -> Result<Vec<T>> {
        let bytes = self.bytes(id)?;
        let want = len
            .checked_mul(std::mem::size_of::<T>())
            .or_input("download length overflows")?;
        if bytes.len() < want {
            bail!(
                Input,
                "buffer {} read back {} bytes, fewer than {len} elements of {} bytes",
                id.buffer.0,
                bytes.len(),
                std::mem::size_of::<T>()
            );
        }
        Ok(bytemuck::pod_collect_to_vec(&bytes[..want]))
    }

    /// [`Downloads::get`], freeing the download's bytes.
    pub fn take<T: Pod>(&mut self, id: DownloadId, len: usize) -> Result<Vec<T>> {
        let out = self.get(id, len)?;
        self.items[id.index].1 = None;
        Ok(out)
    }
}

impl Recording {
    pub fn upload<T: Pod>(&mut self, buffer: BufferId, data: &[T]) {
        self.steps.push(Step::Upload {
            buffer,
            data: bytemuck::cast_slice(data).to_vec(),
        });
    }

    /// Runs a kernel, built for `dims`, over `workgroups` workgroups on the
    /// buffers of its bindings struct (`crate::engine::bindings`).
    pub fn dispatch(&mut self, dims: &ShaderDims, workgroups: u32, call: impl Into<KernelCall>) {
        let call = call.into();
        self.steps.push(Step::Dispatch {
            kernel: call.kernel(),
            dims: *dims,
            workgroups,
            bindings: call.buffers(),
        });
    }

    pub fn copy(&mut self, src: BufferId, dst: BufferId) {
        self.steps.push(Step::Copy { src, dst });
    }

    /// Reads `buffer` back when the recording runs; the id finds its bytes.
    pub fn download(&mut self, buffer: BufferId) -> DownloadId {
        let index = self
            .steps
            .iter()
            .filter(|s| matches!(s, Step::Download { .. }))
            .count();
        self.steps.push(Step::Download { buffer });
        DownloadId { index, buffer }
    }
}

/// A backend that owns buffers and runs recordings. One engine serves
/// kernels of any [`ShaderDims`]: each dispatch names its own, and pipelines
/// are built on first use and kept per (kernel, dims). `run` checks every
/// step against [`crate::engine::contract`] before any runs, and fails rather than
/// run a dispatch outside its buffers.
pub trait Engine: Send {
    /// A zeroed buffer of `bytes` bytes (rounded up to a multiple of 16).
    fn create_buffer(&mut self, label: &str, bytes: u64, kind: BufferKind) -> Result<BufferId>;
    /// Frees a buffer; its id must not be used again.
    fn release(&mut self, buffer: BufferId);
    /// Runs every step in order and returns what the downloads read.
    fn run(&mut self, rec: &Recording) -> Result<Downloads>;
    /// One line naming the backend and device, for logs and summaries.
    fn describe(&self) -> String;
    /// What the engine's results depend on: two engines with the same id
    /// compute the same bits (checkpoints record it for exact resumes).
    fn results_id(&self) -> String {
        self.describe()
    }
    /// The largest storage buffer this engine can bind, in bytes.
    fn max_storage_bytes(&self) -> u64;
    /// Starts (or stops) timing every dispatch of the runs that follow.
    fn set_profiling(&mut self, on: bool);
    /// The dispatch times gathered since profiling started or was last taken.
    fn take_profile(&mut self) -> Profile;
}

/// How long each kernel ran, summed over its dispatches.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Profile {
    /// How the times were taken: "gpu timestamps", "cpu wall clock", or
    /// "none" (an adapter without timestamp queries).
    pub source: &'static str,
    /// (kernel, seconds, dispatches), in first-seen order.
    pub kernels: Vec<(Kernel, f64, u32)>,
}

impl Profile {
    /// What profiling `slot` gathered, leaving it empty and still on ("none" when off).
    pub fn take_from(slot: &mut Option<Profile>) -> Profile {
        match slot {
            Some(p) => std::mem::replace(
                p,
                Profile {
                    source: p.source,
                    kernels: Vec::new(),
                },
            ),
            None => Profile {
                source: "none",
                kernels: Vec::new(),
            },
        }
    }

    pub fn add(&mut self, kernel: Kernel, seconds: f64) {
        match self.kernels.iter_mut().find(|k| k.0 == kernel) {
            Some(k) => {
                k.1 += seconds;
                k.2 += 1;
            }
            None => self.kernels.push((kernel, seconds, 1)),
        }
    }

    /// Seconds of `kernel`, 0 when it did not run.
    pub fn seconds(&self, kernel: Kernel) -> f64 {
        self.kernels
            .iter()
            .find(|k| k.0 == kernel)
            .map_or(0.0, |k| k.1)
    }

    /// Seconds of all kernels.
    pub fn total(&self) -> f64 {
        self.kernels.iter().map(|k| k.1).sum()
    }
}

/// Workgroup counts over x, then y, when one dimension's 65535 is not enough;
/// kernels rebuild the linear index with `linear_workgroup`.
pub fn split_workgroups(n: u32) -> (u32, u32) {
    if n <= 65535 {
        (n.max(1), 1)
    } else {
        (65535, n.div_ceil(65535))
    }
}
