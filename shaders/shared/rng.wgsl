// Counter-based random numbers: a PCG output hash chained over the key
// (seed, env, episode, step, draw). Nothing is carried between draws, so a draw
// depends only on its key: the same on every backend and for any split of
// envs into workgroups. CPU twin: src/cpu/rng.rs.

fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// pcg_hash on four values at once.
fn pcg_hash4(v: vec4<u32>) -> vec4<u32> {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> vec4<u32>(28u)) + 4u)) ^ state) * 277803737u;
    return (word >> vec4<u32>(22u)) ^ word;
}

// The chain up to the draw number: draws that share (seed, env, episode, step)
// hash it once, and each draw is then pcg_hash(key ^ draw).
fn rng_key(seed: u32, env: u32, episode: u32, step: u32) -> u32 {
    return pcg_hash(pcg_hash(pcg_hash(pcg_hash(seed) ^ env) ^ episode) ^ step);
}

fn rng_u32(seed: u32, env: u32, episode: u32, step: u32, draw: u32) -> u32 {
    return pcg_hash(rng_key(seed, env, episode, step) ^ draw);
}

// Uniform in [0, 1) with 24 bits: both the conversion and the scale are exact.
fn unit_f32(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}

fn unit_f32x4(x: vec4<u32>) -> vec4<f32> {
    return vec4<f32>(x >> vec4<u32>(8u)) * (1.0 / 16777216.0);
}
