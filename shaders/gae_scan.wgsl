// GAE by a time-parallel reverse scan: one workgroup per env, each of its
// SCAN_THREADS invocations owns a contiguous chunk of steps. The affine maps
// f_t(x) = b_t + a_t x compose associatively, (a, b) o (a', b') = (a a', a b' + b),
// so chunks are folded, the folds scanned newest to oldest in workgroup
// memory (a fixed order), and each chunk replayed from its incoming value.
// Serves few envs with long T. CPU twin: src/cpu/gae_scan.rs.

// #import shared/types
// #import shared/gae

@group(0) @binding(0) var<uniform> gaep: GaeParams;
// [T][N] rewards, values, flags and truncation bootstrap values.
@group(0) @binding(1) var<storage, read> transitions: array<Transition>;
// [N] value after the last step.
@group(0) @binding(2) var<storage, read> last_value: array<f32>;
// [T][N] (advantage, return), written.
@group(0) @binding(3) var<storage, read_write> adv_ret: array<vec2<f32>>;
// [K] each agent's gamma and lambda (and its other settings).
@group(0) @binding(4) var<uniform> agents: array<AgentParams, N_AGENTS>;

var<workgroup> folds: array<vec2<f32>, SCAN_THREADS>;

@compute @workgroup_size(SCAN_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let env = linear_workgroup(wid, nwg);
    let j = lid.x;
    let chunk = (gaep.rollout_len + SCAN_THREADS - 1u) / SCAN_THREADS;
    let begin = min(j * chunk, gaep.rollout_len);
    let end = min(begin + chunk, gaep.rollout_len);
    let in_range = env < gaep.n_envs;
    // Fold this chunk: F = f_begin o ... o f_{end-1}.
    var fold = vec2<f32>(1.0, 0.0);
    if in_range {
        for (var t = end; t > begin; t--) {
            let ab = gae_coefficients(env, t - 1u);
            fold = vec2<f32>(ab.x * fold.x, ab.x * fold.y + ab.y);
        }
    }
    folds[j] = fold;
    workgroupBarrier();
    // Inclusive scan towards the oldest chunk: S_j = F_j o S_{j+1}.
    for (var d = 1u; d < SCAN_THREADS; d *= 2u) {
        var combined = folds[j];
        if j + d < SCAN_THREADS {
            let later = folds[j + d];
            combined = vec2<f32>(combined.x * later.x, combined.x * later.y + combined.y);
        }
        workgroupBarrier();
        folds[j] = combined;
        workgroupBarrier();
    }
    if !in_range {
        return;
    }
    // The advantage entering this chunk from the newer side is S_{j+1} applied to A_T = 0.
    var adv = 0.0;
    if j + 1u < SCAN_THREADS {
        adv = folds[j + 1u].y;
    }
    for (var t = end; t > begin; t--) {
        let ab = gae_coefficients(env, t - 1u);
        adv = ab.y + ab.x * adv;
        let i = (t - 1u) * gaep.n_envs + env;
        adv_ret[i] = vec2<f32>(adv, adv + transitions[i].value);
    }
}
