// Gradient of the a2c or ppo loss over one minibatch (docs/performance.md,
// "The gradient's summation order"), for every agent of a population at
// once: agent k owns workgroups [k * n_blocks, (k + 1) * n_blocks). A
// workgroup takes GRAD_BLOCK samples in stages of GRAD_STAGE, as many as its
// workgroup memory holds: in stage k, invocations k * GRAD_STAGE + j recompute
// their sample's activations from the stored observation and backpropagate its
// loss into slot j; then every invocation carries its entries' sums through
// the stage's samples and back into the workgroup's partial row. Each entry is
// one chain over the block's samples in increasing order (fma for a weight, an
// add for a bias or a statistic, from +0), whatever GRAD_STAGE is.
// grad_reduce adds the rows. No float atomics, so results are bit-reproducible.
// CPU twin: src/cpu/grad.rs.

// #import shared/types
// #import shared/layout
// #import shared/mlp
// #import shared/shuffle

// Per sample in workgroup memory: activations [x | a1 | a2 | c1 | c2] and
// output gradients [d1 | d2 | dz | e1 | e2 | dv] (a = actor, c/e = critic).
const ACT_X: u32 = 0u;
const ACT_A1: u32 = OBS_DIM;
const ACT_A2: u32 = ACT_A1 + H1;
const ACT_C1: u32 = ACT_A2 + H2;
const ACT_C2: u32 = ACT_C1 + H1;
const ACT_STRIDE: u32 = ACT_C2 + H2;
const DEL_D1: u32 = 0u;
const DEL_D2: u32 = H1;
const DEL_DZ: u32 = DEL_D2 + H2;
const DEL_E1: u32 = DEL_DZ + N_ACT;
const DEL_E2: u32 = DEL_E1 + H1;
const DEL_DV: u32 = DEL_E2 + H2;
const DEL_STRIDE: u32 = DEL_DV + 1u;

@group(0) @binding(0) var<uniform> gradp: GradParams;
// [K][AGENT_P] parameters (uniform or storage, as in rollout.wgsl).
// #params 1
// [T][N][OBS_DIM] observations.
@group(0) @binding(2) var<storage, read> obs_buf: array<f32>;
// [T][N] action, old log-prob and old value.
@group(0) @binding(3) var<storage, read> transitions: array<Transition>;
// [T][N] (advantage, return).
@group(0) @binding(4) var<storage, read> adv_ret: array<vec2<f32>>;
// [K] each agent's key of this epoch's sample order (shared/shuffle.wgsl).
@group(0) @binding(5) var<storage, read> shuffle_keys: array<u32>;
// [K][minibatches] (mean, 1 / (std + 1e-8)) of the advantages.
@group(0) @binding(6) var<storage, read> adv_norm: array<vec2<f32>>;
// [K][n_blocks][GRAD_ROW] per-block sums, written.
@group(0) @binding(7) var<storage, read_write> partials: array<f32>;
// [K] each agent's clip range and loss coefficients.
@group(0) @binding(8) var<uniform> agents: array<AgentParams, N_AGENTS>;

var<workgroup> acts: array<f32, GRAD_STAGE * ACT_STRIDE>;
var<workgroup> dels: array<f32, GRAD_STAGE * DEL_STRIDE>;
var<workgroup> stats: array<f32, GRAD_STAGE * N_STATS>;

// A dense layer of slot j's activations in workgroup memory: acts[dst + o]
// = act(b_o + sum over i of W[o][i] acts[src + i]), each output the chain of
// shared/mlp.wgsl's trunk_forward, four outputs at a time. The activations
// stay in workgroup memory rather than private arrays: llvmpipe keeps a
// private array indexed by a loop variable in scratch memory, which made a
// 32-32 gradient four times slower per FLOP than a 24-24 one.
fn wg_dense(w: u32, b: u32, src: u32, n_in: u32, dst: u32, n_out: u32, relu: bool) {
    for (var o = 0u; o < n_out; o += 4u) {
        var acc = param4(b + o, 1u, o, n_out);
        for (var i = 0u; i < n_in; i++) {
            acc = fma(param4(w + o * n_in + i, n_in, o, n_out), vec4<f32>(acts[src + i]), acc);
        }
        if relu {
            acc = max(acc, vec4<f32>(0.0));
        }
        for (var c = 0u; c < min(4u, n_out - o); c++) {
            acts[dst + o + c] = acc[c];
        }
    }
}

