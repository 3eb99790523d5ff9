//! A trainer refuses what it cannot do with the caller's error, never a
//! panic, and a trainer that cannot be set up hands its engine back with
//! every buffer it made released, ready for another run.

mod common;
use common::*;
use gridnav::config::Checked;
use gridnav::engine::recording::{BufferId, BufferKind, Downloads, Engine, Recording};
use gridnav::learn::trainer::{EngineBack, Trainer};
use gridnav::ErrorKind;
use std::sync::atomic::{AtomicI64, AtomicU32, Ordering};
use std::sync::Arc;

fn small(sets: &[&str]) -> Checked {
    config_with(
        &[
            "env.width=8",
            "env.height=8",
            "env.map=\"open\"",
            "train.num_envs=16",
            "train.rollout_len=8",
            "train.minibatches=2",
            "train.updates=2",
        ],
        sets,
    )
}

/// The CPU engine, failing the buffer creation after `budget` of them, and
/// counting the buffers alive.
struct Limited {
    inner: Box<dyn Engine>,
    budget: Arc<AtomicU32>,
    live: Arc<AtomicI64>,
}

impl Engine for Limited {
    fn create_buffer(
        &mut self,
        label: &str,
        bytes: u64,
        kind: BufferKind,
    ) -> gridnav::Result<BufferId> {
        if self.budget.load(Ordering::SeqCst) == 0 {
            return Err(gridnav::Error::device(
                gridnav::error::DeviceFault::OutOfMemory,
                format!("no memory left for {label} on purpose"),
            ));
        }
        self.budget.fetch_sub(1, Ordering::SeqCst);
        self.live.fetch_add(1, Ordering::SeqCst);
        self.inner.create_buffer(label, bytes, kind)
    }
    fn release(&mut self, buffer: BufferId) {
        self.live.fetch_sub(1, Ordering::SeqCst);
        self.inner.release(buffer)
    }
    fn run(&mut self, rec: &Recording) -> gridnav::Result<Downloads> {
        self.inner.run(rec)
    }
    pass_to_inner!(describe);
    pass_to_inner!(max_storage_bytes);
    pass_to_inner!(profiling);
}

#[test]
fn agents_out_of_range_are_the_callers_error() {
    let t = Trainer::new(small(&["population.agents=2"]), cpu()).unwrap();
    assert_eq!(t.agent_count(), 2);
    assert!(t.agent_params(1).is_ok() && t.agent_config(1).is_ok());
    let kinds = [
        t.agent_config(2).err().map(|e| e.kind()),
        t.agent_params(2).err().map(|e| e.kind()),
        t.agent_adam(7).err().map(|e| e.kind()),
        t.agent_stopped(usize::MAX).err().map(|e| e.kind()),
    ];
    assert_eq!(kinds, [Some(ErrorKind::Input); 4]);
    let msg = t.agent_params(2).unwrap_err().to_string();
    assert!(msg.contains("agent 2") && msg.contains("2 agents"), "{msg}");
}

#[test]
fn a_failed_setup_gives_the_engine_back_with_nothing_left_on_it() {
    let (budget, live) = (Arc::new(AtomicU32::new(5)), Arc::new(AtomicI64::new(0)));
    let engine = Limited {
        inner: cpu(),
        budget: budget.clone(),
        live: live.clone(),
    };
    // The sixth buffer fails: the five made before it are released.
    let EngineBack { error, engine } = Trainer::new(small(&[]), Box::new(engine))
        .err()
        .expect("the sixth buffer fails");
    assert!(error.to_string().contains("on purpose"), "{error}");
    assert_eq!(
        error.kind(),
        ErrorKind::Device(gridnav::error::DeviceFault::OutOfMemory)
    );
    assert_eq!(live.load(Ordering::SeqCst), 0);
    // A config the trainer refuses before it creates anything gives it back too.
    let bad_bank = Trainer::with_map_bank(small(&[]), engine, vec![0; 5])
        .err()
        .expect("five words are no maps");
    assert_eq!(bad_bank.error.kind(), ErrorKind::Input);
    // The engine it gave back runs a whole training run.
    budget.store(u32::MAX, Ordering::SeqCst);
    let mut t = Trainer::new(small(&[]), bad_bank.engine).unwrap();
    let mut plain = Trainer::new(small(&[]), cpu()).unwrap();
    for _ in 0..2 {
        let (a, b) = (t.update().unwrap(), plain.update().unwrap());
        assert_eq!(a.mean_return, b.mean_return);
    }
    assert_eq!(t.params(), plain.params());
    let engine = t.into_engine();
    assert_eq!(live.load(Ordering::SeqCst), 0);
    drop(engine);
}
