//! Loss gradients: the CPU twin against central finite differences of an
//! independent f64 loss, and the GPU kernel against the twin, for both losses.

mod common;
use common::*;
use gridnav::cpu::shuffle::Shuffle;
use gridnav::engine::consts::{
    LOSS_A2C, LOSS_PPO, N_STATS, STAT_ACTOR_LOSS, STAT_CRITIC_LOSS, STAT_ENTROPY,
};
use gridnav::engine::kernels::{self, GradBatch};
use gridnav::engine::layout::*;
use gridnav::engine::shaders::ShaderDims;
use gridnav::learn::model::tensors;

const DIMS: ShaderDims = ShaderDims {
    rays: 3,
    h1: 5,
    h2: 6,
    n_actions: 4,
    map_w: 8,
    map_h: 8,
    maze: false,
    turtlebot: false,
    target_shown: 0,
    agents: 1,
};

/// The clip range and loss coefficients of the single-agent tests.
const AGENT: AgentParams = AgentParams {
    seed: 0,
    gamma: 0.99,
    lambda: 0.95,
    clip_coef: 0.2,
    vf_coef: 0.5,
    ent_coef: 0.05,
    progress: 1.0,
    step_cost: 0.01,
    collision: 0.1,
    goal: 10.0,
    _pad0: 0,
    _pad1: 0,
};

struct Data {
    params: Vec<f32>,
    agents: Vec<AgentParams>,
    obs: Vec<f32>,
    transitions: Vec<Transition>,
    adv_ret: Vec<[f32; 2]>,
    /// The key of the epoch's sample order, and that order (position i holds
    /// sample `order[i]`: the batch is one step of `batch` envs).
    key: u32,
    order: Vec<u32>,
}

fn data(batch: usize, seed: u64) -> Data {
    data_for(&DIMS, batch, seed)
}

/// [`data`] for the network of `d`.
fn data_for(d: &ShaderDims, batch: usize, seed: u64) -> Data {
    let mut rng = TestRng::new(seed);
    let od = d.obs_dim() as usize;
    let params = (0..d.agent_params())
        .map(|_| rng.range(-0.8, 0.8))
        .collect();
    let obs = (0..batch * od).map(|_| rng.range(0.0, 1.0)).collect();
    let transitions = (0..batch)
        .map(|_| Transition {
            action: rng.below(4),
            // Old log-probs and values away from the current ones, so some ratios and values clip.
            logp: rng.range(-2.5, -0.5),
            value: rng.range(-1.0, 1.0),
            reward: 0.0,
            flags: 0,
            boot_value: 0.0,
        })
        .collect();
    let adv_ret = (0..batch)
        .map(|_| [rng.range(-2.0, 2.0), rng.range(-2.0, 2.0)])
        .collect();
    let key = rng.below(u32::MAX);
    Data {
        params,
        agents: vec![AGENT],
        obs,
        transitions,
        adv_ret,
        key,
        order: Shuffle::new(key, batch as u32).order(),
    }
}

/// Minibatch `mb_index` of `mb_size` of a batch of 100, one step of 100 envs.
fn grad_params(loss: u32, mb_index: u32, mb_size: u32) -> GradParams {
    GradParams {
        agents: 1,
        mb_start: mb_index * mb_size,
        mb_size,
        mb_index,
        n_blocks: mb_size.div_ceil(DIMS.grad_block()),
        loss,
        norm_adv: (loss == LOSS_PPO) as u32,
        clip_vloss: (loss == LOSS_PPO) as u32,
        inv_mb: 1.0 / mb_size as f32,
        batch: 100,
        minibatches: 100 / mb_size,
        n_envs: 100,
        envs_per_agent: 100,
        _pad0: 0,
        _pad1: 0,
    }
}

/// Forward of one network in f64: returns the head's outputs.
fn forward(p: &[f64], net: &str, x: &[f64]) -> Vec<f64> {
    let ts = tensors(&DIMS);
    let get = |name: &str| {
        ts.iter()
            .find(|t| t.name == format!("{net}.{name}"))
            .unwrap()
            .clone()
    };
    let mut a: Vec<f64> = x.to_vec();
    for (k, layer) in ["0", "2", "4"].iter().enumerate() {
        let w = get(&format!("{layer}.weight"));
        let b = get(&format!("{layer}.bias"));
        let (o, i) = (w.shape[0], w.shape[1]);
        let mut out = vec![0.0; o];
        for r in 0..o {
            let mut acc = p[b.offset + r];
            for c in 0..i {
                acc += p[w.offset + r * i + c] * a[c];
            }
            out[r] = if k < 2 { acc.max(0.0) } else { acc };
        }
        a = out;
    }
    a
}

