//! LEARN: epochs x minibatches of gradient on the engine, one submission
//! each (the first also carries the rollout and GAE), then on the host per
//! agent: the finiteness checks, gradient-norm clipping and Adam's step.

use super::bookkeeping::{Learned, RolloutReads, Staged};
use super::{device, Trainer};
use crate::config::Algo;
use crate::cpu::shuffle::epoch_key;
use crate::dist::shard_stream;
use crate::engine::consts::{LOSS_A2C, LOSS_PPO, N_STATS};
use crate::engine::layout::GradParams;
use crate::engine::recording::Recording;
use crate::learn::adam::{annealed_lr, clip_grad_norm};
use crate::{bail, Result};
use std::time::Instant;

impl Trainer {
    /// LEARN on `staged`, starting with `rec` (the rollout and GAE);
    /// `rolled_out` is set once the first submission ran.
    pub(super) fn learn(
        &mut self,
        update: u32,
        mut rec: Recording,
        reads: &RolloutReads,
        staged: &mut Staged,
        rolled_out: &mut bool,
    ) -> Result<Learned> {
        let k_agents = self.agents.len();
        let mut gradp = self.grad_params();
        let mut learned = Learned {
            first: None,
            stat_sums: vec![[0.0f64; N_STATS]; k_agents],
            grad_norm_sums: vec![0.0f64; k_agents],
            steps: 0,
            engine_s: 0.0,
            lrs: self.learning_rates(update),
        };
        // A sharded run normalises advantages on the host: the rollout goes
        // out first, alone, to bring them back.
        let advantages = match reads.adv {
            Some(adv) => self.host_advantages(&mut rec, adv, &mut learned, rolled_out)?,
            None => Vec::new(),
        };
        // One agent's parameters before its Adam step (reused by every step).
        let mut before: Vec<f32> = Vec::with_capacity(self.dims.agent_params() as usize);
        for epoch in 0..self.cfg.train.epochs {
            let keys = self.epoch_keys(update, epoch);
            self.record_epoch(&mut rec, &keys, &gradp, &advantages)?;
            for m in 0..self.sizes.minibatches {
                gradp.mb_start = m * self.sizes.minibatch;
                gradp.mb_index = m;
                let grads = self.minibatch(&mut rec, &gradp, &mut learned, rolled_out)?;
                let at = format!("update {update}, epoch {}, minibatch {}", epoch + 1, m + 1);
                self.step_agents(&grads, &at, staged, &mut learned, &mut before);
                check_stopped(staged)?;
                rec.upload(self.b.params, &self.kernel_params(&staged.params));
                learned.steps += 1;
            }
        }
        // The last parameter upload is left in `rec`: the next update's
        // first submission uploads the parameters anyway.
        Ok(learned)
    }

    /// Each agent's learning rate in `update`.
    fn learning_rates(&self, update: u32) -> Vec<f64> {
        self.agents
            .iter()
            .map(|a| {
                let at = &a.cfg.train;
                if at.anneal_lr {
                    annealed_lr(at.lr, update, at.updates)
                } else {
                    at.lr
                }
            })
            .collect()
    }

    /// The gradient kernels' uniform, at minibatch 0.
    fn grad_params(&self) -> GradParams {
        let t = &self.cfg.train;
        let ppo = t.algo == Algo::Ppo;
        let mb = self.sizes.minibatch;
        GradParams {
            agents: self.blocks as u32,
            mb_start: 0,
            mb_size: mb,
            mb_index: 0,
            n_blocks: mb.div_ceil(self.dims.grad_block()),
            loss: if ppo { LOSS_PPO } else { LOSS_A2C },
            norm_adv: (t.norm_adv && ppo) as u32,
            clip_vloss: (t.clip_vloss && ppo) as u32,
            // A shard's terms are divided by the run's minibatch, so the shards' rows add up to it.
            inv_mb: 1.0 / (mb * self.shards.as_ref().map_or(1, |s| s.total)) as f32,
            batch: self.sizes.batch,
            minibatches: self.sizes.minibatches,
            n_envs: self.n_envs,
            envs_per_agent: self.n_envs / self.blocks as u32,
            _pad0: 0,
            _pad1: 0,
        }
    }

    /// Each agent's own order of its own samples in `epoch`, as its single
    /// run draws it; a sharded run's shards each draw their own. Only the
    /// keys go up: the kernels compute the orders (`cpu::shuffle`).
    fn epoch_keys(&self, update: u32, epoch: u32) -> Vec<u32> {
        let seed = self.cfg.train.seed;
        (0..self.blocks)
            .map(|k| match &self.shards {
                Some(s) => epoch_key(seed, shard_stream(s.first + k as u32), update, epoch),
                None => epoch_key(self.agents[k].cfg.train.seed, 0, update, epoch),
            })
            .collect()
    }

