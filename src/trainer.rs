//! One update at a time (DESIGN section 3): ROLLOUT, ADVANTAGE, LEARN, as
//! recordings that run on either engine; Adam on the host.

use crate::adam::{annealed_lr, clip_grad_norm, Adam};
use crate::checkpoint::Checkpoint;
use crate::config::{Algo, Config, GaeKernel, Sizes};
use crate::layout::*;
use crate::metrics::Metrics;
use crate::model::{init_params, HostRng};
use crate::recording::{BufferId, BufferKind, Engine, Recording};
use crate::shaders::{Kernel, ShaderDims, N_STATS};
use anyhow::{bail, Context};
use std::time::Instant;

/// Workgroups of the explained-variance partial sums (ev_partials.wgsl EV_GROUPS).
const EV_GROUPS: usize = 64;

/// The engine's buffers for one run; shapes in the comments.
struct Buffers {
    envp: BufferId,
    /// [K][agent_params]
    params: BufferId,
    /// [N]
    env_state: BufferId,
    /// [N][2][map_words]
    maps: BufferId,
    /// [N]
    ep_stats: BufferId,
    /// [T][N][obs_dim]
    obs: BufferId,
    /// [T][N]
    transitions: BufferId,
    /// [N]
    last_value: BufferId,
    gaep: BufferId,
    /// [T][N] (advantage, return)
    adv_ret: BufferId,
    /// [EV_GROUPS] partial sums
    ev_out: BufferId,
    /// [batch] sample order of the epoch
    perm: BufferId,
    /// [minibatches] (mean, 1/(std + eps))
    adv_norm: BufferId,
    gradp: BufferId,
    /// [n_blocks][agent_params + N_STATS]
    partials: BufferId,
    /// One StepRange uniform per rollout dispatch.
    ranges: Vec<BufferId>,
    /// [agent_params + N_STATS]
    grad: BufferId,
    /// [file_maps][map_words] the map file's maps (one word when unused).
    bank: BufferId,
}

/// Trains one agent on `num_envs` envs; the layout already carries an agent
/// index (params [K][P], envs in blocks per agent) with K = 1.
pub struct Trainer {
    cfg: Config,
    dims: ShaderDims,
    sizes: Sizes,
    engine: Box<dyn Engine>,
    b: Buffers,
    params: Vec<f32>,
    params_dirty: bool,
    adam: Adam,
    update: u32,
    env_steps: u64,
    episodes: u64,
    last_episode_stats: [Option<f64>; 3],
    use_scan: bool,
    last_timing: UpdateTiming,
    buffer_bytes: u64,
    /// [file_maps][map_words] the map file's maps (empty for other generators).
    bank: Vec<u32>,
}

/// Where the last update's wall time went.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateTiming {
    /// The whole update.
    pub total_s: f64,
    /// Inside the engine: uploads, submits, kernels and readbacks (the CPU
    /// backend: the twins). The rest is the host's: Adam, clipping, shuffles.
    pub engine_s: f64,
}

impl Trainer {
    /// Sets up buffers, initial parameters and every env on `engine`.
    pub fn new(cfg: Config, engine: Box<dyn Engine>) -> anyhow::Result<Self> {
        let bank = crate::mapfile::load(&cfg)?;
        Self::with_map_bank(cfg, engine, bank)
    }

    /// [`Trainer::new`] with the map file's maps already read
    /// ([`crate::mapfile::load`]; empty unless `env.map = "file"`).
    pub fn with_map_bank(
        cfg: Config,
        engine: Box<dyn Engine>,
        bank: Vec<u32>,
    ) -> anyhow::Result<Self> {
        let mut trainer = Self::with_buffers(cfg, engine, bank)?;
        let n = trainer.cfg.train.num_envs;
        let b = &trainer.b;
        let mut rec = Recording::default();
        rec.dispatch(
            Kernel::EnvReset,
            n.div_ceil(64),
            &[b.envp, b.env_state, b.maps, b.bank],
        );
        trainer
            .engine
            .run(&rec)
            .context("starting the environments")?;
        Ok(trainer)
    }

