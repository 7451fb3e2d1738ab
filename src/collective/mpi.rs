//! [`Collective`] over MPI (feature `mpi`, through rsmpi): non-blocking all-reduces polled
//! against a deadline, so a rank that died or hangs ends the run with an error instead of
//! a hang.

use super::Collective;
use crate::error::{Error, Result};
use mpi::ffi;
use mpi::raw::AsRaw;
use mpi::traits::Communicator;
use std::ffi::{c_int, c_void};
use std::mem::ManuallyDrop;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The world of an MPI launch (`mpirun -np N …`, `srun …`): its rank and size come from
/// MPI, nothing else to set.
pub struct Mpi {
    /// Finalised on drop unless a collective failed (a pending request would hang it).
    universe: ManuallyDrop<mpi::environment::Universe>,
    comm: ffi::MPI_Comm,
    rank: usize,
    size: usize,
    timeout: Duration,
    /// Every MPI call holds it: MPI is initialised for serialised calls.
    lock: Mutex<()>,
    broken: AtomicBool,
}

// SAFETY: the communicator handle is only used under `lock`, and MPI is initialised with
// at least `Threading::Serialized`, which allows calls from any thread, one at a time.
unsafe impl Send for Mpi {}
// SAFETY: as for `Send`: every use of the handle is serialised by `lock`.
unsafe impl Sync for Mpi {}

impl Mpi {
    /// Whether this process was started by an MPI launcher (Open MPI's `mpirun`, a PMI or
    /// PMIx launcher such as MPICH's `mpiexec` or Slurm's `srun`).
    pub fn launched() -> bool {
        ["OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_RANK"]
            .iter()
            .any(|k| std::env::var_os(k).is_some())
    }

    /// Initialises MPI (once per process). A collective that gets no answer within
    /// `timeout` fails, and the group is unusable from then on.
    pub fn init(timeout: Duration) -> Result<Arc<Mpi>> {
        let (universe, level) = mpi::initialize_with_threading(mpi::Threading::Serialized)
            .ok_or_else(|| collective_error("MPI_Init", "MPI is already initialised"))?;
        if level < mpi::Threading::Serialized {
            return Err(collective_error(
                "MPI_Init",
                format!("this MPI gives thread level {level:?}; serialised calls are needed"),
            ));
        }
        let world = universe.world();
        let (rank, size) = (world.rank(), world.size());
        Ok(Arc::new(Mpi {
            comm: world.as_raw(),
            rank: usize::try_from(rank).unwrap_or(0),
            size: usize::try_from(size).unwrap_or(1),
            universe: ManuallyDrop::new(universe),
            timeout,
            lock: Mutex::new(()),
            broken: AtomicBool::new(false),
        }))
    }

    /// Gives the group up after an error on this rank: MPI is then not finalised (that
    /// would wait for the other ranks), and the launcher ends them when this one exits.
    pub fn abandon(&self) {
        self.broken.store(true, Ordering::SeqCst);
    }

    /// The deadline of every collective.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    fn sum<T: Copy>(
        &self,
        values: &mut [T],
        datatype: ffi::MPI_Datatype,
        what: &str,
    ) -> Result<()> {
        let _held = self
            .lock
            .lock()
            .map_err(|_| collective_error(what, "an earlier call panicked"))?;
        if self.broken.load(Ordering::SeqCst) {
            return Err(collective_error(what, "an earlier collective failed"));
        }
        let count = c_int::try_from(values.len())
            .map_err(|_| collective_error(what, format!("{} entries is too many", values.len())))?;
        // Both buffers are ours: after a timeout they are leaked, and a late answer can
        // only land in memory nobody else uses.
        let send = values.to_vec();
        let mut recv = values.to_vec();
        let mut request = std::mem::MaybeUninit::<ffi::MPI_Request>::uninit();
        // SAFETY: both buffers hold `count` elements of `datatype` and outlive the request:
        // it completes below, or both are leaked.
        let rc = unsafe {
            ffi::MPI_Iallreduce(
                send.as_ptr().cast::<c_void>(),
                recv.as_mut_ptr().cast::<c_void>(),
                count,
                datatype,
                ffi::RSMPI_SUM,
                self.comm,
                request.as_mut_ptr(),
            )
        };
        if rc != 0 {
            return Err(collective_error(
                what,
                format!("MPI_Iallreduce returned {rc}"),
            ));
        }
        // SAFETY: MPI_Iallreduce succeeded, so it wrote the request.
        let mut request = unsafe { request.assume_init() };
        let start = Instant::now();
        let mut polls = 0u64;
        loop {
            polls += 1;
            let mut done: c_int = 0;
            // SAFETY: `request` is the active request above; the status is ignored.
            let rc = unsafe { ffi::MPI_Test(&mut request, &mut done, ffi::RSMPI_STATUS_IGNORE) };
            if rc != 0 {
                self.broken.store(true, Ordering::SeqCst);
                std::mem::forget((send, recv));
                return Err(collective_error(what, format!("MPI_Test returned {rc}")));
            }
            if done != 0 {
                values.copy_from_slice(&recv);
                return Ok(());
            }
            if start.elapsed() > self.timeout {
                self.broken.store(true, Ordering::SeqCst);
                std::mem::forget((send, recv));
                return Err(collective_error(
                    what,
                    format!(
                        "no answer from all {} ranks within {:.0?}: a rank has died or hangs",
                        self.size, self.timeout
                    ),
                ));
            }
            // Spin first (a step's reductions answer in microseconds), then give the core
            // away: the other ranks may share it.
            if polls > 2_000 {
                std::thread::sleep(Duration::from_micros(50));
            } else if polls > 200 {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

fn collective_error(operation: &str, reason: impl Into<String>) -> Error {
    Error::Collective {
        operation: operation.into(),
        reason: reason.into(),
    }
}

impl Collective for Mpi {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn sum_f64(&self, values: &mut [f64]) -> Result<()> {
        // SAFETY: reading an MPI handle constant that rsmpi's shim defines.
        let datatype = unsafe { ffi::RSMPI_DOUBLE };
        self.sum(values, datatype, "the sum of the step's estimates")
    }
    fn sum_f32(&self, values: &mut [f32]) -> Result<()> {
        // SAFETY: as above.
        let datatype = unsafe { ffi::RSMPI_FLOAT };
        self.sum(values, datatype, "the sum of the gradients")
    }
}

impl Drop for Mpi {
    fn drop(&mut self) {
        // Finalising waits for the other ranks: not after a failed collective, nor while
        // a panic unwinds (they would wait out their timeout).
        if !self.broken.load(Ordering::SeqCst) && !std::thread::panicking() {
            // SAFETY: dropped once, here, and never used after.
            unsafe { ManuallyDrop::drop(&mut self.universe) };
        }
        // Otherwise MPI is left unfinalised: the launcher sees this rank end without
        // MPI_Finalize and ends the others.
    }
}
