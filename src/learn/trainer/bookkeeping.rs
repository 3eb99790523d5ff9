//! METRICS and the state an agent carries between updates: episode
//! statistics and the explained variance from the first submission's
//! downloads, what an update keeps once it succeeded, the shards'
//! end-of-update checks, and checkpoints (written and restored).

use super::{on_device, AgentState, Trainer, UpdateTiming};
use crate::dist::Shards;
use crate::engine::consts::{
    EV_GROUPS, N_STATS, STAT_ACTOR_LOSS, STAT_APPROX_KL, STAT_CLIP_FRAC, STAT_CRITIC_LOSS,
    STAT_ENTROPY,
};
use crate::engine::layout::{EnvState, EpisodeStats};
use crate::engine::recording::{DownloadId, Downloads, Recording};
use crate::error::Classify;
use crate::learn::checkpoint::Checkpoint;
use crate::out::metrics::Metrics;
use crate::{bail, Result};
use std::time::Instant;

/// What an update changes, kept aside until it succeeded.
pub(super) struct Staged {
    /// `[K][agent_params]`
    pub params: Vec<f32>,
    pub states: Vec<AgentState>,
}

/// Where the first submission's downloads sit.
pub(super) struct RolloutReads {
    /// `[N]` episode statistics.
    pub ep_stats: DownloadId,
    /// `[K][EV_GROUPS]` explained-variance partial sums.
    pub ev: DownloadId,
    /// A sharded run's `[T][N]` (advantage, return), for the host's normalisation.
    pub adv: Option<DownloadId>,
}

/// What LEARN gathered over an update's minibatches.
pub(super) struct Learned {
    /// The first submission's downloads (the rollout's and GAE's).
    pub first: Option<Downloads>,
    /// Per agent, the loss statistics summed over its steps.
    pub stat_sums: Vec<[f64; N_STATS]>,
    pub grad_norm_sums: Vec<f64>,
    /// Gradient steps taken.
    pub steps: u32,
    /// Seconds inside `Engine::run`.
    pub engine_s: f64,
    /// Each agent's learning rate in this update.
    pub lrs: Vec<f64>,
}

/// A finished update, for the trainer to keep.
pub(super) struct UpdateDone {
    metrics: Metrics,
    agent_metrics: Vec<Option<Metrics>>,
    timing: UpdateTiming,
}

/// Per block (agent or shard): episodes, return, targets, collisions.
fn episode_sums(ep: &[EpisodeStats], blocks: usize) -> Vec<[f64; 4]> {
    ep.chunks_exact(ep.len() / blocks)
        .map(|block| {
            let mut s = [0f64; 4];
            for st in block {
                s[0] += st.episodes as f64;
                s[1] += st.ret as f64;
                s[2] += st.targets as f64;
                s[3] += st.collisions as f64;
            }
            s
        })
        .collect()
}

impl Trainer {
    /// METRICS: the episodes that ended and the explained variance, from the
    /// first submission's downloads, with the loss statistics `learned` summed.
    pub(super) fn metrics(
        &mut self,
        update: u32,
        start: Instant,
        reads: RolloutReads,
        mut learned: Learned,
        staged: &mut Staged,
    ) -> Result<UpdateDone> {
        let first = learned
            .first
            .take()
            .or_failed("an update has at least one minibatch")?;
        let (ep_sums, ev) = self.episodes_and_ev(update, &reads, first)?;
        let elapsed = start.elapsed().as_secs_f64();
        let timing = UpdateTiming {
            total_s: elapsed,
            engine_s: learned.engine_s,
        };
        let (agent_metrics, all_episodes) =
            self.agent_metrics_of(update, elapsed, &ep_sums, &ev, &learned, staged);
        let t = &self.cfg.train;
        let (n, tl) = (t.num_envs, t.rollout_len);
        let metrics = if self.agents.len() == 1 {
            agent_metrics[0]
                .clone()
                .or_failed("a run of one agent that stopped learning")?
        } else {
            let mut m = Metrics::mean(agent_metrics.iter().flatten());
            m.env_steps = n as u64 * tl as u64 * update as u64;
            m.sps = (n as f64 * tl as f64) / elapsed.max(1e-9);
            m.episodes = all_episodes;
            m
        };
        Ok(UpdateDone {
            metrics,
            agent_metrics,
            timing,
        })
    }

