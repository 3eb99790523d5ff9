//! How shards' partials travel between processes.

/// The exchange a sharded run needs: every process (rank) contributes a
/// buffer of the same length and gets every rank's, concatenated in rank
/// order. The sums themselves are done by the caller, in shard order.
pub trait Transport: Send {
    /// This process's rank, 0..ranks().
    fn rank(&self) -> usize;
    /// Processes in the run.
    fn ranks(&self) -> usize;
    /// Every rank's `local` (the same length on every rank), in rank order.
    fn allgather(&mut self, local: &[u8]) -> anyhow::Result<Vec<u8>>;
    /// Ends every rank of the job (a rank that cannot go on must not leave
    /// the others waiting in an exchange); a single process just returns.
    fn abort(&self, code: i32);
    /// "1 process", "MPI rank 2 of 4".
    fn describe(&self) -> String;
}

/// One process holding every shard: the allgather is a copy.
#[derive(Clone, Copy, Debug, Default)]
pub struct Local;

impl Transport for Local {
    fn rank(&self) -> usize {
        0
    }

    fn ranks(&self) -> usize {
        1
    }

    fn allgather(&mut self, local: &[u8]) -> anyhow::Result<Vec<u8>> {
        Ok(local.to_vec())
    }

    fn abort(&self, _code: i32) {}

    fn describe(&self) -> String {
        "1 process".into()
    }
}
