//! The env layer: the environments as a caller drives them. It owns map
//! files ([`map_file`]), the vectorized env behind the Python package
//! ([`vec_env`]) and full-episode evaluation on the held-out suite
//! ([`evaluate`]). The dynamics themselves are kernels: WGSL in `shaders/`,
//! with their CPU twins in [`crate::cpu`].
//!
//! May import: [`crate::engine`], [`crate::config`], [`crate::cpu`].

pub mod evaluate;
pub mod map_file;
pub mod vec_env;
