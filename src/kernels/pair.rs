//! Two pieces of work side by side: the caller runs one, a helper thread that stays
//! awake between calls runs the other.
//!
//! `rayon::join` hands its second half to a pool thread, which has gone to sleep in
//! the serial stretches between a training step's products (the loss, the optimiser);
//! waking it takes longer on a virtual machine than the half takes to run, so the
//! caller mostly ran both halves itself (`docs/performance.md`). The helper here spins
//! for a while after each job, so it is awake for the next product of the same step.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicU8, Ordering};
use std::sync::{Condvar, Mutex, OnceLock};
use std::time::{Duration, Instant};

/// How long the helper spins for the next job before it sleeps: a step's serial
/// stretches between products last up to a few hundred microseconds.
const SPIN: Duration = Duration::from_millis(2);

const IDLE: u8 = 0;
const POSTED: u8 = 1;
const DONE: u8 = 2;

/// A posted job: a type-erased pointer to the caller's closure, valid until `DONE`.
struct Slot {
    state: AtomicU8,
    job: UnsafeCell<Option<JobPtr>>,
}

#[derive(Clone, Copy)]
struct JobPtr(*mut (dyn FnMut() + Send));

// SAFETY: the pointer is only dereferenced by the helper between `POSTED` and `DONE`,
// while the caller that owns the closure waits (see `pair`); the closure is `Send`.
unsafe impl Send for JobPtr {}

// SAFETY: `job` is written by the caller only while the state is `IDLE` and it holds
// `Helper::post`, read by the helper only after it saw `POSTED`; the state's
// acquire/release orders the two.
unsafe impl Sync for Slot {}

struct Helper {
    slot: Slot,
    /// One caller at a time: others run both halves themselves.
    post: Mutex<()>,
    sleeping: Mutex<bool>,
    wake: Condvar,
}

fn helper() -> Option<&'static Helper> {
    static HELPER: OnceLock<Option<&'static Helper>> = OnceLock::new();
    *HELPER.get_or_init(|| {
        let h: &'static Helper = Box::leak(Box::new(Helper {
            slot: Slot {
                state: AtomicU8::new(IDLE),
                job: UnsafeCell::new(None),
            },
            post: Mutex::new(()),
            sleeping: Mutex::new(false),
            wake: Condvar::new(),
        }));
        let spawned = std::thread::Builder::new()
            .name("suffice-pair".into())
            .spawn(move || h.serve());
        spawned.is_ok().then_some(h)
    })
}

impl Helper {
    fn serve(&self) {
        loop {
            let since = Instant::now();
            let mut spins = 0u32;
            while self.slot.state.load(Ordering::Acquire) != POSTED {
                std::hint::spin_loop();
                spins = spins.wrapping_add(1);
                if spins.is_multiple_of(1024) && since.elapsed() > SPIN {
                    self.sleep();
                    break;
                }
            }
            if self.slot.state.load(Ordering::Acquire) != POSTED {
                continue;
            }
            // SAFETY: the state is `POSTED`, so `job` holds the caller's closure and
            // the caller waits for `DONE` before the closure goes out of scope.
            if let Some(JobPtr(f)) = unsafe { *self.slot.job.get() } {
                // SAFETY: as above; only this thread calls it.
                let f = unsafe { &mut *f };
                f();
            }
            self.slot.state.store(DONE, Ordering::Release);
        }
    }

    fn sleep(&self) {
        let Ok(mut asleep) = self.sleeping.lock() else {
            return;
        };
        *asleep = true;
        while *asleep && self.slot.state.load(Ordering::Acquire) != POSTED {
            asleep = match self.wake.wait_timeout(asleep, Duration::from_millis(100)) {
                Ok((g, _)) => g,
                Err(_) => return,
            };
        }
        *asleep = false;
    }

    fn notify(&self) {
        if let Ok(mut asleep) = self.sleeping.lock()
            && *asleep
        {
            *asleep = false;
            self.wake.notify_one();
        }
    }
}

/// `(a(), b())`, `b` on the helper thread while the caller runs `a`, where there are
/// several threads, the caller is not one of rayon's and the helper is free; otherwise
/// both on the caller. A panic in
/// either is resumed on the caller once both have finished.
pub(crate) fn pair<A, B>(a: impl FnOnce() -> A, b: impl FnOnce() -> B + Send) -> (A, B)
where
    B: Send,
{
    // On one of rayon's threads the cores are already shared out (trainings side by
    // side, row shards): a helper would only crowd them.
    let free = super::threads() > 1 && rayon::current_thread_index().is_none();
    pair_on(if free { helper() } else { None }, a, b)
}

