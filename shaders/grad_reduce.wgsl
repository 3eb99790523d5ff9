// Final reduce of the gradient: one workgroup per agent and parameter (and
// loss statistic) sums that entry over the agent's blocks' partial rows, in
// a fixed order.
// CPU twin: src/cpu/grad_reduce.rs.

// #import shared/types
// #import shared/layout

@group(0) @binding(0) var<uniform> gradp: GradParams;
// [K][n_blocks][GRAD_ROW] per-block sums from the grad kernel.
@group(0) @binding(1) var<storage, read> partials: array<f32>;
// [K][GRAD_ROW] each agent's minibatch gradient, then its loss statistics, written.
@group(0) @binding(2) var<storage, read_write> grad_out: array<f32>;

var<workgroup> sums: array<f32, REDUCE_THREADS>;

@compute @workgroup_size(REDUCE_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let wg = linear_workgroup(wid, nwg);
    let agent = wg / GRAD_ROW;
    let e = wg - agent * GRAD_ROW;
    let j = lid.x;
    let first = agent * gradp.n_blocks;
    var acc = 0.0;
    if agent < gradp.agents {
        for (var b = j; b < gradp.n_blocks; b += REDUCE_THREADS) {
            acc += partials[(first + b) * GRAD_ROW + e];
        }
    }
    sums[j] = acc;
    for (var stride = REDUCE_THREADS / 2u; stride > 0u; stride /= 2u) {
        workgroupBarrier();
        if j < stride {
            sums[j] += sums[j + stride];
        }
    }
    if j == 0u && agent < gradp.agents {
        grad_out[wg] = sums[0];
    }
}
