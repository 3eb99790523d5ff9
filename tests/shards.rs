//! `train.shards` without MPI: one process holding S shards trains, resumes
//! bit for bit and stays deterministic; R threads exchanging over an
//! in-process transport (standing in for MPI ranks) give its bits for every
//! R dividing S; and its sums reproduce the unsharded run's gradient.

use gridnav::config::{Checked, Config};
use gridnav::cpu::engine::CpuEngine;
use gridnav::dist::Transport;
use gridnav::learn::trainer::Trainer;
use gridnav::out::metrics::Metrics;
use std::sync::{Arc, Barrier, Mutex};

/// 15 envs in 3 shards of 5 (odd), 8 steps: 40 samples a shard, 4 slices of 10.
fn config(shards: u32) -> Checked {
    Config::from_toml(&format!(
        "[env]\nwidth = 7\nheight = 9\nmap = \"random\"\nmax_steps = 12\n\
         [train]\nnum_envs = 15\nrollout_len = 8\nupdates = 4\nepochs = 2\nminibatches = 4\nshards = {shards}\n"
    ))
    .unwrap()
}

fn engine() -> Box<CpuEngine> {
    Box::new(CpuEngine::new())
}

fn no_sps(mut m: Metrics) -> Metrics {
    m.sps = 0.0;
    m
}

/// `updates` updates of `t`: the metrics of each, sps left out.
fn train(t: &mut Trainer, updates: u32) -> Vec<Metrics> {
    (0..updates).map(|_| no_sps(t.update().unwrap())).collect()
}

/// R in-process ranks: an allgather is every rank's slot, in rank order,
/// once all have written theirs.
struct Threads {
    rank: usize,
    ranks: usize,
    slots: Arc<Mutex<Vec<Vec<u8>>>>,
    barrier: Arc<Barrier>,
}

fn threads(ranks: usize) -> Vec<Threads> {
    let slots = Arc::new(Mutex::new(vec![Vec::new(); ranks]));
    let barrier = Arc::new(Barrier::new(ranks));
    (0..ranks)
        .map(|rank| Threads {
            rank,
            ranks,
            slots: slots.clone(),
            barrier: barrier.clone(),
        })
        .collect()
}

impl Transport for Threads {
    fn rank(&self) -> usize {
        self.rank
    }
    fn ranks(&self) -> usize {
        self.ranks
    }
    fn allgather(&mut self, local: &[u8]) -> anyhow::Result<Vec<u8>> {
        self.slots.lock().unwrap()[self.rank] = local.to_vec();
        self.barrier.wait();
        let all = self.slots.lock().unwrap().concat();
        // No rank writes the next exchange before every rank has read this one.
        self.barrier.wait();
        Ok(all)
    }
    fn abort(&self, _code: i32) {}
    fn describe(&self) -> String {
        format!("thread {} of {}", self.rank, self.ranks)
    }
}

/// Every rank's final parameters and metrics, `from` a checkpoint or new.
fn ranks_run(
    cfg: &Checked,
    ranks: usize,
    from: Option<&gridnav::learn::checkpoint::Checkpoint>,
    updates: u32,
) -> Vec<(Vec<f32>, Vec<Metrics>)> {
    let handles: Vec<_> = threads(ranks)
        .into_iter()
        .map(|t| {
            let (cfg, from) = (cfg.clone(), from.cloned());
            std::thread::spawn(move || {
                let t: Box<dyn Transport> = Box::new(t);
                let mut tr = match from {
                    Some(ck) => Trainer::from_checkpoints_on(cfg, &[ck], engine(), Some(t)),
                    None => Trainer::with_map_bank_on(cfg, engine(), Vec::new(), Some(t)),
                }
                .unwrap();
                let m = train(&mut tr, updates);
                (tr.params().to_vec(), m)
            })
        })
        .collect();
    handles.into_iter().map(|h| h.join().unwrap()).collect()
}

#[test]
fn three_shards_train_resume_and_stay_deterministic() {
    let cfg = config(3);
    let mut a = Trainer::new(cfg.clone(), engine()).unwrap();
    let ma = train(&mut a, 4);
    assert!(ma
        .iter()
        .all(|m| m.actor_loss.is_finite() && m.critic_loss > 0.0));
    assert!(ma.iter().map(|m| m.episodes).sum::<u32>() > 0);
    let mut b = Trainer::new(cfg.clone(), engine()).unwrap();
    assert_eq!(train(&mut b, 4), ma);
    assert_eq!(b.params(), a.params());

    let mut c = Trainer::new(cfg.clone(), engine()).unwrap();
    let mut mc = train(&mut c, 2);
    let ck = c.checkpoint().unwrap();
    assert_eq!(
        ck.env_state.len(),
        15,
        "the checkpoint holds every shard's envs"
    );
    let mut c = Trainer::from_checkpoint(&ck, engine()).unwrap();
    mc.extend(train(&mut c, 2));
    assert_eq!(mc, ma);
    assert_eq!(c.params(), a.params());
    assert_eq!(c.checkpoint().unwrap(), a.checkpoint().unwrap());
}

