//! The processes of a sharded run other than rank 0: they train their
//! shards in step with rank 0's [`super::Run`] and write nothing.

use super::{failed, Plan};
use crate::device::Opened;
use crate::dist::Transport;
use crate::error::Result;

/// Trains this process's shards of `plan` to the last update, taking part in
/// every exchange rank 0's run makes (its checkpoints gather every shard's
/// envs, so they are taken here too, at the same updates). Returns the
/// updates done.
pub fn follow(plan: Plan, device: Opened, transport: Box<dyn Transport>) -> Result<u32> {
    let mut trainer = plan.trainer(device.engine, Some(transport), &mut Vec::new())?;
    let (total, every) = (plan.cfg.train.updates, plan.cfg.run.checkpoint_every);
    while trainer.updates_done() < total {
        failed(trainer.update())?;
        let done = trainer.updates_done();
        // The cadence of Run::step_inner (a sharded run takes no stop requests).
        if done == total || (every > 0 && done % every == 0) {
            failed(trainer.agent_checkpoints())?;
        }
    }
    Ok(trainer.updates_done())
}
