//! The one validation of a config ([`Config::check`]): every range, the
//! batch's split into minibatches, the shards, and each agent's own config,
//! into a [`Checked`] that carries what it derived.

use crate::config::{range, Checked, Config, MapKind, PopulationConfig, Sizes, TargetShown};
use crate::{bail, Error, Result};

impl Config {
    /// Validates this config, once: a [`Checked`] holds it with the sizes and
    /// agent configs validation derived, and is what every engine user takes.
    pub fn check(self) -> Result<Checked> {
        self.check_env()?;
        self.check_train()?;
        self.check_population()?;
        if self.train.shards != 1 {
            self.check_shards()?;
        }
        let pop = &self.population;
        // Every agent's own config must be valid too (sweep values, sizes per
        // agent); a config of one agent without sweeps is its own agent.
        let agents = match pop.agents == 1 && pop.sweep.is_empty() {
            true => Vec::new(),
            false => self.agent_configs()?,
        };
        let sizes = self.sizes_checked()?;
        Ok(Checked::new(self, sizes, agents))
    }

    fn check_env(&self) -> Result<()> {
        let e = &self.env;
        range("env.width", e.width, 4, 64)?;
        range("env.height", e.height, 4, 64)?;
        range("env.rays", e.rays, 0, 16)?;
        range("env.ray_range", e.ray_range, 1, 64)?;
        range("env.max_steps", e.max_steps, 1, 1 << 30)?;
        if let TargetShown::Steps(k) = e.target_shown {
            if k == 0 || k > e.max_steps {
                bail!(
                    Input,
                    "env.target_shown = {k} is out of range: use \"always\" or 1..={} (steps, at most env.max_steps)",
                    e.max_steps
                );
            }
        }
        if !(0.01..=std::f32::consts::PI).contains(&e.turn) {
            bail!(
                Input,
                "env.turn = {} is out of range: use 0.01..=3.14159 (radians)",
                e.turn
            );
        }
        if !(0.01..=1.0).contains(&e.speed) {
            bail!(
                Input,
                "env.speed = {} is out of range: use 0.01..=1 (cells per step)",
                e.speed
            );
        }
        if !(0.1..=2.0).contains(&e.goal_radius) {
            bail!(
                Input,
                "env.goal_radius = {} is out of range: use 0.1..=2 (cells)",
                e.goal_radius
            );
        }
        if e.map == MapKind::File && e.map_file.is_empty() {
            bail!(
                Input,
                "env.map = \"file\" needs env.map_file = \"PATH\" naming an ASCII map file"
            );
        }
        if !(0.0..=0.9).contains(&e.density) {
            bail!(
                Input,
                "env.density = {} is out of range: use 0..=0.9",
                e.density
            );
        }
        if !(0.0..=1.0).contains(&e.min_reachable) {
            bail!(
                Input,
                "env.min_reachable = {} is out of range: use 0..=1 (a fraction of the map's free cells; 0 keeps every map with a reachable target)",
                e.min_reachable
            );
        }
        for (name, v) in [
            ("env.progress", e.progress),
            ("env.step_cost", e.step_cost),
            ("env.collision", e.collision),
            ("env.goal", e.goal),
        ] {
            if !v.is_finite() {
                bail!(Input, "{name} = {v} must be a finite number");
            }
        }
        Ok(())
    }