// Forward and backward of one sample into slot j; its loss terms are already
// divided by the minibatch size.
fn sample_backward(j: u32, agent: u32, sample: u32) {
    let hp = agents[agent];
    let actor = agent * AGENT_P;
    let critic = actor + ACTOR_P;
    let tr = transitions[sample];
    let ar = adv_ret[sample];
    let a = j * ACT_STRIDE;
    let dl = j * DEL_STRIDE;
    for (var i = 0u; i < OBS_DIM; i++) {
        acts[a + ACT_X + i] = obs_buf[sample * OBS_DIM + i];
    }
    wg_dense(actor + L_W1, actor + L_B1, a + ACT_X, OBS_DIM, a + ACT_A1, H1, true);
    wg_dense(actor + L_W2, actor + L_B2, a + ACT_A1, H1, a + ACT_A2, H2, true);
    var logp: array<f32, N_ACT>;
    for (var o = 0u; o < N_ACT; o++) {
        var acc = param(actor + L_WH + N_ACT * H2 + o);
        for (var i = 0u; i < H2; i++) {
            acc = fma(param(actor + L_WH + o * H2 + i), acts[a + ACT_A2 + i], acc);
        }
        logp[o] = acc;
    }
    log_softmax(&logp);
    var entropy = 0.0;
    for (var k = 0u; k < N_ACT; k++) {
        entropy -= exp(logp[k]) * logp[k];
    }
    var adv = ar.x;
    if gradp.norm_adv == 1u {
        let nrm = adv_norm[agent * gradp.minibatches + gradp.mb_index];
        adv = (adv - nrm.x) * nrm.y;
    }
    // Kept inside the array for a caller's transitions with an action past
    // N_ACT (the module is built without bounds checks).
    let logp_a = logp[min(tr.action, N_ACT - 1u)];
    let log_ratio = logp_a - tr.logp;
    let ratio = exp(log_ratio);
    var g_logp = 0.0;
    var actor_loss = 0.0;
    if gradp.loss == LOSS_A2C {
        g_logp = -adv * gradp.inv_mb;
        actor_loss = -logp_a * adv;
    } else {
        let pg1 = -adv * ratio;
        let pg2 = -adv * clamp(ratio, 1.0 - hp.clip_coef, 1.0 + hp.clip_coef);
        g_logp = select(0.0, -adv * ratio * gradp.inv_mb, pg1 >= pg2);
        actor_loss = max(pg1, pg2);
    }
    stats[j * N_STATS + STAT_ACTOR_LOSS] = actor_loss * gradp.inv_mb;
    stats[j * N_STATS + STAT_ENTROPY] = entropy * gradp.inv_mb;
    stats[j * N_STATS + STAT_APPROX_KL] = ((ratio - 1.0) - log_ratio) * gradp.inv_mb;
    stats[j * N_STATS + STAT_CLIP_FRAC] = select(0.0, gradp.inv_mb, abs(ratio - 1.0) > hp.clip_coef);
    // d loss / d logits: policy term, then the entropy bonus -ent_coef * H.
    let ent_scale = hp.ent_coef * gradp.inv_mb;
    for (var k = 0u; k < N_ACT; k++) {
        let p = exp(logp[k]);
        let onehot = select(0.0, 1.0, k == tr.action);
        dels[dl + DEL_DZ + k] = g_logp * (onehot - p) + ent_scale * p * (logp[k] + entropy);
    }
    for (var i = 0u; i < H2; i++) {
        var acc = 0.0;
        for (var o = 0u; o < N_ACT; o++) {
            acc = fma(dels[dl + DEL_DZ + o], param(actor + L_WH + o * H2 + i), acc);
        }
        dels[dl + DEL_D2 + i] = select(0.0, acc, acts[a + ACT_A2 + i] > 0.0);
    }
    for (var i = 0u; i < H1; i++) {
        var acc = 0.0;
        for (var o = 0u; o < H2; o++) {
            acc = fma(dels[dl + DEL_D2 + o], param(actor + L_W2 + o * H1 + i), acc);
        }
        dels[dl + DEL_D1 + i] = select(0.0, acc, acts[a + ACT_A1 + i] > 0.0);
    }

    wg_dense(critic + L_W1, critic + L_B1, a + ACT_X, OBS_DIM, a + ACT_C1, H1, true);
    wg_dense(critic + L_W2, critic + L_B2, a + ACT_C1, H1, a + ACT_C2, H2, true);
    var v = param(critic + L_WH + H2);
    for (var i = 0u; i < H2; i++) {
        v = fma(param(critic + L_WH + i), acts[a + ACT_C2 + i], v);
    }
    var dv = 0.0;
    var critic_loss = 0.0;
    if gradp.loss == LOSS_A2C {
        critic_loss = (ar.y - v) * (ar.y - v);
        dv = -2.0 * (ar.y - v) * gradp.inv_mb;
    } else {
        let unclipped = (v - ar.y) * (v - ar.y);
        var clipped = unclipped;
        var vc = v;
        if gradp.clip_vloss == 1u {
            vc = tr.value + clamp(v - tr.value, -hp.clip_coef, hp.clip_coef);
            clipped = (vc - ar.y) * (vc - ar.y);
        }
        critic_loss = 0.5 * max(unclipped, clipped);
        // The larger term's derivative: inside the clip range the clipped
        // value is v up to rounding and its derivative passes the clamp
        // (bounds included, as torch.clamp's); outside it is 0.
        let inside = abs(v - tr.value) <= hp.clip_coef;
        let d_clipped = select(0.0, hp.vf_coef * (vc - ar.y) * gradp.inv_mb, inside);
        dv = select(d_clipped, hp.vf_coef * (v - ar.y) * gradp.inv_mb, unclipped >= clipped);
    }
    stats[j * N_STATS + STAT_CRITIC_LOSS] = critic_loss * gradp.inv_mb;
    dels[dl + DEL_DV] = dv;
    for (var i = 0u; i < H2; i++) {
        dels[dl + DEL_E2 + i] = select(0.0, dv * param(critic + L_WH + i), acts[a + ACT_C2 + i] > 0.0);
    }
    for (var i = 0u; i < H1; i++) {
        var acc = 0.0;
        for (var o = 0u; o < H2; o++) {
            acc = fma(dels[dl + DEL_E2 + o], param(critic + L_W2 + o * H1 + i), acc);
        }
        dels[dl + DEL_E1 + i] = select(0.0, acc, acts[a + ACT_C1 + i] > 0.0);
    }
}

