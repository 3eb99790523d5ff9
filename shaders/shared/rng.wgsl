// Counter-based random numbers: a PCG output hash chained over the key
// (seed, env, episode, step, draw). Nothing is carried between draws, so a draw
// depends only on its key: the same on every backend and for any split of
// envs into workgroups. CPU twin: src/cpu/rng.rs.

fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

fn rng_u32(seed: u32, env: u32, episode: u32, step: u32, draw: u32) -> u32 {
    return pcg_hash(pcg_hash(pcg_hash(pcg_hash(pcg_hash(seed) ^ env) ^ episode) ^ step) ^ draw);
}

// Uniform in [0, 1) with 24 bits: both the conversion and the scale are exact.
fn unit_f32(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}