    /// Each block's episode sums and every block's explained-variance
    /// partials, from the first submission's downloads (every shard's, in
    /// shard order, on every rank).
    #[allow(clippy::type_complexity)]
    fn episodes_and_ev(
        &mut self,
        update: u32,
        reads: &RolloutReads,
        mut first: Downloads,
    ) -> Result<(Vec<[f64; 4]>, Vec<[f32; 4]>)> {
        let tl = self.cfg.train.rollout_len;
        let ep: Vec<EpisodeStats> = first.take(reads.ep_stats, self.n_envs as usize)?;
        let mut ev: Vec<[f32; 4]> = first.take(reads.ev, self.blocks * EV_GROUPS)?;
        if let Some(short) = ep.iter().position(|s| s.steps != tl) {
            bail!(
                Failed,
                "update {update}: env {} ran {} of {tl} rollout steps: {} stopped the kernel early (a driver loop limit?); lower env.width/env.height",
                short as u32 + self.shards.as_ref().map_or(0, Shards::first_env),
                ep[short].steps,
                self.engine.describe()
            );
        }
        let mut ep_sums = episode_sums(&ep, self.blocks);
        // Every shard's sums, added in shard order (the same on every rank).
        if let Some(s) = &mut self.shards {
            let all = s.gather(&ep_sums)?;
            let mut total = [0f64; 4];
            for row in &all {
                for (t, v) in total.iter_mut().zip(row) {
                    *t += v;
                }
            }
            ep_sums = vec![total];
            ev = s.gather(&ev)?;
        }
        Ok((ep_sums, ev))
    }

    /// Each agent's metrics (`None` for a stopped one) and the episodes of
    /// all agents; the agents' episode counts and last statistics go to `staged`.
    fn agent_metrics_of(
        &self,
        update: u32,
        elapsed: f64,
        ep_sums: &[[f64; 4]],
        ev: &[[f32; 4]],
        learned: &Learned,
        staged: &mut Staged,
    ) -> (Vec<Option<Metrics>>, u32) {
        let t = &self.cfg.train;
        let k_agents = self.agents.len();
        let e = t.num_envs / k_agents as u32;
        let groups = ev.len() / k_agents;
        let agent_steps = e as u64 * t.rollout_len as u64;
        let batch = agent_steps as f64;
        let steps = learned.steps as f64;
        let mut all_episodes = 0u32;
        let mut agent_metrics = Vec::with_capacity(k_agents);
        for (k, s) in staged.states.iter_mut().enumerate() {
            // Counts are whole numbers, exact in f64.
            let [episodes, ret, targets, collisions] = ep_sums[k];
            let (episodes, targets, collisions) =
                (episodes as u64, targets as u64, collisions as u64);
            if episodes > 0 {
                let n_ep = episodes as f64;
                s.last_episode_stats = [
                    Some(ret / n_ep),
                    Some(targets as f64 / n_ep),
                    Some(collisions as f64 / n_ep),
                ];
            }
            s.episodes += episodes;
            all_episodes += episodes as u32;
            let rows = &ev[k * groups..(k + 1) * groups];
            let sum = |c: usize| rows.iter().map(|r| r[c] as f64).sum::<f64>();
            let var_y = sum(1) / batch - (sum(0) / batch).powi(2);
            let var_e = sum(3) / batch - (sum(2) / batch).powi(2);
            let st = &learned.stat_sums[k];
            agent_metrics.push(s.stopped.is_none().then(|| Metrics {
                update,
                env_steps: agent_steps * update as u64,
                sps: agent_steps as f64 / elapsed.max(1e-9),
                episodes: episodes as u32,
                mean_return: s.last_episode_stats[0],
                targets_per_episode: s.last_episode_stats[1],
                collisions_per_episode: s.last_episode_stats[2],
                actor_loss: st[STAT_ACTOR_LOSS] / steps,
                critic_loss: st[STAT_CRITIC_LOSS] / steps,
                entropy: st[STAT_ENTROPY] / steps,
                approx_kl: st[STAT_APPROX_KL] / steps,
                clip_frac: st[STAT_CLIP_FRAC] / steps,
                explained_variance: (var_y > 0.0).then(|| 1.0 - var_e / var_y),
                grad_norm: learned.grad_norm_sums[k] / steps,
                lr: learned.lrs[k],
            }));
        }
        (agent_metrics, all_episodes)
    }

    /// A sharded run's ranks agree on the parameters and Adam's state, and
    /// at the run's last update the exchange is probed once more.
    pub(super) fn check_shards_synced(&mut self, update: u32, staged: &Staged) -> Result<()> {
        if let Some(s) = &mut self.shards {
            s.check_synced(update, &staged.params, &staged.states[0].adam.state_bytes())?;
        }
        if let Some(s) = self
            .shards
            .as_mut()
            .filter(|_| update == self.cfg.train.updates)
        {
            let row = self.dims.grad_row();
            s.probe(&vec![0f32; s.local as usize * row], row)?;
        }
        Ok(())
    }

    /// Keeps what a successful update changed; the run's metrics.
    pub(super) fn keep(&mut self, update: u32, staged: Staged, done: UpdateDone) -> Metrics {
        self.update = update;
        self.params = staged.params;
        for (a, s) in self.agents.iter_mut().zip(staged.states) {
            a.state = s;
        }
        self.last_agent_metrics = done.agent_metrics;
        self.last_timing = done.timing;
        done.metrics
    }

