//! Loss gradients: the CPU twin against central finite differences of an
//! independent f64 loss, and the GPU kernel against the twin, for both losses.

mod common;
use common::*;
use gridnav::consts::{
    LOSS_A2C, LOSS_PPO, N_STATS, STAT_ACTOR_LOSS, STAT_CRITIC_LOSS, STAT_ENTROPY,
};
use gridnav::kernels::{self, GradBatch};
use gridnav::layout::*;
use gridnav::model::tensors;
use gridnav::shaders::ShaderDims;

const DIMS: ShaderDims = ShaderDims {
    rays: 3,
    h1: 5,
    h2: 6,
    n_actions: 4,
    map_w: 8,
    map_h: 8,
    maze: false,
    turtlebot: false,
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
    perm: Vec<u32>,
}

fn data(batch: usize, seed: u64) -> Data {
    let mut rng = TestRng::new(seed);
    let od = DIMS.obs_dim() as usize;
    let params = (0..DIMS.agent_params())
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
    let mut perm: Vec<u32> = (0..batch as u32).collect();
    for i in (1..batch).rev() {
        perm.swap(i, rng.below(i as u32 + 1) as usize);
    }
    Data {
        params,
        agents: vec![AGENT],
        obs,
        transitions,
        adv_ret,
        perm,
    }
}

fn grad_params(loss: u32, mb_start: u32, mb_size: u32) -> GradParams {
    GradParams {
        agents: 1,
        mb_start,
        mb_size,
        mb_index: 0,
        n_blocks: mb_size.div_ceil(DIMS.grad_block()),
        loss,
        norm_adv: (loss == LOSS_PPO) as u32,
        clip_vloss: (loss == LOSS_PPO) as u32,
        inv_mb: 1.0 / mb_size as f32,
        batch: 100,
        minibatches: 1,
        _pad0: 0,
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
        .map(|i| d.perm[g.mb_start as usize + i] as usize)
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
        perm: &d.perm,
    }
}

fn adv_norm(
    engine: &mut dyn gridnav::recording::Engine,
    d: &Data,
    g: &GradParams,
) -> Vec<[f32; 2]> {
    // adv_stats reads minibatch m at m * mb_size; shift the permutation so minibatch 0 starts at mb_start.
    let perm: Vec<u32> = d.perm[g.mb_start as usize..].to_vec();
    kernels::adv_stats(engine, &DIMS, g, &perm, &d.adv_ret).unwrap()
}

#[test]
fn adv_stats_match_direct_mean_and_std() {
    let d = data(100, 7);
    let g = grad_params(LOSS_PPO, 13, 37);
    let got = adv_norm(&mut *cpu(), &d, &g)[0];
    let advs: Vec<f64> = (0..37)
        .map(|i| d.adv_ret[d.perm[13 + i] as usize][0] as f64)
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
    let gpu_got = adv_norm(&mut *gpu(), &d, &g)[0];
    assert_close("adv_stats gpu vs cpu", &gpu_got, &got, 1e-5);
}

#[test]
fn cpu_gradient_matches_finite_differences() {
    for (loss_kind, seed) in [(LOSS_A2C, 1), (LOSS_PPO, 2), (LOSS_PPO, 3)] {
        let d = data(100, seed);
        let g = grad_params(loss_kind, 13, 37);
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
    let d = data(64, 9);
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
        ..data(64, 9)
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
fn check_population_gradient(engine: &mut dyn gridnav::recording::Engine, what: &str) {
    const K: usize = 3;
    let dk = ShaderDims {
        agents: K as u32,
        ..DIMS
    };
    let p = DIMS.agent_params() as usize;
    let (batch_k, mb) = (100usize, 30u32);
    let each: Vec<Data> = (0..K).map(|k| data(batch_k, 20 + k as u64)).collect();
    let mut params = Vec::new();
    let mut agents = Vec::new();
    let mut perm = Vec::new();
    for (k, d) in each.iter().enumerate() {
        params.extend_from_slice(&d.params);
        agents.push(AgentParams {
            clip_coef: 0.1 + 0.1 * k as f32,
            vf_coef: 0.25 * (k + 1) as f32,
            ent_coef: 0.02 * k as f32,
            ..AGENT
        });
        perm.extend_from_slice(&d.perm);
    }
    // All agents read the same samples, each in its own order.
    let shared = &each[0];
    for loss_kind in [LOSS_A2C, LOSS_PPO] {
        let g = GradParams {
            agents: K as u32,
            batch: batch_k as u32,
            minibatches: 3,
            mb_index: 1,
            ..grad_params(loss_kind, mb, mb)
        };
        let norm = kernels::adv_stats(engine, &dk, &g, &perm, &shared.adv_ret).unwrap();
        assert_eq!(norm.len(), K * 3);
        let b = GradBatch {
            params: &params,
            agents: &agents,
            perm: &perm,
            ..batch(shared)
        };
        let all = kernels::grad(engine, &dk, &g, &b, &norm).unwrap();
        let row = DIMS.grad_row();
        assert_eq!(all.len(), K * row);
        for k in 0..K {
            let g1 = GradParams { agents: 1, ..g };
            let perm_k = &perm[k * batch_k..(k + 1) * batch_k];
            let norm_k = kernels::adv_stats(engine, &DIMS, &g1, perm_k, &shared.adv_ret).unwrap();
            assert_eq!(
                norm_k[..],
                norm[k * 3..(k + 1) * 3],
                "{what} agent {k} adv_stats"
            );
            let one = GradBatch {
                params: &params[k * p..(k + 1) * p],
                agents: &agents[k..k + 1],
                perm: perm_k,
                ..batch(shared)
            };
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
    for (loss_kind, seed, start, size) in [
        (LOSS_A2C, 4, 13, 37),
        (LOSS_PPO, 5, 0, 100),
        (LOSS_PPO, 6, 99, 1),
    ] {
        let d = data(100, seed);
        let g = grad_params(loss_kind, start, size);
        let norm = adv_norm(&mut *c_engine, &d, &g);
        let want = kernels::grad(&mut *c_engine, &DIMS, &g, &batch(&d), &norm).unwrap();
        let got = kernels::grad(&mut *g_engine, &DIMS, &g, &batch(&d), &norm).unwrap();
        assert_close(
            &format!("gradient loss {loss_kind} mb {start}+{size}"),
            &got,
            &want,
            1e-4,
        );
    }
}
