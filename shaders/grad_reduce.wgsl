// Final reduce of the gradient: one workgroup per parameter (and loss
// statistic) sums that entry over all blocks' partial rows, in a fixed order.
// CPU twin: src/cpu/grad_reduce.rs.

// #import shared/types
// #import shared/layout

const REDUCE_THREADS: u32 = 64u;

@group(0) @binding(0) var<uniform> gradp: GradParams;
// [n_blocks][AGENT_P + N_STATS] per-block sums from the grad kernel.
@group(0) @binding(1) var<storage, read> partials: array<f32>;
// [AGENT_P + N_STATS] the minibatch gradient, then its loss statistics, written.
@group(0) @binding(2) var<storage, read_write> grad_out: array<f32>;

var<workgroup> sums: array<f32, REDUCE_THREADS>;

@compute @workgroup_size(64)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let e = linear_workgroup(wid, nwg);
    let j = lid.x;
    var acc = 0.0;
    if e < GRAD_ROW {
        for (var b = j; b < gradp.n_blocks; b += REDUCE_THREADS) {
            acc += partials[b * GRAD_ROW + e];
        }
    }
    sums[j] = acc;
    for (var stride = REDUCE_THREADS / 2u; stride > 0u; stride /= 2u) {
        workgroupBarrier();
        if j < stride {
            sums[j] += sums[j + stride];
        }
    }
    if j == 0u && e < GRAD_ROW {
        grad_out[e] = sums[0];
    }
}
