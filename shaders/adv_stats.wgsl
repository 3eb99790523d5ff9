// Mean and 1/(std + 1e-8) of each minibatch's advantages, for PPO's
// per-minibatch normalisation (std unbiased, as torch.std). One workgroup per
// agent and minibatch; sums in a fixed order. CPU twin: src/cpu/adv_stats.rs.

// #import shared/types
// #import shared/shuffle

@group(0) @binding(0) var<uniform> gradp: GradParams;
// [K] each agent's key of this epoch's sample order (shared/shuffle.wgsl):
// minibatch m is its positions [m * mb_size, (m + 1) * mb_size).
@group(0) @binding(1) var<storage, read> shuffle_keys: array<u32>;
// [T][N] (advantage, return).
@group(0) @binding(2) var<storage, read> adv_ret: array<vec2<f32>>;
// [K][minibatches] (mean, 1 / (std + 1e-8)), written.
@group(0) @binding(3) var<storage, read_write> adv_norm: array<vec2<f32>>;

var<workgroup> sums: array<f32, ADV_STATS_THREADS>;

// The [T][N] index of the sample at position i of the agent's order.
fn minibatch_sample(order: Shuffle, agent: u32, i: u32) -> u32 {
    return agent_sample(agent, shuffle_index(order, i), gradp.n_envs, gradp.envs_per_agent);
}

fn tree_sum(j: u32) -> f32 {
    for (var stride = ADV_STATS_THREADS / 2u; stride > 0u; stride /= 2u) {
        workgroupBarrier();
        if j < stride {
            sums[j] += sums[j + stride];
        }
    }
    workgroupBarrier();
    let total = sums[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(ADV_STATS_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let wg = linear_workgroup(wid, nwg);
    let agent = wg / gradp.minibatches;
    let m = wg - agent * gradp.minibatches;
    // Past 65535 workgroups the dispatch is split over y and rounded up.
    if agent >= gradp.agents {
        return;
    }
    let j = lid.x;
    let order = shuffle_new(shuffle_keys[agent], gradp.batch);
    let start = m * gradp.mb_size;
    var acc = 0.0;
    for (var i = j; i < gradp.mb_size; i += ADV_STATS_THREADS) {
        acc += adv_ret[minibatch_sample(order, agent, start + i)].x;
    }
    sums[j] = acc;
    let mean = tree_sum(j) * gradp.inv_mb;
    acc = 0.0;
    for (var i = j; i < gradp.mb_size; i += ADV_STATS_THREADS) {
        let d = adv_ret[minibatch_sample(order, agent, start + i)].x - mean;
        acc += d * d;
    }
    sums[j] = acc;
    let sq = tree_sum(j);
    if j == 0u {
        let var_unbiased = sq / f32(max(gradp.mb_size, 2u) - 1u);
        adv_norm[wg] = vec2<f32>(mean, 1.0 / (sqrt(var_unbiased) + 1e-8));
    }
}
