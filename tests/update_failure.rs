//! A failed update leaves the trainer as it was: updates done, parameters,
//! Adam states, episodes, last metrics and the envs on the engine; trying
//! again gives what an unbroken run gives, bit for bit. On both engines.

mod common;
use common::*;
use gridnav::config::Checked;
use gridnav::engine::recording::{BufferId, BufferKind, Downloads, Engine, Recording};
use gridnav::learn::trainer::Trainer;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;

fn small(extra: &[&str]) -> Checked {
    config_with(
        &[
            "env.width=8",
            "env.height=8",
            "env.max_steps=12",
            "train.num_envs=32",
            "train.rollout_len=8",
            "train.epochs=2",
            "train.minibatches=2",
            "train.updates=5",
        ],
        extra,
    )
}

fn engine(on_gpu: bool) -> Box<dyn Engine> {
    if on_gpu {
        gpu()
    } else {
        cpu()
    }
}

/// Runs `inner`, failing (before it runs anything) the run whose 1-based
/// count equals `fail_on`.
struct Flaky {
    inner: Box<dyn Engine>,
    runs: Arc<AtomicU32>,
    fail_on: Arc<AtomicU32>,
}

impl Engine for Flaky {
    fn create_buffer(
        &mut self,
        label: &str,
        bytes: u64,
        kind: BufferKind,
    ) -> gridnav::Result<BufferId> {
        self.inner.create_buffer(label, bytes, kind)
    }
    fn release(&mut self, buffer: BufferId) {
        self.inner.release(buffer)
    }
    fn run(&mut self, rec: &Recording) -> gridnav::Result<Downloads> {
        let n = self.runs.fetch_add(1, Ordering::SeqCst) + 1;
        if n == self.fail_on.load(Ordering::SeqCst) {
            return Err(gridnav::Error::device(
                gridnav::error::DeviceFault::Lost,
                format!("run {n} failed on purpose"),
            ));
        }
        self.inner.run(rec)
    }
    pass_to_inner!(describe);
    fn results_id(&self) -> String {
        self.inner.results_id()
    }
    pass_to_inner!(max_storage_bytes);
    pass_to_inner!(profiling);
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn a_diverging_update_leaves_the_trainer_as_it_was() {
    for on_gpu in [false, true] {
        let cfg = small(&["train.lr=1e30", "train.max_grad_norm=0"]);
        let mut t = Trainer::new(cfg, engine(on_gpu)).unwrap();
        let before = t.checkpoint().unwrap();
        let params = bits(t.params());
        let err = t.update().unwrap_err();
        assert!(
            err.to_string().starts_with("update 1, epoch 1, minibatch "),
            "{err}"
        );
        assert_eq!(t.updates_done(), 0, "gpu = {on_gpu}");
        assert_eq!(t.env_steps_done(), 0);
        assert_eq!(t.episodes_done(), 0);
        assert_eq!(bits(t.params()), params);
        assert_eq!(t.agent_adam(0).unwrap(), &before.adam);
        assert_eq!(t.agent_adam(0).unwrap().step, 0);
        assert_eq!(t.agent_metrics(), &[None]);
        assert_eq!(t.agent_stopped(0).unwrap(), None);
        // The envs on the engine too: the rollout's steps were put back.
        assert!(
            t.checkpoint().unwrap() == before,
            "gpu = {on_gpu}: the checkpoint after the failed update differs"
        );
        // It fails the same way again, at the same update.
        let again = t.update().unwrap_err();
        assert_eq!(again.to_string(), err.to_string());
    }
}

#[test]
fn a_failed_run_leaves_the_trainer_as_it_was_and_the_retry_is_bit_identical() {
    for on_gpu in [false, true] {
        let cfg = small(&["env.map=\"random\""]);
        let runs = Arc::new(AtomicU32::new(0));
        let fail_on = Arc::new(AtomicU32::new(0));
        let flaky = Flaky {
            inner: engine(on_gpu),
            runs: runs.clone(),
            fail_on: fail_on.clone(),
        };
        let mut t = Trainer::new(cfg.clone(), Box::new(flaky)).unwrap();
        let mut plain = Trainer::new(cfg, engine(on_gpu)).unwrap();
        let runs_before = runs.load(Ordering::SeqCst);
        let mut m = t.update().unwrap();
        // One submission per minibatch: 2 epochs x 2 minibatches.
        assert_eq!(runs.load(Ordering::SeqCst) - runs_before, 4);
        plain.update().unwrap();
        let after_one = t.checkpoint().unwrap();
        // Each update submits 4 runs (2 epochs x 2 minibatches); the first
        // carries the rollout and GAE. Fail the second (the envs have stepped)
        // and then the first (nothing ran).
        for nth in [2, 1] {
            fail_on.store(runs.load(Ordering::SeqCst) + nth, Ordering::SeqCst);
            let err = t.update().unwrap_err();
            assert!(err.to_string().contains("failed on purpose"), "{err}");
            assert_eq!(t.updates_done(), 1, "gpu = {on_gpu}, run {nth}");
            assert!(
                t.checkpoint().unwrap() == after_one,
                "gpu = {on_gpu}, run {nth}: the checkpoint after the failed update differs"
            );
            let mut last = t.agent_metrics()[0].clone().unwrap();
            last.sps = 0.0;
            m.sps = 0.0;
            assert_eq!(last, m, "the last metrics are still update 1's");
        }
        let mut want = m.clone();
        for _ in 0..2 {
            let mut got = t.update().unwrap();
            want = plain.update().unwrap();
            got.sps = 0.0;
            want.sps = 0.0;
            assert_eq!(got, want, "gpu = {on_gpu}");
        }
        assert_eq!(want.update, 3);
        assert!(
            t.checkpoint().unwrap() == plain.checkpoint().unwrap(),
            "gpu = {on_gpu}: the retried run's checkpoint differs from the unbroken run's"
        );
    }
}
