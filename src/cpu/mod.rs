//! CPU twins of every kernel, one module per shader with the same name, each
//! written to mirror its WGSL loop for loop. Together with [`dispatch`] they
//! form the CPU backend; the tests use them as the reference for the GPU.

// The twins index arrays in the WGSL's loop order on purpose.
#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

pub mod act;
pub mod adv_stats;
pub mod engine;
pub mod env;
pub mod env_reset;
pub mod env_step;
pub mod ev_partials;
pub mod gae;
pub mod gae_loop;
pub mod gae_scan;
pub mod grad;
pub mod grad_reduce;
pub mod gru;
pub mod gru_backward;
pub mod gru_forward;
pub mod lanes;
pub mod math;
pub mod mlp;
pub mod rng;
pub mod rollout;
pub mod shuffle;

use crate::engine::contract::{check_dispatch, Bound, Contents};
use crate::engine::shaders::{Kernel, ShaderDims};
use crate::error::Result;
use std::marker::PhantomData;

/// A buffer that parallel invocations write at disjoint indices, as a GPU
/// kernel writes its storage buffers: each invocation owns the indices it
/// writes (one env's column of a `[T][N]` buffer, say), so no two threads ever
/// touch the same element. Indexing is bounds-checked.
pub struct Shared<'a, T> {
    ptr: *mut T,
    len: usize,
    _life: PhantomData<&'a mut [T]>,
}

// SAFETY: see the type's doc: writers use disjoint indices, and nobody reads
// the buffer while the dispatch that writes it runs.
unsafe impl<T: Send> Sync for Shared<'_, T> {}
unsafe impl<T: Send> Send for Shared<'_, T> {}

impl<'a, T: Copy> Shared<'a, T> {
    pub fn new(slice: &'a mut [T]) -> Self {
        Shared {
            ptr: slice.as_mut_ptr(),
            len: slice.len(),
            _life: PhantomData,
        }
    }

    pub fn set(&self, i: usize, v: T) {
        assert!(i < self.len, "index {i} out of bounds ({})", self.len);
        // SAFETY: in bounds; disjoint per invocation (see the type's doc).
        unsafe { self.ptr.add(i).write(v) }
    }

    /// Writes `vals` at `start..start + vals.len()`, one bounds check for all.
    pub fn write(&self, start: usize, vals: &[T]) {
        assert!(
            start <= self.len && vals.len() <= self.len - start,
            "range {start}..{} out of bounds ({})",
            start + vals.len(),
            self.len
        );
        // SAFETY: in bounds; disjoint per invocation (see the type's doc).
        unsafe { std::ptr::copy_nonoverlapping(vals.as_ptr(), self.ptr.add(start), vals.len()) }
    }
}

/// Runs `kernel`, built for `dims`, over `workgroups` workgroups with
/// `bindings` in `@binding` order, after checking them against the kernel's
/// contract ([`crate::engine::contract::check_dispatch`]): a dispatch that would
/// index past a buffer, or whose workgroups do not cover its work, fails
/// before anything runs.
pub fn dispatch(
    kernel: Kernel,
    dims: &ShaderDims,
    workgroups: u32,
    bindings: &mut [&mut [u32]],
) -> Result<()> {
    let bound: Vec<Bound> = bindings
        .iter()
        .map(|b| Bound {
            bytes: b.len() as u64 * 4,
            kind: None,
            contents: Contents::Data(bytemuck::cast_slice(b)),
        })
        .collect();
    check_dispatch(kernel, dims, workgroups, &bound)?;
    run_checked(kernel, dims, bindings);
    Ok(())
}

/// [`run_checked`], with `rollout`, `env_step`, `grad` and `grad_reduce` on the lane engine at
/// `width` (None: on their scalar twins).
pub(crate) fn run_engine(
    kernel: Kernel,
    dims: &ShaderDims,
    bindings: &mut [&mut [u32]],
    width: Option<lanes::width::Width>,
) {
    match (kernel, width) {
        (Kernel::Rollout, Some(w)) => lanes::run_rollout(w, dims, bindings),
        (Kernel::EnvStep, Some(w)) => lanes::run_env_step(w, dims, bindings),
        (Kernel::AdvStats, Some(w)) => lanes::adv_stats::run(w, bindings),
        (Kernel::Grad, Some(w)) => lanes::grad::run_grad(w, dims, bindings),
        (Kernel::GradReduce, Some(_)) => lanes::grad_reduce::run(dims, bindings),
        _ => run_checked(kernel, dims, bindings),
    }
}

/// [`dispatch`] for bindings already checked (the CPU engine checks whole recordings).
pub(crate) fn run_checked(kernel: Kernel, dims: &ShaderDims, bindings: &mut [&mut [u32]]) {
    match kernel {
        Kernel::EnvReset => env_reset::run(dims, bindings),
        Kernel::EnvStep => env_step::run(dims, bindings),
        Kernel::Rollout => rollout::run(dims, bindings),
        Kernel::GaeLoop => gae_loop::run(bindings),
        Kernel::GaeScan => gae_scan::run(bindings),
        Kernel::AdvStats => adv_stats::run(bindings),
        Kernel::Grad => grad::run(dims, bindings),
        Kernel::GradReduce => grad_reduce::run(dims, bindings),
        Kernel::EvPartials => ev_partials::run(dims, bindings),
        Kernel::Act => act::run(dims, bindings),
        Kernel::GruForward => gru_forward::run(dims, bindings),
        Kernel::GruBackward => gru_backward::run(dims, bindings),
    }
}

/// A buffer's words as whole elements of `T` (buffers are rounded up to 16 bytes).
pub fn view<T: bytemuck::Pod>(words: &[u32]) -> &[T] {
    let bytes: &[u8] = bytemuck::cast_slice(words);
    let n = bytes.len() / std::mem::size_of::<T>();
    bytemuck::cast_slice(&bytes[..n * std::mem::size_of::<T>()])
}

/// Mutable [`view`].
pub fn view_mut<T: bytemuck::Pod>(words: &mut [u32]) -> &mut [T] {
    let bytes: &mut [u8] = bytemuck::cast_slice_mut(words);
    let n = bytes.len() / std::mem::size_of::<T>();
    bytemuck::cast_slice_mut(&mut bytes[..n * std::mem::size_of::<T>()])
}

/// A uniform buffer's struct.
pub fn uniform<T: bytemuck::Pod>(words: &[u32]) -> T {
    bytemuck::pod_read_unaligned(
        &bytemuck::cast_slice::<u32, u8>(words)[..std::mem::size_of::<T>()],
    )
}
