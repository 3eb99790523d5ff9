//! The MPI transport (feature `mpi`): the allgather is `MPI_Allgather` over
//! `MPI_COMM_WORLD` (rsmpi). MPI's reductions are not used (see [`super`]).

use super::Transport;
use mpi::environment::{Threading, Universe};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;

/// This process's place in an MPI job; dropping it finalises MPI, so it
/// outlives every [`MpiTransport`] (a rank that fails exits without it).
pub struct Mpi {
    world: SimpleCommunicator,
    local_rank: usize,
    _universe: Universe,
}

/// The exchange over `MPI_COMM_WORLD`.
pub struct MpiTransport {
    world: SimpleCommunicator,
}

// SAFETY: MPI is initialised at MPI_THREAD_SERIALIZED or above (checked in
// `Mpi::init`), so MPI may be called from any thread as long as calls do not
// overlap; the transport is owned by one trainer and used through `&mut`.
unsafe impl Send for MpiTransport {}

impl Mpi {
    /// Initialises MPI (once per process).
    pub fn init() -> anyhow::Result<Mpi> {
        let (universe, level) = mpi::initialize_with_threading(Threading::Serialized)
            .ok_or_else(|| anyhow::anyhow!("MPI is already initialised in this process"))?;
        if matches!(level, Threading::Single | Threading::Funneled) {
            anyhow::bail!(
                "this MPI gives thread level {level:?}; gridnav needs Serialized (its engine may call from a worker thread)"
            );
        }
        let world = universe.world();
        // Ranks on the same node (shared memory) share its GPUs.
        let local_rank = world.split_shared(world.rank()).rank() as usize;
        Ok(Mpi {
            world,
            local_rank,
            _universe: universe,
        })
    }

    /// This rank's index among the ranks on its node (to pick a GPU).
    pub fn local_rank(&self) -> usize {
        self.local_rank
    }

    pub fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    pub fn ranks(&self) -> usize {
        self.world.size() as usize
    }

    /// The exchange for one trainer.
    pub fn transport(&self) -> MpiTransport {
        MpiTransport {
            world: SimpleCommunicator::world(),
        }
    }
}

impl Transport for MpiTransport {
    fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    fn ranks(&self) -> usize {
        self.world.size() as usize
    }

    fn allgather(&mut self, local: &[u8]) -> anyhow::Result<Vec<u8>> {
        let mut out = vec![0u8; local.len() * self.ranks()];
        // rsmpi's communicators abort the job on an MPI error (MPI_ERRORS_ARE_FATAL).
        self.world.all_gather_into(local, &mut out[..]);
        Ok(out)
    }

    fn abort(&self, code: i32) {
        self.world.abort(code)
    }

    fn describe(&self) -> String {
        format!("MPI rank {} of {}", self.rank(), self.ranks())
    }
}