    fn check_train(&self) -> Result<()> {
        let t = &self.train;
        if self.agent.hidden.len() != 2 {
            bail!(
                Input,
                "agent.hidden = {:?}: give exactly two hidden layer sizes, e.g. [8, 8]",
                self.agent.hidden
            );
        }
        for &h in &self.agent.hidden {
            range("agent.hidden[i]", h, 1, 64)?;
        }
        range("train.num_envs", t.num_envs, 1, 1 << 24)?;
        range("train.rollout_len", t.rollout_len, 1, 1 << 16)?;
        range("train.epochs", t.epochs, 1, 1000)?;
        range("train.updates", t.updates, 1, 1 << 30)?;
        if (t.num_envs as u64) * (t.rollout_len as u64) > (1u64 << 31) {
            bail!(
                Input,
                "train.num_envs * train.rollout_len = {} samples is too many: keep it under 2^31",
                t.num_envs as u64 * t.rollout_len as u64
            );
        }
        if !(t.lr > 0.0 && t.lr.is_finite()) {
            bail!(Input, "train.lr = {} must be a positive number", t.lr);
        }
        for (name, v) in [("train.gamma", t.gamma), ("train.gae_lambda", t.gae_lambda)] {
            if !(0.0..=1.0).contains(&v) {
                bail!(Input, "{name} = {v} is out of range: use 0..=1");
            }
        }
        for (name, v) in [
            ("train.clip_coef", t.clip_coef),
            ("train.vf_coef", t.vf_coef),
            ("train.ent_coef", t.ent_coef),
            ("train.max_grad_norm", t.max_grad_norm),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                bail!(Input, "{name} = {v} must be a number >= 0");
            }
        }
        for (name, v) in [
            ("train.adam_beta1", t.adam_beta1),
            ("train.adam_beta2", t.adam_beta2),
        ] {
            if !(0.0..1.0).contains(&v) {
                bail!(Input, "{name} = {v} is out of range: use 0..1");
            }
        }
        if t.adam_eps.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
            bail!(Input, "train.adam_eps = {} must be > 0", t.adam_eps);
        }
        Ok(())
    }

    fn check_population(&self) -> Result<()> {
        let t = &self.train;
        range("run.keep_checkpoints", self.run.keep_checkpoints, 1, 1000)?;
        let pop = &self.population;
        range(
            "population.agents",
            pop.agents,
            1,
            crate::engine::shaders::MAX_AGENTS,
        )?;
        if t.num_envs % pop.agents != 0 {
            bail!(
                Input,
                "train.num_envs = {} does not split evenly over population.agents = {}: each agent needs the same number of envs, e.g. --set train.num_envs={}",
                t.num_envs,
                pop.agents,
                pop.agents * (t.num_envs / pop.agents).max(1)
            );
        }
        Ok(())
    }

    fn sizes_checked(&self) -> Result<Sizes> {
        let t = &self.train;
        let batch = t.num_envs * t.rollout_len;
        let (minibatch, minibatches) = match t.minibatch_size {
            Some(mb) => {
                if mb == 0 || batch % mb != 0 {
                    bail!(Input, "train.minibatch_size = {mb} does not divide the batch num_envs * rollout_len = {batch}");
                }
                (mb, batch / mb)
            }
            None => {
                if t.minibatches == 0 || batch % t.minibatches != 0 {
                    bail!(Input, "train.minibatches = {} does not divide the batch num_envs * rollout_len = {batch}", t.minibatches);
                }
                (batch / t.minibatches, t.minibatches)
            }
        };
        Ok(Sizes {
            batch,
            minibatch,
            minibatches,
        })
    }

    /// `train.shards`: S shards of equal size, each giving every minibatch
    /// the same number of samples.
    fn check_shards(&self) -> Result<()> {
        let (t, s) = (&self.train, self.train.shards);
        range("train.shards", s, 1, t.num_envs)?;
        if self.population.agents != 1 || !self.population.sweep.is_empty() {
            bail!(Input, "train.shards = {s} shards one agent's envs: it does not combine with a population (population.agents, population.sweep)");
        }
        if t.num_envs % s != 0 {
            bail!(
                Input,
                "train.num_envs = {} does not split into train.shards = {s} equal shards: use a multiple of {s}, e.g. --set train.num_envs={}",
                t.num_envs,
                s * (t.num_envs / s).max(1)
            );
        }
        let sizes = self.sizes_checked()?;
        let per_shard = t.num_envs / s * t.rollout_len;
        if per_shard % sizes.minibatches != 0 {
            bail!(
                Input,
                "a shard's {per_shard} samples (num_envs / shards * rollout_len) do not split into {} minibatch slices: every minibatch takes the same number from each of the train.shards = {s} shards",
                sizes.minibatches
            );
        }
        Ok(())
    }

    /// Each agent's own config: the single-agent run that agent k of this
    /// population reproduces bit for bit. It has train.num_envs / agents envs,
    /// the sweep's values of combination k mod C (the cross product's size C,
    /// first sweep slowest), and seed train.seed + k, or when the seed is
    /// swept the swept seed + 1000003 * (k / C).
    fn agent_configs(&self) -> Result<Vec<Checked>> {
        let sweeps = self.sweeps()?;
        let combos = self.combinations()?;
        let k_agents = self.population.agents as usize;
        if k_agents % combos != 0 {
            bail!(
                Input,
                "population.agents = {k_agents} is not a multiple of the sweep's {combos} combinations: use --agents {} (or a multiple)",
                combos
            );
        }
        let mut base = self.clone();
        base.population = PopulationConfig::default();
        base.train.num_envs = self.train.num_envs / self.population.agents;
        if k_agents > 1 {
            base.clone().check().map_err(|e| {
                Error::input(format!(
                    "each of the {k_agents} agents has train.num_envs / agents = {} envs: {e}",
                    base.train.num_envs
                ))
            })?;
        }
        (0..k_agents)
            .map(|k| {
                let mut sets = Vec::new();
                let mut rest = k % combos;
                let mut seed_swept = false;
                for (i, s) in sweeps.iter().enumerate() {
                    let inner: usize = sweeps[i + 1..].iter().map(|s| s.values.len()).product();
                    let v = &s.values[rest / inner];
                    rest %= inner;
                    seed_swept |= s.key == "train.seed";
                    sets.push(format!("{}={v}", s.key));
                }
                let mut cfg = base.with_overrides(&sets).map_err(|e| {
                    Error::input(format!(
                        "agent {k} of the population ({}): {e}",
                        sets.join(", ")
                    ))
                })?;
                let replicate = (k / combos) as u32;
                cfg.set_seed(if seed_swept {
                    cfg.train
                        .seed
                        .wrapping_add(replicate.wrapping_mul(1_000_003))
                } else {
                    self.train.seed.wrapping_add(k as u32)
                });
                Ok(cfg)
            })
            .collect()
    }
}
