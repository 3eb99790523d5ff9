// One GAE step as an affine map A_t = b_t + a_t * A_{t+1}
// (ADVANTAGE), with the gamma and lambda of the env's agent. Kernels that
// import this declare `gaep`, `transitions`, `last_value` and `agents`.
// CPU twin: src/cpu/gae.rs.

fn gae_coefficients(env: u32, t: u32) -> vec2<f32> {
    let tr = transitions[t * gaep.n_envs + env];
    let terminated = (tr.flags & FLAG_TERMINATED) != 0u;
    let truncated = (tr.flags & FLAG_TRUNCATED) != 0u;
    var next_value = 0.0;
    if truncated {
        next_value = select(0.0, tr.boot_value, gaep.bootstrap_truncation == 1u);
    } else if t + 1u == gaep.rollout_len {
        next_value = last_value[env];
    } else {
        next_value = transitions[(t + 1u) * gaep.n_envs + env].value;
    }
    if terminated {
        next_value = 0.0;
    }
    let agent = agents[env / gaep.envs_per_agent];
    let delta = tr.reward + agent.gamma * next_value - tr.value;
    let a = select(agent.gamma * agent.lambda, 0.0, terminated || truncated);
    return vec2<f32>(a, delta);
}
