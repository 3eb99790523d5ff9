//! This process's shards of a sharded run, and the sums across shards.

use super::{fnv1a, Transport};
use crate::config::Config;
use crate::cpu::shuffle::Shuffle;
use crate::engine::layout::GradParams;
use anyhow::{bail, Context};
use bytemuck::Pod;
use rayon::prelude::*;
use std::time::Instant;

/// Gradient exchanges timed (each minibatch's allgather and shard-order sum).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ExchangeStats {
    /// Bytes this rank sends per minibatch (its shards' gradient rows).
    pub bytes_sent: u64,
    /// Bytes every rank receives per minibatch (all shards' rows).
    pub bytes_gathered: u64,
    /// Microseconds of each exchange in the run, in order (the first
    /// 65,536): a rank that finishes its minibatch first also waits here for
    /// the slowest.
    pub micros: Vec<f64>,
    /// Microseconds of each of [`PROBES`] exchanges of the same rows run back
    /// to back at the run's last update, when the ranks are in step: the
    /// exchange itself, without the wait.
    pub probe_micros: Vec<f64>,
}

/// Back-to-back exchanges timed at the run's last update.
pub const PROBES: usize = 200;

impl ExchangeStats {
    /// The median exchange in microseconds, when one happened.
    pub fn median_us(&self) -> Option<f64> {
        median(&self.micros)
    }

    /// The median back-to-back exchange in microseconds, once probed.
    pub fn probe_median_us(&self) -> Option<f64> {
        median(&self.probe_micros)
    }
}

fn median(v: &[f64]) -> Option<f64> {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[v.len() / 2])
}

/// The shards one process holds: shards `first..first + local` of `total`,
/// `envs` envs each, envs `first * envs..` of the run.
pub struct Shards {
    transport: Box<dyn Transport>,
    pub total: u32,
    pub local: u32,
    pub first: u32,
    pub envs: u32,
    exchange: ExchangeStats,
}

impl Shards {
    /// This rank's shards of `cfg`'s run; checks that the shards split over
    /// the ranks and that every rank runs the same config.
    pub fn new(cfg: &Config, mut transport: Box<dyn Transport>) -> anyhow::Result<Shards> {
        check_job(cfg, &mut *transport)?;
        let local = cfg.train.shards / transport.ranks() as u32;
        Ok(Shards {
            total: cfg.train.shards,
            local,
            first: transport.rank() as u32 * local,
            envs: cfg.train.num_envs / cfg.train.shards,
            transport,
            exchange: ExchangeStats::default(),
        })
    }

    pub fn rank(&self) -> usize {
        self.transport.rank()
    }

    pub fn ranks(&self) -> usize {
        self.transport.ranks()
    }

    pub fn describe(&self) -> String {
        self.transport.describe()
    }

    /// Ends every rank of the job (see [`Transport::abort`]).
    pub fn abort(&self, code: i32) {
        self.transport.abort(code)
    }

    /// Envs on this rank.
    pub fn local_envs(&self) -> u32 {
        self.local * self.envs
    }

    /// This rank's first env in the run.
    pub fn first_env(&self) -> u32 {
        self.first * self.envs
    }

    /// Every rank's `local`, in rank order (so in shard order).
    pub fn gather<T: Pod>(&mut self, local: &[T]) -> anyhow::Result<Vec<T>> {
        gather(&mut *self.transport, local)
    }

    /// The run's gradient row of a minibatch: `local` holds this rank's
    /// shards' rows (`[local][row]`); every shard's row is gathered and they
    /// are added in shard order (in f64, rounded once).
    pub fn sum_rows(&mut self, local: &[f32], row: usize) -> anyhow::Result<Vec<f32>> {
        let start = Instant::now();
        let all = self.gather(local)?;
        let mut sum = vec![0f64; row];
        for r in all.chunks_exact(row) {
            for (s, v) in sum.iter_mut().zip(r) {
                *s += *v as f64;
            }
        }
        let out = sum.into_iter().map(|v| v as f32).collect();
        let e = &mut self.exchange;
        if e.micros.len() < 1 << 16 {
            e.micros.push(start.elapsed().as_secs_f64() * 1e6);
        }
        e.bytes_sent = (local.len() * 4) as u64;
        e.bytes_gathered = (all.len() * 4) as u64;
        Ok(out)
    }

    /// Times [`PROBES`] exchanges of `rows` (this rank's gradient rows) back
    /// to back; collective, so every rank calls it at the same update.
    pub fn probe(&mut self, rows: &[f32], row: usize) -> anyhow::Result<()> {
        // One exchange first, so that every rank starts in step.
        self.gather(&[0u8])?;
        let mut micros = Vec::with_capacity(PROBES);
        for _ in 0..PROBES {
            let start = Instant::now();
            let all = self.gather(rows)?;
            let mut sum = vec![0f64; row];
            for r in all.chunks_exact(row) {
                for (s, v) in sum.iter_mut().zip(r) {
                    *s += *v as f64;
                }
            }
            std::hint::black_box(&sum);
            micros.push(start.elapsed().as_secs_f64() * 1e6);
        }
        self.exchange.probe_micros = micros;
        Ok(())
    }