    /// Continues the run a checkpoint holds, on `engine`; with the engine that
    /// wrote it, the run goes on bit for bit as if it had never stopped.
    pub fn from_checkpoint(ck: &Checkpoint, engine: Box<dyn Engine>) -> anyhow::Result<Self> {
        // The maps a file-map run trained on travel with its checkpoints.
        let mut trainer = Self::with_buffers(ck.config.clone(), engine, ck.bank.clone())?;
        trainer.params = ck.params.clone();
        trainer.adam = ck.adam.clone();
        trainer.update = ck.update;
        trainer.env_steps = ck.env_steps;
        trainer.episodes = ck.episodes;
        trainer.last_episode_stats = ck.last_episode_stats;
        let b = &trainer.b;
        let mut rec = Recording::default();
        rec.upload(b.env_state, &ck.env_state);
        rec.upload(b.maps, &ck.maps);
        trainer
            .engine
            .run(&rec)
            .context("restoring the environments")?;
        Ok(trainer)
    }

    /// The run's state now, env states read back from the engine.
    pub fn checkpoint(&mut self) -> anyhow::Result<Checkpoint> {
        let mut rec = Recording::default();
        rec.download(self.b.env_state);
        rec.download(self.b.maps);
        let out = self
            .engine
            .run(&rec)
            .context("reading the env state back")?;
        let n = self.cfg.train.num_envs as usize;
        let maps_len = n * 2 * self.dims.map_words() as usize;
        Ok(Checkpoint {
            config: self.cfg.clone(),
            update: self.update,
            env_steps: self.env_steps,
            episodes: self.episodes,
            last_episode_stats: self.last_episode_stats,
            params: self.params.clone(),
            adam: self.adam.clone(),
            env_state: bytemuck::pod_collect_to_vec(&out[0][..n * std::mem::size_of::<EnvState>()]),
            maps: bytemuck::pod_collect_to_vec(&out[1][..maps_len * 4]),
            bank: self.bank.clone(),
            engine: self.engine.results_id(),
        })
    }

