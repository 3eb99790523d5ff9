//! `gridnav train` as one rank of an MPI job (feature `mpi`, started by
//! mpirun/srun): rank 0 runs the [`Run`] and writes the run directory; the
//! other ranks [`follow`] it, quietly. Each rank picks its adapter by its
//! local rank unless told (`--adapter-index`, `GRIDNAV_ADAPTER_INDEX`): the
//! local rank-th of the best kind, counted in `gridnav adapters`' order.

use super::train::{drive, plan, TrainArgs};
use super::{open_device_at, Failure, Output};
use gridnav::dist::mpi::Mpi;
use gridnav::dist::Transport;
use gridnav::run::{follow, Run};
use gridnav::Error;

pub fn train(a: TrainArgs) -> Result<(), Failure> {
    let mpi = Mpi::init().map_err(|e| Error::from_anyhow(e, Error::Failed))?;
    let (rank, ranks) = (mpi.rank(), mpi.ranks());
    let result = rank_main(&a, &mpi, rank);
    if let (Err(e), true) = (&result, ranks > 1) {
        // Bad input is mostly the same on every rank: rank 0 says it, once,
        // and its exit makes mpirun end the job. Another rank waits first,
        // so it only speaks when the input was bad on it alone (an adapter
        // index, a file it cannot read). Any other failure is this rank's
        // own: it says so and ends the job, as the others would wait for it
        // in the next exchange.
        let code = e.exit_code();
        let msg = match e {
            Error::Interrupted(m) => m.clone(),
            e if code == 2 && rank == 0 => format!("error: {e}"),
            e => format!("error: MPI rank {rank} of {ranks}: {e}"),
        };
        if rank != 0 && code == 2 {
            std::thread::sleep(std::time::Duration::from_secs(3));
        }
        eprintln!("{msg}");
        // Without MPI_Finalize (which waits for every rank): mpirun ends
        // the job when one rank exits non-zero.
        std::process::exit(code);
    }
    drop(mpi);
    result
}

fn rank_main(a: &TrainArgs, mpi: &Mpi, rank: usize) -> Result<(), Failure> {
    // OpenMPI hands ranks a pty for stdout: no progress bar, plain lines.
    let out = match rank {
        0 => Output {
            bar: false,
            ..a.output
        },
        _ => Output::new(true, false),
    };
    let plan = plan(a)?;
    let opened = open_device_at(&a.device, out, Some(mpi.local_rank()))?;
    let transport: Box<dyn Transport> = Box::new(mpi.transport());
    if rank == 0 {
        let r = Run::start_on(plan, opened, Some(transport))?;
        drive(r, out, false)
    } else {
        follow(plan, opened, transport)?;
        Ok(())
    }
}