fn pair_on<A, B>(
    helper: Option<&'static Helper>,
    a: impl FnOnce() -> A,
    b: impl FnOnce() -> B + Send,
) -> (A, B)
where
    B: Send,
{
    let Some(h) = helper else {
        return (a(), b());
    };
    // A panic in either half poisons the lock (it unwinds while the lock is held); the
    // slot is `IDLE` again by then (`Wait`), so a poisoned lock is as good as a free one.
    let _posting = match h.post.try_lock() {
        Ok(guard) => guard,
        Err(std::sync::TryLockError::Poisoned(p)) => p.into_inner(),
        Err(std::sync::TryLockError::WouldBlock) => return (a(), b()),
    };
    let mut b = Some(b);
    let mut out: Option<std::thread::Result<B>> = None;
    let mut job = || {
        if let Some(b) = b.take() {
            out = Some(std::panic::catch_unwind(std::panic::AssertUnwindSafe(b)));
        }
    };
    let dynamic: &mut (dyn FnMut() + Send) = &mut job;
    // SAFETY: the lifetime is erased here and restored by waiting: `Wait` below blocks
    // (even while `a` unwinds) until the helper has marked the job `DONE`, so the
    // closure and what it borrows outlive every use of the pointer.
    let erased: *mut (dyn FnMut() + Send + 'static) = unsafe { std::mem::transmute(dynamic) };
    // SAFETY: the state is `IDLE` (every caller leaves it so) and `_posting` is held.
    unsafe { *h.slot.job.get() = Some(JobPtr(erased)) };
    h.slot.state.store(POSTED, Ordering::Release);
    h.notify();

    struct Wait(&'static Helper);
    impl Drop for Wait {
        fn drop(&mut self) {
            while self.0.slot.state.load(Ordering::Acquire) != DONE {
                std::hint::spin_loop();
            }
            // SAFETY: `DONE`: the helper no longer reads the slot.
            unsafe { *self.0.slot.job.get() = None };
            self.0.slot.state.store(IDLE, Ordering::Release);
        }
    }
    let wait = Wait(h);
    let ra = a();
    drop(wait);
    match out {
        Some(Ok(rb)) => (ra, rb),
        Some(Err(panic)) => std::panic::resume_unwind(panic),
        // The helper ran the job, which always sets `out`.
        None => unreachable!("the helper ran the job"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicBool;

    /// `pair` through the helper, whatever the thread count.
    fn with_helper<A, B: Send>(a: impl FnOnce() -> A, b: impl FnOnce() -> B + Send) -> (A, B) {
        assert!(helper().is_some(), "the helper thread could not start");
        pair_on(helper(), a, b)
    }

    #[test]
    fn both_halves_run_and_return_their_values() {
        for round in 0..200u64 {
            let data: Vec<u64> = (0..1000).map(|i| i * round).collect();
            let (lo, hi) = data.split_at(500);
            let (a, b) = with_helper(|| lo.iter().sum::<u64>(), || hi.iter().sum::<u64>());
            assert_eq!(a + b, data.iter().sum::<u64>());
        }
    }

    #[test]
    fn a_panic_in_either_half_reaches_the_caller_after_both_finished() {
        // Another test may hold the helper for a moment; then both halves run inline and
        // the first half's panic comes before the second starts. Tries until the helper
        // took the second half.
        let mut served = false;
        for _ in 0..1000 {
            let (started, finished) = (AtomicBool::new(false), AtomicBool::new(false));
            let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                with_helper(
                    || panic!("first half"),
                    || {
                        started.store(true, Ordering::SeqCst);
                        std::thread::sleep(Duration::from_millis(20));
                        finished.store(true, Ordering::SeqCst);
                    },
                )
            }));
            assert!(caught.is_err());
            if started.load(Ordering::SeqCst) {
                // The second half borrowed `finished`: it had run to the end before the
                // unwind.
                assert!(finished.load(Ordering::SeqCst));
                served = true;
                break;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        assert!(served, "the helper never took the second half");
        let caught = std::panic::catch_unwind(|| with_helper(|| 1, || -> u8 { panic!("second") }));
        assert!(caught.is_err());
        // The helper, not the caller, serves later calls (tries, as another test may
        // hold it for a moment).
        let caller = std::thread::current().id();
        let on_helper = (0..1000).any(|_| {
            let (a, on) = with_helper(|| 2, || std::thread::current().id());
            assert_eq!(a, 2);
            on != caller || {
                std::thread::sleep(Duration::from_millis(1));
                false
            }
        });
        assert!(on_helper, "after a panic every second half ran inline");
    }

    #[test]
    fn nested_and_concurrent_calls_run_inline() {
        let (a, (b, c)) = with_helper(|| 1, || with_helper(|| 2, || 3));
        // The inner call found the helper taken (it is running the outer half).
        assert_eq!((a, b, c), (1, 2, 3));
        let sums: Vec<u64> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..4u64)
                .map(|t| s.spawn(move || (0..100).map(|_| with_helper(|| t, || t).1).sum()))
                .collect();
            hs.into_iter().map(|h| h.join().unwrap_or(0)).collect()
        });
        assert_eq!(sums, [0, 100, 200, 300]);
    }
}