    /// Buffers, uniforms and initial parameters; the envs are not started.
    fn with_buffers(
        cfg: Config,
        mut engine: Box<dyn Engine>,
        bank: Vec<u32>,
    ) -> anyhow::Result<Self> {
        cfg.validate()?;
        let dims = cfg.shader_dims();
        let sizes = cfg.sizes();
        let t = &cfg.train;
        let (n, tl) = (t.num_envs as u64, t.rollout_len as u64);
        let p = dims.agent_params() as u64;
        let row = p + N_STATS as u64;
        let n_blocks = sizes.minibatch.div_ceil(dims.grad_block()) as u64;
        check_fits(&cfg, &*engine)?;
        let obs_bytes = tl * n * dims.obs_dim() as u64 * 4;
        let e = &mut *engine;
        let allocated = std::cell::Cell::new(0u64);
        let storage = |e: &mut dyn Engine, label: &str, bytes: u64| {
            allocated.set(allocated.get() + bytes);
            e.create_buffer(label, bytes, BufferKind::Storage)
        };
        let mut b = Buffers {
            envp: e.create_buffer(
                "envp",
                std::mem::size_of::<EnvParams>() as u64,
                BufferKind::Uniform,
            )?,
            params: storage(e, "params", p * 4)?,
            env_state: storage(e, "env_state", n * std::mem::size_of::<EnvState>() as u64)?,
            maps: storage(e, "maps", n * 2 * dims.map_words() as u64 * 4)?,
            ep_stats: storage(
                e,
                "ep_stats",
                n * std::mem::size_of::<EpisodeStats>() as u64,
            )?,
            obs: storage(e, "obs", obs_bytes)?,
            transitions: storage(
                e,
                "transitions",
                tl * n * std::mem::size_of::<Transition>() as u64,
            )?,
            last_value: storage(e, "last_value", n * 4)?,
            gaep: e.create_buffer(
                "gaep",
                std::mem::size_of::<GaeParams>() as u64,
                BufferKind::Uniform,
            )?,
            adv_ret: storage(e, "adv_ret", tl * n * 8)?,
            ev_out: storage(e, "ev_out", EV_GROUPS as u64 * 16)?,
            perm: storage(e, "perm", sizes.batch as u64 * 4)?,
            adv_norm: storage(e, "adv_norm", sizes.minibatches as u64 * 8)?,
            gradp: e.create_buffer(
                "gradp",
                std::mem::size_of::<GradParams>() as u64,
                BufferKind::Uniform,
            )?,
            partials: storage(e, "partials", n_blocks * row * 4)?,
            grad: storage(e, "grad", row * 4)?,
            bank: storage(
                e,
                "map_bank",
                crate::kernels::bank_words(&bank).len() as u64 * 4,
            )?,
            ranges: Vec::new(),
        };
        let step_ranges =
            crate::shaders::step_ranges(t.rollout_len, dims.rollout_chunk(2 * cfg.env.ray_range));
        for _ in &step_ranges {
            b.ranges.push(engine.create_buffer(
                "range",
                std::mem::size_of::<StepRange>() as u64,
                BufferKind::Uniform,
            )?);
        }
        let params = init_params(&dims, cfg.agent.init, t.seed);
        let adam = Adam::new(params.len(), t.adam_beta1, t.adam_beta2, t.adam_eps);
        let use_scan = match t.gae {
            GaeKernel::Loop => false,
            GaeKernel::Scan => true,
            // The loop has one invocation per env; with few envs and long
            // rollouts the scan spreads each env over a workgroup.
            GaeKernel::Auto => t.num_envs <= 64 && t.rollout_len >= 256,
        };
        let mut rec = Recording::default();
        let mut envp = cfg.env_params(t.num_envs, t.num_envs);
        envp.file_maps = bank.len() as u32 / dims.map_words();
        rec.upload(b.envp, &[envp]);
        rec.upload(b.bank, crate::kernels::bank_words(&bank));
        rec.upload(b.gaep, &[cfg.gae_params()]);
        for (id, r) in b.ranges.iter().zip(&step_ranges) {
            rec.upload(*id, &[*r]);
        }
        engine.run(&rec).context("uploading the run's uniforms")?;
        Ok(Trainer {
            cfg,
            dims,
            sizes,
            engine,
            b,
            params,
            params_dirty: true,
            adam,
            update: 0,
            env_steps: 0,
            episodes: 0,
            last_episode_stats: [None; 3],
            use_scan,
            last_timing: UpdateTiming::default(),
            buffer_bytes: allocated.get(),
            bank,
        })
    }

    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The agent's parameters (layout in [`crate::model::tensors`]).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    pub fn adam(&self) -> &Adam {
        &self.adam
    }

    pub fn engine_name(&self) -> String {
        self.engine.describe()
    }

    /// Updates done so far.
    pub fn updates_done(&self) -> u32 {
        self.update
    }

    /// Where the last update's time went.
    pub fn last_timing(&self) -> UpdateTiming {
        self.last_timing
    }

    /// The engine, e.g. to switch profiling on.
    pub fn engine_mut(&mut self) -> &mut dyn Engine {
        &mut *self.engine
    }

    /// Bytes of every buffer this run allocated on the engine.
    pub fn buffer_bytes(&self) -> u64 {
        self.buffer_bytes
    }

    /// Env steps so far, all envs together.
    pub fn env_steps_done(&self) -> u64 {
        self.env_steps
    }

    /// Episodes finished so far, all envs together.
    pub fn episodes_done(&self) -> u64 {
        self.episodes
    }

    /// Runs one update and returns its metrics.
    pub fn update(&mut self) -> anyhow::Result<Metrics> {
        let start = Instant::now();
        let t = self.cfg.train.clone();
        let b = &self.b;
        self.update += 1;
        let lr = if t.anneal_lr {
            annealed_lr(t.lr, self.update, t.updates)
        } else {
            t.lr
        };
        let (n, tl) = (t.num_envs, t.rollout_len);

        // ROLLOUT: every env runs T steps under the current policy.
        let mut rec = Recording::default();
        if self.params_dirty {
            rec.upload(b.params, &self.params);
        }
        for r in &b.ranges {
            rec.dispatch(
                Kernel::Rollout,
                n.div_ceil(64),
                &[
                    b.envp,
                    b.params,
                    b.env_state,
                    b.maps,
                    b.ep_stats,
                    b.obs,
                    b.transitions,
                    b.last_value,
                    *r,
                    b.bank,
                ],
            );
        }
        rec.download(b.ep_stats);

        // ADVANTAGE: GAE newest to oldest, and the explained variance's sums.
        if self.use_scan {
            rec.dispatch(
                Kernel::GaeScan,
                n,
                &[b.gaep, b.transitions, b.last_value, b.adv_ret],
            );
        } else {
            rec.dispatch(
                Kernel::GaeLoop,
                n.div_ceil(64),
                &[b.gaep, b.transitions, b.last_value, b.adv_ret],
            );
        }
        rec.dispatch(
            Kernel::EvPartials,
            EV_GROUPS as u32,
            &[b.gaep, b.transitions, b.adv_ret, b.ev_out],
        );
        rec.download(b.ev_out);

        // LEARN: epochs x minibatches of gradient on the device, Adam here.
        let ppo = t.algo == Algo::Ppo;
        let mb = self.sizes.minibatch;
        let n_blocks = mb.div_ceil(self.dims.grad_block());
        let mut gradp = GradParams {
            agent: 0,
            mb_start: 0,
            mb_size: mb,
            mb_index: 0,
            n_blocks,
            loss: if ppo { LOSS_PPO } else { LOSS_A2C },
            norm_adv: (t.norm_adv && ppo) as u32,
            clip_vloss: (t.clip_vloss && ppo) as u32,
            clip_coef: t.clip_coef,
            vf_coef: t.vf_coef,
            ent_coef: t.ent_coef,
            inv_mb: 1.0 / mb as f32,
        };
        let row = self.dims.grad_row();
        let mut stat_sums = [0.0f64; N_STATS];
        let mut grad_norm_sum = 0.0;
        let mut first_out: Option<Vec<Vec<u8>>> = None;
        let mut steps_taken = 0u32;
        let mut engine_s = 0.0;
        for epoch in 0..t.epochs {
            let perm = permutation(self.sizes.batch, t.seed, self.update, epoch);
            rec.upload(b.perm, &perm);
            if gradp.norm_adv == 1 {
                rec.upload(b.gradp, &[gradp]);
                rec.dispatch(
                    Kernel::AdvStats,
                    self.sizes.minibatches,
                    &[b.gradp, b.perm, b.adv_ret, b.adv_norm],
                );
            }
            for m in 0..self.sizes.minibatches {
                gradp.mb_start = m * mb;
                gradp.mb_index = m;
                rec.upload(b.gradp, &[gradp]);
                rec.dispatch(
                    Kernel::Grad,
                    n_blocks,
                    &[
                        b.gradp,
                        b.params,
                        b.obs,
                        b.transitions,
                        b.adv_ret,
                        b.perm,
                        b.adv_norm,
                        b.partials,
                    ],
                );
                rec.dispatch(
                    Kernel::GradReduce,
                    row as u32,
                    &[b.gradp, b.partials, b.grad],
                );
                rec.download(b.grad);
                let submitted = Instant::now();
                let mut out = self.engine.run(&rec)?;
                engine_s += submitted.elapsed().as_secs_f64();
                rec = Recording::default();
                let grad_bytes = out.pop().expect("grad download");
                if first_out.is_none() {
                    first_out = Some(out);
                }
                let all: Vec<f32> = bytemuck::pod_collect_to_vec(&grad_bytes[..row * 4]);
                let (grad, stats) = all.split_at(self.dims.agent_params() as usize);
                let mut grad = grad.to_vec();
                if grad.iter().any(|g| !g.is_finite()) {
                    bail!("update {}, epoch {}, minibatch {}: the gradient is not finite (NaN or Inf); lower train.lr or set train.max_grad_norm", self.update, epoch + 1, m + 1);
                }
                grad_norm_sum += clip_grad_norm(&mut grad, t.max_grad_norm);
                for (s, v) in stat_sums.iter_mut().zip(stats) {
                    *s += *v as f64;
                }
                // A failed update ends the run (the CLI keeps the last good
                // checkpoint), so the step needs no copy to fall back on.
                self.adam.step(&mut self.params, &grad, lr);
                if let Some(i) = self.params.iter().position(|p| !p.is_finite()) {
                    bail!("update {}, epoch {}, minibatch {}: Adam made parameter {i} non-finite; lower train.lr", self.update, epoch + 1, m + 1);
                }
                rec.upload(b.params, &self.params);
                steps_taken += 1;
            }
        }
        // The last parameter upload is left in `rec`; the next update uploads them.
        self.params_dirty = true;

        let first = first_out.expect("at least one minibatch");
        let ep: Vec<EpisodeStats> = bytemuck::pod_collect_to_vec(
            &first[0][..n as usize * std::mem::size_of::<EpisodeStats>()],
        );
        let ev: Vec<[f32; 4]> = bytemuck::pod_collect_to_vec(&first[1][..EV_GROUPS * 16]);
        if let Some(short) = ep.iter().position(|s| s.steps != tl) {
            bail!(
                "update {}: env {short} ran {} of {tl} rollout steps: {} stopped the kernel early (a driver loop limit?); lower env.width/env.height",
                self.update,
                ep[short].steps,
                self.engine.describe()
            );
        }
        let (mut episodes, mut ret, mut targets, mut collisions) = (0u64, 0.0f64, 0u64, 0u64);
        for s in &ep {
            episodes += s.episodes as u64;
            ret += s.ret as f64;
            targets += s.targets as u64;
            collisions += s.collisions as u64;
        }
        if episodes > 0 {
            let e = episodes as f64;
            self.last_episode_stats = [
                Some(ret / e),
                Some(targets as f64 / e),
                Some(collisions as f64 / e),
            ];
        }
        self.episodes += episodes;
        let batch = self.sizes.batch as f64;
        let sum = |k: usize| ev.iter().map(|r| r[k] as f64).sum::<f64>();
        let var_y = sum(1) / batch - (sum(0) / batch).powi(2);
        let var_e = sum(3) / batch - (sum(2) / batch).powi(2);
        self.env_steps += n as u64 * tl as u64;
        let k = steps_taken as f64;
        let elapsed = start.elapsed().as_secs_f64();
        self.last_timing = UpdateTiming {
            total_s: elapsed,
            engine_s,
        };
        Ok(Metrics {
            update: self.update,
            env_steps: self.env_steps,
            sps: (n as f64 * tl as f64) / elapsed.max(1e-9),
            episodes: episodes as u32,
            mean_return: self.last_episode_stats[0],
            targets_per_episode: self.last_episode_stats[1],
            collisions_per_episode: self.last_episode_stats[2],
            actor_loss: stat_sums[STAT_ACTOR_LOSS] / k,
            critic_loss: stat_sums[STAT_CRITIC_LOSS] / k,
            entropy: stat_sums[STAT_ENTROPY] / k,
            approx_kl: stat_sums[STAT_APPROX_KL] / k,
            clip_frac: stat_sums[STAT_CLIP_FRAC] / k,
            explained_variance: (var_y > 0.0).then(|| 1.0 - var_e / var_y),
            grad_norm: grad_norm_sum / k,
            lr,
        })
    }
}

