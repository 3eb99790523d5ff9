//! ROLLOUT: the envs are copied aside (to put back if the update fails),
//! then every env runs T steps under its agent's current policy, recorded
//! to go out with LEARN's first submission.

use super::{device, Trainer};
use crate::engine::consts::ENV_THREADS;
use crate::engine::recording::{DownloadId, Recording};
use crate::Result;
use std::borrow::Cow;

impl Trainer {
    /// Records the rollout into `rec`; the episode statistics' download.
    pub(super) fn record_rollout(&self, rec: &mut Recording) -> DownloadId {
        let (b, dims) = (&self.b, &self.dims);
        rec.upload(b.params, &self.kernel_params(&self.params));
        rec.copy(b.env.env_state, b.env.env_state_before);
        rec.copy(b.env.maps, b.env.maps_before);
        for r in &b.ranges {
            rec.dispatch(dims, self.n_envs.div_ceil(ENV_THREADS), b.rollout(*r));
        }
        rec.download(b.env.ep_stats)
    }

    /// `params` (`[K][agent_params]`) as the kernels read them: a sharded
    /// run's one agent repeated for each of its shard blocks.
    pub(super) fn kernel_params<'a>(&self, params: &'a [f32]) -> Cow<'a, [f32]> {
        match self.agents.len() == self.blocks {
            true => Cow::Borrowed(params),
            false => Cow::Owned(params.repeat(self.blocks)),
        }
    }

    /// Puts the envs back as the last rollout found them.
    pub(super) fn restore_envs(&mut self) -> Result<()> {
        let mut rec = Recording::default();
        rec.copy(self.b.env.env_state_before, self.b.env.env_state);
        rec.copy(self.b.env.maps_before, self.b.env.maps);
        self.engine.run(&rec).map_err(device)?;
        Ok(())
    }
}
