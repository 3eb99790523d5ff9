//! The output layer: what gridnav writes for people and tools. It owns the
//! per-update [`metrics::Metrics`] record, TensorBoard event files
//! ([`tensorboard`]), PNG plots ([`plot`]), episode renders ([`render`]) and
//! the one atomic file writer ([`atomic`]).
//!
//! May import: [`crate::config`] only; it knows nothing of engines.

pub mod atomic;
pub mod metrics;
pub mod plot;
pub mod render;
pub mod tensorboard;