/// The minibatch loss as CleanRL writes it (ppo) or as the paper states it (a2c), in f64.
fn loss(p: &[f64], d: &Data, g: &GradParams) -> f64 {
    let hp = d.agents[0];
    let od = DIMS.obs_dim() as usize;
    let idx: Vec<usize> = (0..g.mb_size as usize)
        .map(|i| d.order[g.mb_start as usize + i] as usize)
        .collect();
    let advs: Vec<f64> = idx.iter().map(|&s| d.adv_ret[s][0] as f64).collect();
    let m = advs.len() as f64;
    let mean = advs.iter().sum::<f64>() / m;
    let std = (advs.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / (m - 1.0)).sqrt();
    let (mut pg, mut vl, mut ent) = (0.0, 0.0, 0.0);
    for (k, &s) in idx.iter().enumerate() {
        let x: Vec<f64> = d.obs[s * od..(s + 1) * od]
            .iter()
            .map(|&v| v as f64)
            .collect();
        let z = forward(p, "actor", &x);
        let mx = z.iter().cloned().fold(f64::MIN, f64::max);
        let lse = mx + z.iter().map(|v| (v - mx).exp()).sum::<f64>().ln();
        let logp: Vec<f64> = z.iter().map(|v| v - lse).collect();
        ent += -logp.iter().map(|l| l.exp() * l).sum::<f64>();
        let tr = &d.transitions[s];
        let v = forward(p, "critic", &x)[0];
        let ret = d.adv_ret[s][1] as f64;
        if g.loss == LOSS_A2C {
            pg += -logp[tr.action as usize] * advs[k];
            vl += (ret - v).powi(2);
        } else {
            let a = (advs[k] - mean) / (std + 1e-8);
            let ratio = (logp[tr.action as usize] - tr.logp as f64).exp();
            let c = hp.clip_coef as f64;
            pg += (-a * ratio).max(-a * ratio.clamp(1.0 - c, 1.0 + c));
            let old = tr.value as f64;
            let vc = old + (v - old).clamp(-c, c);
            vl += 0.5 * (v - ret).powi(2).max((vc - ret).powi(2));
        }
    }
    let (pg, vl, ent) = (pg / m, vl / m, ent / m);
    if g.loss == LOSS_A2C {
        pg + vl - hp.ent_coef as f64 * ent
    } else {
        pg - hp.ent_coef as f64 * ent + hp.vf_coef as f64 * vl
    }
}

fn batch(d: &Data) -> GradBatch<'_> {
    GradBatch {
        params: &d.params,
        agents: &d.agents,
        obs: &d.obs,
        transitions: &d.transitions,
        adv_ret: &d.adv_ret,
        shuffle_keys: std::slice::from_ref(&d.key),
    }
}

fn adv_norm(
    engine: &mut dyn gridnav::engine::recording::Engine,
    d: &Data,
    g: &GradParams,
) -> Vec<[f32; 2]> {
    kernels::adv_stats(engine, &DIMS, g, &[d.key], &d.adv_ret).unwrap()
}

#[test]
fn adv_stats_match_direct_mean_and_std() {
    let d = data(100, 7);
    let g = grad_params(LOSS_PPO, 1, 37);
    let norms = adv_norm(&mut *cpu(), &d, &g);
    assert_eq!(norms.len(), 2, "two minibatches of 37 in 100");
    let got = norms[1];
    let advs: Vec<f64> = (0..37)
        .map(|i| d.adv_ret[d.order[37 + i] as usize][0] as f64)
        .collect();
    let mean = advs.iter().sum::<f64>() / 37.0;
    let std = (advs.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / 36.0).sqrt();
    assert!(
        close(got[0], mean as f32, 1e-5),
        "mean {} vs {mean}",
        got[0]
    );
    assert!(
        close(got[1], (1.0 / (std + 1e-8)) as f32, 1e-5),
        "1/std {} vs {}",
        got[1],
        1.0 / std
    );
    let gpu_norms = adv_norm(&mut *gpu(), &d, &g);
    let flat = |v: &[[f32; 2]]| v.iter().flatten().copied().collect::<Vec<f32>>();
    assert_close(
        "adv_stats gpu vs cpu",
        &flat(&gpu_norms),
        &flat(&norms),
        1e-5,
    );
}

