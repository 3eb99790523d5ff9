//! One agent trained on envs split into `train.shards` fixed shards, on one
//! engine or over many processes (MPI ranks, behind the `mpi` feature).
//!
//! A run of S shards is defined by a single process that holds all of
//! them: each shard computes its own partials of whatever crosses shards
//! (gradient rows and loss statistics per minibatch, advantage-normalisation
//! sums per epoch, explained-variance sums, episode statistics), and the
//! partials are summed in shard order. R processes (R dividing S) each hold
//! S / R consecutive shards, exchange their partials with an allgather
//! ([`Transport`]), and run the same sums in the same order, so every rank
//! gets the single process's bits. MPI's own reductions are not used: with
//! OpenMPI at 4 or more ranks `MPI_Allreduce` does not add in rank order.
//!
//! How a minibatch is drawn with shards: shard s orders its own
//! `num_envs / S * rollout_len` samples by a key of (seed, update, epoch, s)
//! ([`shard_stream`], `cpu::shuffle`), and minibatch m of the run is the union
//! of every shard's m-th slice, so `num_envs / S * rollout_len` must split
//! into `train.minibatches` slices.

mod shards;
mod transport;

#[cfg(feature = "mpi")]
pub mod mpi;

pub use shards::{check_job, shard_stream, ExchangeStats, Shards, PROBES};
pub use transport::{Local, Transport};

/// The variables a process launcher (mpirun, mpiexec, srun) sets in each
/// process it starts; the first two hold the job's process count.
const LAUNCHER_VARS: [&str; 4] = [
    "OMPI_COMM_WORLD_SIZE",
    "PMI_SIZE",
    "PMIX_RANK",
    "MPI_LOCALNRANKS",
];

/// Whether a process launcher started this process as a rank: a plain
/// `gridnav train` then never initialises MPI.
pub fn launched() -> bool {
    LAUNCHER_VARS.iter().any(|v| std::env::var_os(v).is_some())
}

/// The job's process count as the launcher states it (None when no
/// launcher started this process or it does not say).
pub fn launched_processes() -> Option<u32> {
    LAUNCHER_VARS[..2]
        .iter()
        .find_map(|v| std::env::var(v).ok()?.trim().parse().ok())
}

/// FNV-1a of `bytes`: a hash every rank computes the same way, whatever
/// build of the standard library it has (used for config and parameter checks).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}