    /// An epoch's sample orders and, when normalised, the advantages'
    /// statistics per minibatch (a sharded run's from the host).
    fn record_epoch(
        &mut self,
        rec: &mut Recording,
        keys: &[u32],
        gradp: &GradParams,
        advantages: &[f32],
    ) -> Result<()> {
        let (b, dims, blocks) = (&self.b, &self.dims, self.blocks);
        rec.upload(b.shuffle_keys, keys);
        if let (Some(s), true) = (&mut self.shards, gradp.norm_adv == 1) {
            let norms = s.adv_norms(advantages, keys, gradp)?;
            rec.upload(b.adv_norm, &norms.repeat(blocks));
        } else if gradp.norm_adv == 1 {
            rec.upload(b.gradp, &[*gradp]);
            rec.dispatch(dims, blocks as u32 * self.sizes.minibatches, b.adv_stats());
        }
        Ok(())
    }

    /// One minibatch's gradient: `rec` and the gradient kernels go out in
    /// one submission; every block's row `[agent_params + N_STATS]` (a
    /// sharded run's summed over the shards).
    fn minibatch(
        &mut self,
        rec: &mut Recording,
        gradp: &GradParams,
        learned: &mut Learned,
        rolled_out: &mut bool,
    ) -> Result<Vec<f32>> {
        let (b, dims, blocks) = (&self.b, &self.dims, self.blocks);
        let row = dims.grad_row();
        rec.upload(b.gradp, &[*gradp]);
        rec.dispatch(dims, blocks as u32 * gradp.n_blocks, b.grad());
        rec.dispatch(dims, (blocks * row) as u32, b.grad_reduce());
        let grad_id = rec.download(b.grad);
        let submitted = Instant::now();
        let run = self.engine.run(rec);
        learned.engine_s += submitted.elapsed().as_secs_f64();
        let mut out = run.map_err(device)?;
        *rolled_out = true;
        *rec = Recording::default();
        let mut all: Vec<f32> = out.take(grad_id, blocks * row)?;
        if let Some(s) = &mut self.shards {
            all = s.sum_rows(&all, row)?;
        }
        if learned.first.is_none() {
            learned.first = Some(out);
        }
        Ok(all)
    }

    /// Every agent still learning takes its gradient from `grads`: checked,
    /// clipped, its statistics summed, then Adam's step on `staged`. An agent
    /// whose gradient or parameters turn non-finite stops (`at` says where).
    fn step_agents(
        &self,
        grads: &[f32],
        at: &str,
        staged: &mut Staged,
        learned: &mut Learned,
        before: &mut Vec<f32>,
    ) {
        let p = self.dims.agent_params() as usize;
        let row = self.dims.grad_row();
        let k_agents = self.agents.len();
        for (k, (a, s)) in self.agents.iter().zip(&mut staged.states).enumerate() {
            if s.stopped.is_some() {
                continue;
            }
            let (grad, stats) = grads[k * row..(k + 1) * row].split_at(p);
            let mut grad = grad.to_vec();
            if grad.iter().any(|g| !g.is_finite()) {
                s.stopped = Some(format!("{at}: the gradient is not finite (NaN or Inf); lower train.lr or set train.max_grad_norm"));
                continue;
            }
            learned.grad_norm_sums[k] += clip_grad_norm(&mut grad, a.cfg.train.max_grad_norm);
            for (sum, v) in learned.stat_sums[k].iter_mut().zip(stats) {
                *sum += *v as f64;
            }
            let params = &mut staged.params[k * p..(k + 1) * p];
            // Kept only with several agents: a stopped agent keeps its
            // last finite parameters while the others go on.
            if k_agents > 1 {
                before.clear();
                before.extend_from_slice(params);
            }
            s.adam.step(params, &grad, learned.lrs[k]);
            if let Some(i) = params.iter().position(|p| !p.is_finite()) {
                s.stopped = Some(format!(
                    "{at}: Adam made parameter {i} non-finite; lower train.lr"
                ));
                if k_agents > 1 {
                    params.copy_from_slice(before);
                }
            }
        }
    }
}

/// A run of one agent fails when it stops learning; a population when every agent has.
fn check_stopped(staged: &Staged) -> Result<()> {
    if staged.states.len() == 1 {
        if let Some(why) = &staged.states[0].stopped {
            bail!(Failed, "{why}");
        }
    }
    if staged.states.iter().all(|s| s.stopped.is_some()) {
        bail!(
            Failed,
            "every agent stopped learning; agent 0: {}",
            staged.states[0].stopped.as_deref().unwrap_or_default()
        );
    }
    Ok(())
}