#[test]
fn cpu_gradient_matches_finite_differences() {
    for (loss_kind, seed) in [(LOSS_A2C, 1), (LOSS_PPO, 2), (LOSS_PPO, 3)] {
        let d = data(100, seed);
        let g = grad_params(loss_kind, 1, 37);
        let mut e = cpu();
        let norm = adv_norm(&mut *e, &d, &g);
        let got = kernels::grad(&mut *e, &DIMS, &g, &batch(&d), &norm).unwrap();
        let p64: Vec<f64> = d.params.iter().map(|&v| v as f64).collect();
        let h = 1e-6;
        let n = DIMS.agent_params() as usize;
        let mut worst = 0.0f64;
        for i in 0..n {
            let (mut up, mut down) = (p64.clone(), p64.clone());
            up[i] += h;
            down[i] -= h;
            let fd = (loss(&up, &d, &g) - loss(&down, &d, &g)) / (2.0 * h);
            let err = (got[i] as f64 - fd).abs() / fd.abs().max(1.0);
            worst = worst.max(err);
            assert!(
                err < 1e-4,
                "loss {loss_kind} seed {seed}: d/dp[{i}] = {} but finite differences give {fd}",
                got[i]
            );
        }
        // The gradient is not trivially zero.
        assert!(got[..n].iter().map(|g| g.abs()).sum::<f32>() > 1e-2);
        eprintln!("loss {loss_kind} seed {seed}: worst relative error {worst:e}");
    }
}

#[test]
fn loss_statistics_match_reference() {
    let d = data(100, 9);
    let g = grad_params(LOSS_A2C, 0, 64);
    let got = kernels::grad(&mut *cpu(), &DIMS, &g, &batch(&d), &[]).unwrap();
    let stats = &got[DIMS.agent_params() as usize..];
    assert_eq!(stats.len(), N_STATS);
    // With ent_coef = 0 the a2c loss is actor + critic; recompute both from the f64 loss.
    let d0 = Data {
        agents: vec![AgentParams {
            ent_coef: 0.0,
            ..AGENT
        }],
        ..data(100, 9)
    };
    let p64: Vec<f64> = d.params.iter().map(|&v| v as f64).collect();
    let total = loss(&p64, &d0, &g);
    assert!(
        close(
            stats[STAT_ACTOR_LOSS] + stats[STAT_CRITIC_LOSS],
            total as f32,
            1e-5
        ),
        "{stats:?} vs {total}"
    );
    assert!(stats[STAT_ENTROPY] > 0.0 && stats[STAT_ENTROPY] <= 4f32.ln() + 1e-6);
}

