//! gridnav: massively parallel actor-critic training with Generalized
//! Advantage Estimation on 2D grid-navigation environments.
//!
//! Environments, the policy's forward pass, GAE and the loss gradients run
//! as WGSL compute shaders through wgpu ([`gpu::GpuEngine`]); every kernel
//! has a CPU twin in [`cpu`] that is both the tests' reference and an engine
//! of its own ([`cpu::engine::CpuEngine`]). The host runs Adam
//! ([`learn::adam`]).
//!
//! The crate is built in layers, each a folder; a layer imports only the
//! layers below it (tests/layers.rs holds the tree to that), lowest first:
//!
//! | layer | owns |
//! | --- | --- |
//! | [`error`] | the one [`Error`] type and its classes |
//! | [`engine`] | the engine trait, recordings, kernel bindings and contracts, shader dims |
//! | [`config`] | every setting, presets, sweeps, validation |
//! | [`cpu`], [`gpu`] | the two engines: CPU twins and lanes; wgpu |
//! | [`device`], [`mod@env`], [`out`] | opening an engine; map files, the vector env, evaluation; metrics, TensorBoard, plots, renders |
//! | [`dist`] | one agent over shards and MPI ranks |
//! | [`learn`] | the trainer, Adam, networks, checkpoints, inference |
//! | [`run`] | a training run and its directory, resume, populations |
//! | [`mod@bench`] | throughput and learning benchmarks |
//!
//! The command-line tool (`src/main.rs`, `src/cli/`) sits on top.

pub mod bench;
pub mod config;
pub mod cpu;
pub mod device;
pub mod dist;
pub mod engine;
pub mod env;
pub mod error;
pub mod gpu;
pub mod learn;
pub mod out;
pub mod run;

pub use error::{Error, ErrorKind, Result};

/// The README's Rust examples, compiled as doc-tests so they cannot rot.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
pub struct ReadmeExamples;

/// Every page of docs/, compiled as doc-tests: a Rust block on any page is
/// checked like the README's (`tests/docs/` holds the list complete).
#[cfg(doctest)]
pub mod doc_pages {
    #[doc = include_str!("../docs/architecture.md")]
    pub struct Architecture;
    #[doc = include_str!("../docs/cli.md")]
    pub struct Cli;
    #[doc = include_str!("../docs/configuration.md")]
    pub struct Configuration;
    #[doc = include_str!("../docs/distributed.md")]
    pub struct Distributed;
    #[doc = include_str!("../docs/environment.md")]
    pub struct Environment;
    #[doc = include_str!("../docs/getting-started.md")]
    pub struct GettingStarted;
    #[doc = include_str!("../docs/paper.md")]
    pub struct Paper;
    #[doc = include_str!("../docs/performance.md")]
    pub struct Performance;
    #[doc = include_str!("../docs/populations.md")]
    pub struct Populations;
    #[doc = include_str!("../docs/portability.md")]
    pub struct Portability;
    #[doc = include_str!("../docs/python.md")]
    pub struct Python;
    #[doc = include_str!("../docs/runs.md")]
    pub struct Runs;
    #[doc = include_str!("../docs/testing.md")]
    pub struct Testing;
    #[doc = include_str!("../docs/training.md")]
    pub struct Training;
    #[doc = include_str!("../docs/troubleshooting.md")]
    pub struct Troubleshooting;
    #[doc = include_str!("../docs/tuning.md")]
    pub struct Tuning;
}