#[test]
fn ranks_dividing_the_shards_give_the_single_process_bits() {
    let cfg = config(3);
    let mut single = Trainer::new(cfg.clone(), engine()).unwrap();
    let m_first = train(&mut single, 2);
    let half = single.checkpoint().unwrap();
    let mut m_all = m_first.clone();
    m_all.extend(train(&mut single, 2));
    for ranks in [1, 3] {
        for (r, (params, m)) in ranks_run(&cfg, ranks, None, 4).into_iter().enumerate() {
            assert_eq!(params, single.params(), "rank {r} of {ranks}");
            assert_eq!(m, m_all, "rank {r} of {ranks}");
        }
        // Resumed on R ranks from the single process's checkpoint.
        for (r, (params, m)) in ranks_run(&cfg, ranks, Some(&half), 2)
            .into_iter()
            .enumerate()
        {
            assert_eq!(params, single.params(), "resumed rank {r} of {ranks}");
            assert_eq!(m, m_all[2..], "resumed rank {r} of {ranks}");
        }
    }
}

#[test]
fn shards_step_the_envs_of_the_unsharded_run() {
    // Env random streams are keyed by the run-wide env index, so the
    // sharded run starts every env where the unsharded one does.
    let mut one = Trainer::new(config(1), engine()).unwrap();
    let mut three = Trainer::new(config(3), engine()).unwrap();
    let (a, b) = (one.checkpoint().unwrap(), three.checkpoint().unwrap());
    assert_eq!(a.env_state, b.env_state);
    assert_eq!(a.maps, b.maps);
    assert_eq!(a.params, b.params);
}

#[test]
fn shard_sums_are_the_whole_minibatch_gradient() {
    // One epoch of one minibatch: every sample is in it whatever the order,
    // so the shards' summed rows and the host's advantage normalisation must
    // give (to rounding) the unsharded kernels' update. Adam's first step
    // moves each weight by about lr * sign(g): a wrong scale or a missing
    // shard would move weights the other way or not at all.
    let cfg = |s: u32| {
        config(s)
            .with_overrides(&["train.epochs=1".into(), "train.minibatches=1".into()])
            .unwrap()
    };
    let mut one = Trainer::new(cfg(1), engine()).unwrap();
    let mut three = Trainer::new(cfg(3), engine()).unwrap();
    let (ma, mb) = (one.update().unwrap(), three.update().unwrap());
    let moved = |t: &Trainer, init: &[f32]| -> Vec<f32> {
        t.params().iter().zip(init).map(|(p, i)| p - i).collect()
    };
    let init = Trainer::new(cfg(1), engine()).unwrap().params().to_vec();
    let (da, db) = (moved(&one, &init), moved(&three, &init));
    let lr = cfg(1).train.lr as f32;
    let mut agree = 0;
    for (x, y) in da.iter().zip(&db) {
        assert!(
            (x - y).abs() <= lr * 1e-2 || x.signum() == y.signum(),
            "{x} vs {y}"
        );
        agree += ((x - y).abs() <= lr * 1e-3) as usize;
    }
    assert!(
        agree * 10 >= da.len() * 9,
        "{agree} of {} steps agree",
        da.len()
    );
    for (x, y) in [
        (ma.actor_loss, mb.actor_loss),
        (ma.critic_loss, mb.critic_loss),
        (ma.entropy, mb.entropy),
        (ma.grad_norm, mb.grad_norm),
        (
            ma.explained_variance.unwrap(),
            mb.explained_variance.unwrap(),
        ),
    ] {
        assert!((x - y).abs() <= 1e-4 * (1.0 + x.abs()), "{x} vs {y}");
    }
    assert_eq!(ma.episodes, mb.episodes);
    assert_eq!(ma.mean_return, mb.mean_return);
}

#[test]
fn bad_shard_counts_get_one_line() {
    let bad = |sets: &[&str], want: &str| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        let e = config(1).with_overrides(&sets).unwrap_err().to_string();
        assert!(e.contains(want), "{e}");
        assert!(!e.contains('\n'), "{e}");
    };
    bad(&["train.shards=4"], "does not split into train.shards = 4");
    bad(&["train.shards=16"], "train.shards");
    bad(&["train.shards=0"], "train.shards");
    bad(
        &["train.shards=5", "train.minibatches=5"],
        "minibatch slices",
    );
    bad(&["train.shards=3", "population.agents=3"], "population");
    // An in-process transport of 2 ranks cannot split 3 shards.
    let t: Box<dyn Transport> = Box::new(
        threads(1)
            .pop()
            .map(|mut t| {
                t.ranks = 2;
                t
            })
            .unwrap(),
    );
    let e = Trainer::with_map_bank_on(config(3), engine(), Vec::new(), Some(t))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("does not split over 2 MPI ranks"), "{e}");
}