    /// Each minibatch's advantage (mean, 1 / (std + 1e-8)) over the union of
    /// every shard's slice, std unbiased as `adv_stats` computes it.
    /// `adv` is this rank's `[T][N]` advantages; `keys[k]` is local shard k's
    /// order this epoch, minibatch m at its positions `[m * mb, (m + 1) * mb)`,
    /// placed in `adv` as `p` (`n_envs`, `envs_per_agent`) says.
    pub fn adv_norms(
        &mut self,
        adv: &[f32],
        keys: &[u32],
        p: &GradParams,
    ) -> anyhow::Result<Vec<[f32; 2]>> {
        let (mb, minibatches) = (p.mb_size as usize, p.minibatches as usize);
        let slices: Vec<(usize, usize)> = (0..keys.len())
            .flat_map(|k| (0..minibatches).map(move |m| (k, m)))
            .collect();
        // Every (shard, minibatch) sum adds its samples in position order,
        // whatever the threads.
        let sums: Vec<[f64; 2]> = slices
            .par_iter()
            .map(|&(k, m)| {
                let order = Shuffle::new(keys[k], p.batch);
                let (mut s, mut sq) = (0f64, 0f64);
                for i in m * mb..(m + 1) * mb {
                    let at = order.sample_at(p, k as u32, i as u32);
                    let a = *adv
                        .get(at as usize)
                        .context("a sample index past the batch")?
                        as f64;
                    s += a;
                    sq += a * a;
                }
                Ok([s, sq])
            })
            .collect::<anyhow::Result<_>>()?;
        let sums: Vec<f64> = sums.into_iter().flatten().collect();
        let all = self.gather(&sums)?;
        let n = (self.total as usize * mb) as f64;
        Ok((0..minibatches)
            .map(|m| {
                let (mut s, mut sq) = (0f64, 0f64);
                for shard in all.chunks_exact(minibatches * 2) {
                    s += shard[2 * m];
                    sq += shard[2 * m + 1];
                }
                let mean = s / n;
                let var = ((sq - n * mean * mean) / (n.max(2.0) - 1.0)).max(0.0);
                [mean as f32, (1.0 / (var.sqrt() + 1e-8)) as f32]
            })
            .collect())
    }

    /// Fails, naming the rank, when any rank's parameters or optimiser
    /// state (`state`: Adam's moments and step, as bytes) differ from rank 0's: the sums are exact, so any difference is a bug or a
    /// rank on other inputs. Baselines' `check_synced` runs every few
    /// updates; this is one 8-byte allgather, so the trainer runs it every update.
    pub fn check_synced(
        &mut self,
        update: u32,
        params: &[f32],
        state: &[u8],
    ) -> anyhow::Result<()> {
        let mut bytes: Vec<u8> = bytemuck::cast_slice(params).to_vec();
        bytes.extend_from_slice(state);
        let all: Vec<u64> = self.gather(&[fnv1a(&bytes)])?;
        if let Some(k) = all.iter().position(|h| *h != all[0]) {
            bail!(
                "after update {update}, MPI rank {k}'s parameters differ from rank 0's (hash {:016x} vs {:016x}): the ranks are out of sync",
                all[k],
                all[0]
            );
        }
        Ok(())
    }

    /// The gradient exchanges so far.
    pub fn exchange(&self) -> &ExchangeStats {
        &self.exchange
    }
}

/// Fails when `cfg`'s shards do not split over the job's ranks, or when a
/// rank runs another config than rank 0 (every rank gets the same answer).
pub fn check_job(cfg: &Config, transport: &mut dyn Transport) -> anyhow::Result<()> {
    let (s, r) = (cfg.train.shards, transport.ranks() as u32);
    if s % r != 0 {
        bail!(
            "train.shards = {s} does not split over {r} MPI ranks: run a rank count that divides {s}, or set train.shards to a multiple of {r}"
        );
    }
    let mine = fnv1a(cfg.to_toml().as_bytes());
    let all: Vec<u64> = gather(transport, &[mine])?;
    if let Some(k) = all.iter().position(|h| *h != all[0]) {
        bail!(
            "MPI rank {k}'s config differs from rank 0's (hash {:016x} vs {:016x}): start every rank with the same flags, config file and checkpoint",
            all[k],
            all[0]
        );
    }
    Ok(())
}

fn gather<T: Pod>(t: &mut dyn Transport, local: &[T]) -> anyhow::Result<Vec<T>> {
    let bytes = t.allgather(bytemuck::cast_slice(local))?;
    if bytes.len() != std::mem::size_of_val(local) * t.ranks() {
        bail!(
            "an allgather of {} bytes from {} ranks returned {}",
            std::mem::size_of_val(local),
            t.ranks(),
            bytes.len()
        );
    }
    // The bytes may not be aligned for T.
    Ok(bytes
        .chunks_exact(std::mem::size_of::<T>())
        .map(bytemuck::pod_read_unaligned)
        .collect())
}

/// The stream of shard `shard`'s sample orders
/// ([`crate::cpu::shuffle::epoch_key`]): stream 0 is a single run's.
pub fn shard_stream(shard: u32) -> u32 {
    shard + 1
}
