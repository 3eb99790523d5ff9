//! gridnav: massively parallel actor-critic training with Generalized
//! Advantage Estimation on 2D grid-navigation environments.
//!
//! Environments, the policy's forward pass, GAE and the loss gradients run
//! as WGSL compute shaders through wgpu ([`gpu::GpuEngine`]); every kernel
//! has a CPU twin in [`cpu`] that is both the tests' reference and a backend
//! of its own ([`cpu_engine::CpuEngine`]). The host runs Adam ([`adam`]).
//!
//! - [`config::Config`]: every setting, one doc line each.
//! - [`trainer::Trainer`]: one update at a time, returning [`metrics::Metrics`],
//!   for one agent or a population ([`population`]: K agents, sweeps).
//! - [`kernels`]: each kernel on its own from host slices, on either backend.
//! - [`tensorboard`]: a run's TensorBoard event files, one scalar per metric per update.

pub mod act;
pub mod adam;
pub mod atomic;
pub mod backend;
pub mod bench;
pub mod bench_learning;
pub mod bindings;
pub mod checkpoint;
pub mod config;
pub mod consts;
pub mod contract;
pub mod cpu;
pub mod cpu_engine;
pub mod dist;
pub mod evaluate;
pub mod gpu;
pub mod kernels;
pub mod layout;
pub mod mapfile;
pub mod metrics;
pub mod model;
pub mod plot;
pub mod population;
pub mod recording;
pub mod render;
pub mod run;
pub mod run_dir;
pub mod shaders;
pub mod tensorboard;
pub mod trainer;
pub mod vec_env;
