//! The learning layer: one agent's (or a population's) training on an
//! engine. It owns the [`trainer::Trainer`] (ROLLOUT, ADVANTAGE, LEARN), Adam
//! on the host ([`adam`]), the networks' parameter layout and initialisation
//! ([`model`]), checkpoints ([`checkpoint`]) and batched inference
//! ([`act`]).
//!
//! May import: [`crate::engine`], [`crate::config`], [`crate::cpu`],
//! [`crate::env`], [`crate::out`], [`crate::dist`].

pub mod act;
pub mod adam;
pub mod checkpoint;
pub mod model;
pub mod trainer;
