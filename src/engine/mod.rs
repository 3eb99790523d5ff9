//! The engine layer: what the host and the kernels agree on, and nothing of
//! configs, networks or runs. It owns the [`Engine`] trait and the
//! [`Recording`] of steps either engine runs ([`recording`]), each kernel's
//! bindings ([`bindings`]), the dispatch contracts ([`contract`]), the
//! constants the WGSL shares ([`consts`]), the host twins of the WGSL structs
//! ([`layout`]), the shader sources and their dimensions ([`shaders`]), and
//! each kernel as a function of host slices ([`kernels`]).
//!
//! May import: nothing else of the crate. Everything above builds on it.

pub mod bindings;
pub mod buffer;
pub mod consts;
pub mod contract;
pub mod env_buffers;
pub mod kernels;
pub mod layout;
pub mod recording;
pub mod shaders;

pub use recording::{BufferId, BufferKind, DownloadId, Downloads, Engine, Recording, Step};
