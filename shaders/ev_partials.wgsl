// Partial sums for the explained variance of the values: per workgroup,
// (sum y, sum y^2, sum e, sum e^2) with y the GAE return and e = y - value.
// Each agent has EV_GROUPS workgroups over its own samples, in the order a
// single-agent run would take them; the host adds each agent's rows in f64.
// CPU twin: src/cpu/ev_partials.rs.

// #import shared/types

@group(0) @binding(0) var<uniform> gaep: GaeParams;
// [T][N] values (and the rest of each transition).
@group(0) @binding(1) var<storage, read> transitions: array<Transition>;
// [T][N] (advantage, return).
@group(0) @binding(2) var<storage, read> adv_ret: array<vec2<f32>>;
// [K][EV_GROUPS] partial sums, written.
@group(0) @binding(3) var<storage, read_write> ev_out: array<vec4<f32>>;

var<workgroup> sums: array<vec4<f32>, EV_THREADS>;

@compute @workgroup_size(EV_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let wg = linear_workgroup(wid, nwg);
    let agent = wg / EV_GROUPS;
    let g = wg - agent * EV_GROUPS;
    // Past 65535 workgroups the dispatch is split over y and rounded up.
    if agent >= N_AGENTS {
        return;
    }
    let j = lid.x;
    let n = gaep.envs_per_agent * gaep.rollout_len;
    var acc = vec4<f32>(0.0);
    for (var i = g * EV_THREADS + j; i < n; i += EV_GROUPS * EV_THREADS) {
        let k = agent_sample(agent, i, gaep.n_envs, gaep.envs_per_agent);
        let y = adv_ret[k].y;
        let e = y - transitions[k].value;
        acc += vec4<f32>(y, y * y, e, e * e);
    }
    sums[j] = acc;
    for (var stride = EV_THREADS / 2u; stride > 0u; stride /= 2u) {
        workgroupBarrier();
        if j < stride {
            sums[j] += sums[j + stride];
        }
    }
    if j == 0u {
        ev_out[wg] = sums[0];
    }
}
