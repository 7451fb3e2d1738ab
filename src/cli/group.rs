//! The ranks of a `suffice train` run: one process, or the world of an MPI launch.

use crate::collective::{Collective, SingleProcess};
use crate::error::{Error, Result};
use std::sync::Arc;

/// The run's group of ranks, and the MPI world behind it where there is one.
pub(crate) struct Group {
    pub(crate) collective: Arc<dyn Collective>,
    #[cfg(feature = "mpi")]
    mpi: Option<Arc<crate::collective::Mpi>>,
}

impl Group {
    /// The MPI world when this process was started by an MPI launcher, else one process.
    pub(crate) fn launch(timeout_s: f64) -> Result<Group> {
        if !(timeout_s.is_finite() && timeout_s > 0.0) {
            return Err(Error::invalid(
                "--collective-timeout",
                format!("must be a positive number of seconds, got {timeout_s}"),
            ));
        }
        #[cfg(feature = "mpi")]
        if crate::collective::Mpi::launched() {
            let timeout = std::time::Duration::from_secs_f64(timeout_s);
            let mpi = crate::collective::Mpi::init(timeout)?;
            return Ok(Group {
                collective: mpi.clone(),
                mpi: Some(mpi),
            });
        }
        #[cfg(not(feature = "mpi"))]
        if let Some(n) = launched_size().filter(|&n| n > 1) {
            return Err(Error::invalid(
                "mpi",
                format!(
                    "started by an MPI launcher with {n} ranks, but this suffice was built \
                     without the `mpi` feature: every rank would train alone (build with \
                     `--features mpi`, docs/scaling.md)"
                ),
            ));
        }
        Ok(Group {
            collective: Arc::new(SingleProcess),
            #[cfg(feature = "mpi")]
            mpi: None,
        })
    }

    /// Whether this rank writes the run's outputs and prints (rank 0).
    pub(crate) fn leads(&self) -> bool {
        self.collective.rank() == 0
    }

    /// The command's result. After an error on one of several ranks, MPI is left
    /// unfinalised, so the launcher ends the other ranks now instead of their waiting
    /// out the collective timeout.
    pub(crate) fn finish<T>(self, result: Result<T>) -> Result<T> {
        #[cfg(feature = "mpi")]
        if let (Err(_), Some(mpi)) = (&result, &self.mpi) {
            mpi.abandon();
        }
        result
    }
}

/// The world size an MPI launcher announces, if this process was started by one.
#[cfg(not(feature = "mpi"))]
fn launched_size() -> Option<usize> {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"]
        .iter()
        .find_map(|k| std::env::var(k).ok()?.parse().ok())
}

/// Whether an MPI launcher started this process with more than one rank (any build).
pub(crate) fn launched_by_mpi() -> bool {
    ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE"]
        .iter()
        .find_map(|k| std::env::var(k).ok()?.parse::<usize>().ok())
        .is_some_and(|n| n > 1)
}
