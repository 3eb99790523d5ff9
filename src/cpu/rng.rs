//! Twin of `shaders/shared/rng.wgsl`.

#[inline(always)]
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

/// WGSL: `pcg_hash4`.
pub fn pcg_hash4(v: [u32; 4]) -> [u32; 4] {
    v.map(pcg_hash)
}

#[inline(always)]
/// WGSL: `rng_key`, the chain up to the draw number.
pub fn rng_key(seed: u32, env: u32, episode: u32, step: u32) -> u32 {
    pcg_hash(pcg_hash(pcg_hash(pcg_hash(seed) ^ env) ^ episode) ^ step)
}

#[inline(always)]
pub fn rng_u32(seed: u32, env: u32, episode: u32, step: u32, draw: u32) -> u32 {
    pcg_hash(rng_key(seed, env, episode, step) ^ draw)
}

/// Uniform in [0, 1) with 24 bits: both the conversion and the scale are exact.
#[inline(always)]
pub fn unit_f32(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16777216.0)
}