/// A population's gradient: K agents, each with its own parameters, clip
/// range, coefficients, sample order and advantage normalisation, in one
/// dispatch; agent k's row must be exactly what a one-agent call gives.
fn check_population_gradient(engine: &mut dyn gridnav::engine::recording::Engine, what: &str) {
    const K: usize = 3;
    let dk = ShaderDims {
        agents: K as u32,
        ..DIMS
    };
    let p = DIMS.agent_params() as usize;
    let (batch_k, mb) = (100usize, 30u32);
    let each: Vec<Data> = (0..K).map(|k| data(batch_k, 20 + k as u64)).collect();
    // The agents' samples side by side: one step of K blocks of 100 envs.
    let mut all_data = Data {
        params: Vec::new(),
        agents: Vec::new(),
        obs: Vec::new(),
        transitions: Vec::new(),
        adv_ret: Vec::new(),
        key: 0,
        order: Vec::new(),
    };
    let mut keys = Vec::new();
    for (k, d) in each.iter().enumerate() {
        all_data.params.extend_from_slice(&d.params);
        all_data.obs.extend_from_slice(&d.obs);
        all_data.transitions.extend_from_slice(&d.transitions);
        all_data.adv_ret.extend_from_slice(&d.adv_ret);
        all_data.agents.push(AgentParams {
            clip_coef: 0.1 + 0.1 * k as f32,
            vf_coef: 0.25 * (k + 1) as f32,
            ent_coef: 0.02 * k as f32,
            ..AGENT
        });
        keys.push(d.key);
    }
    let d = &all_data;
    for loss_kind in [LOSS_A2C, LOSS_PPO] {
        let g = GradParams {
            agents: K as u32,
            n_envs: (K * batch_k) as u32,
            ..grad_params(loss_kind, 1, mb)
        };
        let norm = kernels::adv_stats(engine, &dk, &g, &keys, &d.adv_ret).unwrap();
        assert_eq!(norm.len(), K * 3);
        let b = GradBatch {
            shuffle_keys: &keys,
            ..batch(d)
        };
        let all = kernels::grad(engine, &dk, &g, &b, &norm).unwrap();
        let row = DIMS.grad_row();
        assert_eq!(all.len(), K * row);
        for k in 0..K {
            // Agent k alone, on its own 100 envs.
            let g1 = grad_params(loss_kind, 1, mb);
            let norm_k = adv_norm(engine, &each[k], &g1);
            assert_eq!(
                norm_k[..],
                norm[k * 3..(k + 1) * 3],
                "{what} agent {k} adv_stats"
            );
            let one = GradBatch {
                agents: &d.agents[k..k + 1],
                ..batch(&each[k])
            };
            assert_eq!(one.params, &d.params[k * p..(k + 1) * p]);
            let want = kernels::grad(engine, &DIMS, &g1, &one, &norm_k).unwrap();
            assert_eq!(
                &all[k * row..(k + 1) * row],
                &want[..],
                "{what} loss {loss_kind} agent {k}"
            );
        }
        // The agents' settings differ, so their gradients do.
        assert_ne!(&all[..row], &all[row..2 * row]);
    }
}

#[test]
fn population_gradient_on_cpu_is_each_agents_own() {
    // One engine serves both agent counts.
    let mut e = cpu();
    check_population_gradient(&mut *e, "cpu");
}

#[test]
fn gpu_gradient_matches_cpu_twin() {
    let mut g_engine = gpu();
    check_population_gradient(&mut *g_engine, "gpu");
    let mut c_engine = cpu();
    for (loss_kind, seed, index, size) in [
        (LOSS_A2C, 4, 1, 37),
        (LOSS_PPO, 5, 0, 100),
        (LOSS_PPO, 6, 99, 1),
    ] {
        let d = data(100, seed);
        let g = grad_params(loss_kind, index, size);
        let norm = adv_norm(&mut *c_engine, &d, &g);
        let want = kernels::grad(&mut *c_engine, &DIMS, &g, &batch(&d), &norm).unwrap();
        let got = kernels::grad(&mut *g_engine, &DIMS, &g, &batch(&d), &norm).unwrap();
        assert_close(
            &format!("gradient loss {loss_kind} minibatch {index} of {size}"),
            &got,
            &want,
            1e-4,
        );
    }
}

/// Networks whose block of 64 samples the GPU runs in several stages of
/// workgroup memory (32-32 in 8, 64-64 with 16 rays in 4, 7-33 with an
/// odd observation in 16), over minibatches whose last block is partial: the
/// chains carried from stage to stage in the partial rows give the twin's
/// gradient, within the tolerance of fma that a device may or may not fuse.
#[test]
fn gpu_gradient_matches_cpu_twin_over_stages() {
    let mut g_engine = gpu();
    let mut c_engine = cpu();
    for (rays, h1, h2, loss_kind, size) in [
        (8u32, 32u32, 32u32, LOSS_PPO, 100u32),
        (16, 64, 64, LOSS_A2C, 71),
        (3, 7, 33, LOSS_PPO, 100),
    ] {
        let d = ShaderDims {
            rays,
            h1,
            h2,
            ..DIMS
        };
        assert!(d.grad_stage() < d.grad_block(), "{d:?} runs in one stage");
        let data = data_for(&d, 100, 7 + h1 as u64);
        let g = GradParams {
            n_blocks: size.div_ceil(d.grad_block()),
            ..grad_params(loss_kind, 0, size)
        };
        let norm = adv_norm(&mut *c_engine, &data, &g);
        let want = kernels::grad(&mut *c_engine, &d, &g, &batch(&data), &norm).unwrap();
        let got = kernels::grad(&mut *g_engine, &d, &g, &batch(&data), &norm).unwrap();
        assert!(want.iter().any(|x| *x != 0.0), "{d:?}: a zero gradient");
        assert_close(
            &format!("{h1}-{h2}, {rays} rays: gradient of a minibatch of {size}"),
            &got,
            &want,
            1e-4,
        );
    }
}

