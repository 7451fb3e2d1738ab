//! The seeded job runner: independent jobs (one model and its seed each) side by side.

use suffice::Result;

/// `job(j)` for every `j` in `jobs`, on rayon's threads, results in the order of `jobs`.
///
/// Each job owns its model and data order, and the kernels split work by batch size only,
/// so the results do not depend on how many run at once.
/// With `progress`, a line on stderr counts the jobs done.
pub fn parallel<J: Sync, T: Send>(
    jobs: &[J],
    progress: bool,
    job: impl Fn(&J) -> Result<T> + Sync,
) -> Result<Vec<T>> {
    use rayon::prelude::*;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let done = AtomicUsize::new(0);
    let out = jobs
        .par_iter()
        .map(|j| {
            let r = job(j);
            let k = done.fetch_add(1, Ordering::Relaxed) + 1;
            if progress {
                eprint!("\r  {k}/{} done", jobs.len());
            }
            r
        })
        .collect();
    if progress {
        eprintln!();
    }
    out
}
