//! ADVANTAGE: GAE newest to oldest over the rollout, and the explained
//! variance's partial sums, recorded after the rollout; a sharded run
//! normalises advantages over every shard's slice on the host, so it
//! brings them back first.

use super::bookkeeping::Learned;
use super::Trainer;
use crate::config::Algo;
use crate::engine::bindings::KernelCall;
use crate::engine::consts::{ENV_THREADS, EV_GROUPS};
use crate::engine::recording::{DownloadId, Recording};
use crate::Result;
use std::time::Instant;

impl Trainer {
    /// Records GAE and the explained variance's partial sums into `rec`:
    /// their downloads (the advantages' only for a sharded run that
    /// normalises them).
    pub(super) fn record_advantages(
        &self,
        rec: &mut Recording,
    ) -> (DownloadId, Option<DownloadId>) {
        let (b, dims) = (&self.b, &self.dims);
        let n = self.n_envs;
        if self.use_scan {
            rec.dispatch(dims, n, KernelCall::GaeScan(b.gae()));
        } else {
            rec.dispatch(dims, n.div_ceil(ENV_THREADS), KernelCall::GaeLoop(b.gae()));
        }
        let groups = (self.blocks * EV_GROUPS) as u32;
        rec.dispatch(dims, groups, b.ev_partials());
        let ev = rec.download(b.ev_out);
        // Shards normalise advantages over every shard's slice, on the host.
        let adv = (self.shards.is_some() && self.norm_adv()).then(|| rec.download(b.adv_ret));
        (ev, adv)
    }

    pub(super) fn norm_adv(&self) -> bool {
        self.cfg.train.norm_adv && self.cfg.train.algo == Algo::Ppo
    }

    /// A sharded run's advantages: the rollout and GAE in `rec` go out
    /// alone, and their downloads become `learned.first`; the recording
    /// LEARN goes on with is a fresh one.
    pub(super) fn host_advantages(
        &mut self,
        rec: &mut Recording,
        adv: DownloadId,
        learned: &mut Learned,
        rolled_out: &mut bool,
    ) -> Result<Vec<f32>> {
        let submitted = Instant::now();
        let run = self.engine.run(rec);
        learned.engine_s += submitted.elapsed().as_secs_f64();
        let mut out = run.map_err(super::device)?;
        *rolled_out = true;
        *rec = Recording::default();
        let len = self.n_envs as usize * self.cfg.train.rollout_len as usize;
        let pairs: Vec<[f32; 2]> = out.take(adv, len)?;
        learned.first = Some(out);
        Ok(pairs.iter().map(|p| p[0]).collect())
    }
}
