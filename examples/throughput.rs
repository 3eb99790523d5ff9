//! Throughput at the default size (N = 4096, T = 128) on the CPU backend and
//! on the best adapter, measured in one run: the fused rollout through
//! `gridnav::kernels::rollout` (which also uploads the env state and reads
//! every [T][N] output back, so it is a lower bound on the kernel alone), and
//! whole `ppo` training updates. Medians of 5 repetitions after a warm-up.
//! Until `gridnav bench` exists this is the command behind the README's figures:
//! `cargo run --release --example throughput`.

use gridnav::config::Config;
use gridnav::gpu::adapter::{AdapterRequest, BackendChoice};
use gridnav::kernels;
use gridnav::trainer::Trainer;
use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn main() -> anyhow::Result<()> {
    let cfg = Config::default();
    let d = cfg.shader_dims();
    let (n, t) = (cfg.train.num_envs, cfg.train.rollout_len);
    let steps = (n * t) as f64;
    for backend in [BackendChoice::Cpu, BackendChoice::Auto] {
        let req = AdapterRequest {
            backend,
            name: None,
        };
        let mut engine = gridnav::backend::open(&req, d)?.engine;
        let name = engine.describe();
        let p = cfg.env_params(n, n);
        let params = gridnav::model::init_params(&d, cfg.agent.init, 1);
        let envs = kernels::env_reset(&mut *engine, &d, &p)?;
        let mut rollout = Vec::new();
        for rep in 0..6 {
            let start = Instant::now();
            kernels::rollout(&mut *engine, &d, &p, &params, &envs)?;
            if rep > 0 {
                rollout.push(steps / start.elapsed().as_secs_f64());
            }
        }
        let mut trainer = Trainer::new(cfg.clone(), gridnav::backend::open(&req, d)?.engine)?;
        trainer.update()?;
        let train: Vec<f64> = (0..5)
            .map(|_| trainer.update().map(|m| m.sps))
            .collect::<anyhow::Result<_>>()?;
        println!("{name}: rollout {:.0} env steps/s, ppo training {:.0} env steps/s (N = {n}, T = {t}, medians of 5)", median(rollout), median(train));
    }
    Ok(())
}