/// Fails, naming the largest `train.num_envs` that would fit, when a
/// buffer of `cfg` exceeds what `engine` can bind.
pub fn check_fits(cfg: &Config, engine: &dyn Engine) -> anyhow::Result<()> {
    let dims = cfg.shader_dims();
    let sizes = cfg.sizes();
    let t = &cfg.train;
    let (n, tl) = (t.num_envs as u64, t.rollout_len as u64);
    let row = dims.agent_params() as u64 + N_STATS as u64;
    let n_blocks = sizes.minibatch.div_ceil(dims.grad_block()) as u64;
    let obs_bytes = tl * n * dims.obs_dim() as u64 * 4;
    let max = engine.max_storage_bytes();
    let per_env = tl * (dims.obs_dim() as u64 * 4).max(std::mem::size_of::<Transition>() as u64);
    for (what, bytes) in [
        ("observations", obs_bytes),
        (
            "transitions",
            tl * n * std::mem::size_of::<Transition>() as u64,
        ),
    ] {
        if bytes > max {
            bail!(
                "the {what} buffer needs {bytes} bytes but {} binds at most {max}: the largest train.num_envs that fits at rollout_len {tl} is {}",
                engine.describe(),
                max / per_env
            );
        }
    }
    if n_blocks * row * 4 > max {
        bail!(
            "the gradient partials of a {}-sample minibatch need {} bytes but {} binds at most {max}: use more minibatches",
            sizes.minibatch,
            n_blocks * row * 4,
            engine.describe()
        );
    }
    Ok(())
}

/// The epoch's sample order: a Fisher-Yates shuffle seeded by (seed, update, epoch).
pub fn permutation(batch: u32, seed: u32, update: u32, epoch: u32) -> Vec<u32> {
    let mut rng = HostRng::new(
        seed as u64,
        0x5EED_0000_0000 | ((update as u64) << 16) | epoch as u64,
    );
    let mut perm: Vec<u32> = (0..batch).collect();
    for i in (1..batch as usize).rev() {
        let j = rng.below(i as u32 + 1) as usize;
        perm.swap(i, j);
    }
    perm
}