/// The epoch's order is a bijection of [0, n) for odd and power-of-two n,
/// including n = 1 and sizes just past a power of four (the largest walks).
#[test]
fn sample_order_is_a_permutation() {
    for n in [1u32, 2, 3, 7, 123, 861, 1000, 4096, 4097, 65537, 524_288] {
        for key in [0u32, 1, 0xDEAD_BEEF] {
            let mut seen = vec![false; n as usize];
            for i in Shuffle::new(key, n).order() {
                assert!(
                    !std::mem::replace(&mut seen[i as usize], true),
                    "n {n} key {key}: {i} twice"
                );
            }
        }
    }
}

/// Where an order puts sample 0, over many keys, is uniform: a chi-square
/// over n = 7 positions (6 degrees of freedom, 99.99th percentile 27.9), and
/// consecutive positions land far apart (no strided or blocked orders).
#[test]
fn sample_order_looks_uniform() {
    let n = 7u32;
    let keys = 14_000u32;
    let mut counts = [0u32; 7];
    for k in 0..keys {
        let key = gridnav::cpu::shuffle::epoch_key(k, 0, 3, 1);
        let pos = Shuffle::new(key, n)
            .order()
            .iter()
            .position(|&s| s == 0)
            .unwrap();
        counts[pos] += 1;
    }
    let want = keys as f64 / n as f64;
    let chi2: f64 = counts
        .iter()
        .map(|&c| (c as f64 - want).powi(2) / want)
        .sum();
    assert!(
        chi2 < 27.9,
        "positions of sample 0 {counts:?}: chi-square {chi2}"
    );
    let order = Shuffle::new(12_345, 4096).order();
    let mean_gap = order
        .windows(2)
        .map(|w| w[0].abs_diff(w[1]) as f64)
        .sum::<f64>()
        / 4095.0;
    // A uniform random pair of [0, n) is n / 3 apart on average.
    assert!(
        (mean_gap - 4096.0 / 3.0).abs() < 60.0,
        "mean gap {mean_gap}"
    );
    // Epochs, updates, seeds and shards draw different orders.
    let a = gridnav::cpu::shuffle::epoch_key;
    let keys = [
        a(1, 0, 0, 0),
        a(1, 0, 0, 1),
        a(1, 0, 1, 0),
        a(2, 0, 0, 0),
        a(1, 1, 0, 0),
    ];
    for (i, x) in keys.iter().enumerate() {
        for y in &keys[i + 1..] {
            assert_ne!(Shuffle::new(*x, 861).order(), Shuffle::new(*y, 861).order());
        }
    }
}

/// The GPU's adv_stats draws the twin's order bit for bit: with minibatches
/// of one sample, each minibatch's mean is the advantage of the sample at its
/// position, and sample s's advantage is s. Two agents of 7 envs over 123
/// steps (n = 861 each), laid out in [T][14] buffers.
#[test]
fn gpu_draws_the_twins_sample_order() {
    let (t, e, k) = (123u32, 7u32, 2u32);
    let n = t * e;
    let dk = ShaderDims { agents: k, ..DIMS };
    let adv_ret: Vec<[f32; 2]> = (0..n * k).map(|s| [s as f32, 0.0]).collect();
    let keys = [0x1234_5678u32, 99];
    let g = GradParams {
        agents: k,
        mb_start: 0,
        mb_size: 1,
        mb_index: 0,
        n_blocks: 1,
        inv_mb: 1.0,
        batch: n,
        minibatches: n,
        n_envs: k * e,
        envs_per_agent: e,
        ..grad_params(LOSS_PPO, 0, 1)
    };
    let want: Vec<f32> = (0..k)
        .flat_map(|a| {
            let order = Shuffle::new(keys[a as usize], n);
            (0..n).map(move |i| agent_sample(a, order.index(i), k * e, e) as f32)
        })
        .collect();
    for (name, mut engine) in [("cpu", cpu()), ("gpu", gpu())] {
        let got = kernels::adv_stats(&mut *engine, &dk, &g, &keys, &adv_ret).unwrap();
        let means: Vec<f32> = got.iter().map(|m| m[0]).collect();
        assert_eq!(means, want, "{name}");
    }
}