    /// The run's state now: one checkpoint per agent, each the state of the
    /// single-agent run that agent reproduces (env states read back from the engine).
    pub fn agent_checkpoints(&mut self) -> Result<Vec<Checkpoint>> {
        let mut rec = Recording::default();
        let (state_id, maps_id) = (
            rec.download(self.b.env.env_state),
            rec.download(self.b.env.maps),
        );
        let mut out = on_device(self.engine.run(&rec), "reading the env state back")?;
        let e = (self.cfg.train.num_envs / self.cfg.population.agents) as usize;
        let map_len = 2 * self.dims.map_words() as usize;
        let mut states: Vec<EnvState> = out.take(state_id, self.n_envs as usize)?;
        let mut maps: Vec<u32> = out.take(maps_id, states.len() * map_len)?;
        // Every shard's envs, in order: on every rank, since the gather is collective.
        if let Some(s) = &mut self.shards {
            states = s.gather(&states)?;
            maps = s.gather(&maps)?;
        }
        let p = self.dims.agent_params() as usize;
        let steps_per_update = (e * self.cfg.train.rollout_len as usize) as u64;
        Ok(self
            .agents
            .iter()
            .enumerate()
            .map(|(k, a)| Checkpoint {
                config: a.cfg.clone(),
                update: self.update,
                env_steps: steps_per_update * self.update as u64,
                episodes: a.state.episodes,
                last_episode_stats: a.state.last_episode_stats,
                params: self.params[k * p..(k + 1) * p].to_vec(),
                adam: a.state.adam.clone(),
                env_state: states[k * e..(k + 1) * e].to_vec(),
                maps: maps[k * e * map_len..(k + 1) * e * map_len].to_vec(),
                bank: self.bank.clone(),
                engine: self.engine.results_id(),
                stopped: a.state.stopped.clone(),
            })
            .collect())
    }

    /// The run's state now, for a run of one agent.
    pub fn checkpoint(&mut self) -> Result<Checkpoint> {
        if self.agents.len() != 1 {
            bail!(
                Input,
                "a population has one checkpoint per agent: use agent_checkpoints"
            );
        }
        Ok(self.agent_checkpoints()?.remove(0))
    }

    /// Takes each agent's parameters and state from its checkpoint and
    /// puts the envs on the engine as the checkpoints hold them.
    pub(super) fn restore(&mut self, cks: &[Checkpoint]) -> Result<()> {
        let map_len = 2 * self.dims.map_words() as usize;
        let mut states = Vec::new();
        let mut maps = Vec::new();
        for (k, ck) in cks.iter().enumerate() {
            self.restore_agent(k, ck, &cks[0])?;
            states.extend_from_slice(&ck.env_state);
            maps.extend_from_slice(&ck.maps);
        }
        self.update = cks[0].update;
        if let Some(s) = &self.shards {
            let (first, n) = (s.first_env() as usize, s.local_envs() as usize);
            states = states[first..first + n].to_vec();
            maps = maps[first * map_len..(first + n) * map_len].to_vec();
        }
        let mut rec = Recording::default();
        rec.upload(self.b.env.env_state, &states);
        rec.upload(self.b.env.maps, &maps);
        on_device(self.engine.run(&rec), "restoring the environments").map(|_| ())
    }

    /// Agent `k` from its checkpoint `ck`, once it is known to belong to
    /// this population at the update of `first` (agent 0's).
    fn restore_agent(&mut self, k: usize, ck: &Checkpoint, first: &Checkpoint) -> Result<()> {
        let p = self.dims.agent_params() as usize;
        let e = (self.cfg.train.num_envs / self.cfg.population.agents) as usize;
        let map_len = 2 * self.dims.map_words() as usize;
        // The run's total may have changed since (--updates on a resume).
        let mut own = self.agents[k].cfg.config().clone();
        own.train.updates = ck.config.train.updates;
        if ck.update != first.update || ck.config != own {
            bail!(
                Checkpoint,
                "the checkpoint of agent {k} (update {}) does not belong to this population at update {}",
                ck.update,
                first.update
            );
        }
        let sizes = [
            ("parameters", ck.params.len(), p),
            ("Adam first moments", ck.adam.m.len(), p),
            ("Adam second moments", ck.adam.v.len(), p),
            ("env states", ck.env_state.len(), e),
            ("map words", ck.maps.len(), e * map_len),
        ];
        if let Some((what, got, want)) = sizes.iter().find(|(_, got, want)| got != want) {
            bail!(
                Checkpoint,
                "the checkpoint of agent {k} holds {got} {what} where its config needs {want}"
            );
        }
        if ck.bank != first.bank {
            bail!(
                Checkpoint,
                "the checkpoint of agent {k} holds other file maps than agent 0's"
            );
        }
        self.params[k * p..(k + 1) * p].copy_from_slice(&ck.params);
        self.agents[k].state = AgentState {
            adam: ck.adam.clone(),
            episodes: ck.episodes,
            last_episode_stats: ck.last_episode_stats,
            stopped: ck.stopped.clone(),
        };
        Ok(())
    }
}