// One layer's weight [n_out][n_in] then bias [n_out]: each entry's chain
// carried through the stage's n samples, from +0 in the first stage and from
// the row afterwards (an invocation reads back what it wrote). An invocation
// takes a tile of up to 4 weights of one output (o, i..i + 4), so each output
// gradient it loads from workgroup memory serves 4 chains; a bias is a tile of
// its own.
fn layer_grad(lid: u32, out: u32, n_out: u32, n_in: u32, del: u32, act: u32, first: bool, n: u32) {
    let tiles_per_row = (n_in + 3u) / 4u;
    for (var q = lid; q < n_out * (tiles_per_row + 1u); q += GRAD_THREADS) {
        if q < n_out * tiles_per_row {
            let o = q / tiles_per_row;
            let i = (q - o * tiles_per_row) * 4u;
            let w = min(4u, n_in - i);
            let at = out + o * n_in + i;
            var acc = vec4<f32>();
            if !first {
                for (var c = 0u; c < w; c++) {
                    acc[c] = partials[at + c];
                }
            }
            // Past n_in the tile reads the row's next activations (at the
            // store's end the last one again) and keeps what it computes from them.
            let end = GRAD_STAGE * ACT_STRIDE - 1u;
            for (var s = 0u; s < n; s++) {
                let d = dels[s * DEL_STRIDE + del + o];
                let a = s * ACT_STRIDE + act + i;
                let x = vec4<f32>(acts[a], acts[min(a + 1u, end)], acts[min(a + 2u, end)], acts[min(a + 3u, end)]);
                acc = fma(vec4<f32>(d), x, acc);
            }
            for (var c = 0u; c < w; c++) {
                partials[at + c] = acc[c];
            }
        } else {
            let o = q - n_out * tiles_per_row;
            var acc = 0.0;
            if !first {
                acc = partials[out + n_out * n_in + o];
            }
            for (var s = 0u; s < n; s++) {
                acc += dels[s * DEL_STRIDE + del + o];
            }
            partials[out + n_out * n_in + o] = acc;
        }
    }
}

@compute @workgroup_size(GRAD_THREADS)
fn main(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let block = linear_workgroup(wid, nwg);
    let agent = block / gradp.n_blocks;
    let j = lid.x;
    let first = (block - agent * gradp.n_blocks) * GRAD_BLOCK;
    // The block's samples: none past the minibatch, none for a workgroup past the agents.
    var count = 0u;
    if agent < gradp.agents && first < gradp.mb_size {
        count = min(GRAD_BLOCK, gradp.mb_size - first);
    }
    let row = block * GRAD_ROW;
    for (var stage = 0u; stage * GRAD_STAGE < count; stage++) {
        let s0 = stage * GRAD_STAGE;
        let n = min(GRAD_STAGE, count - s0);
        // Invocation j computes sample j, in its stage: none computes two, so
        // none runs more loop iterations than one sample takes.
        if j >= s0 && j < s0 + n {
            let i = shuffle_index(shuffle_new(shuffle_keys[agent], gradp.batch), gradp.mb_start + first + j);
            sample_backward(j - s0, agent, agent_sample(agent, i, gradp.n_envs, gradp.envs_per_agent));
        }
        workgroupBarrier();
        let f = stage == 0u;
        layer_grad(j, row + L_W1, H1, OBS_DIM, DEL_D1, ACT_X, f, n);
        layer_grad(j, row + L_W2, H2, H1, DEL_D2, ACT_A1, f, n);
        layer_grad(j, row + L_WH, N_ACT, H2, DEL_DZ, ACT_A2, f, n);
        layer_grad(j, row + ACTOR_P + L_W1, H1, OBS_DIM, DEL_E1, ACT_X, f, n);
        layer_grad(j, row + ACTOR_P + L_W2, H2, H1, DEL_E2, ACT_C1, f, n);
        layer_grad(j, row + ACTOR_P + L_WH, 1u, H2, DEL_DV, ACT_C2, f, n);
        for (var k = j; k < N_STATS; k += GRAD_THREADS) {
            var acc = 0.0;
            if !f {
                acc = partials[row + AGENT_P + k];
            }
            for (var s = 0u; s < n; s++) {
                acc += stats[s * N_STATS + k];
            }
            partials[row + AGENT_P + k] = acc;
        }
        workgroupBarrier();
    }
}
