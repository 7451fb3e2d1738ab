//! Ranks as threads of one process: a [`Collective`] for testing data-parallel training
//! without MPI.

use std::sync::{Arc, Condvar, Mutex};
use suffice::collective::Collective;
use suffice::prelude::*;

#[derive(Default)]
struct Round {
    /// Each rank's values this round, by rank.
    slots: Vec<Option<Vec<f64>>>,
    arrived: usize,
    generation: u64,
    result: Vec<f64>,
}

struct Shared {
    size: usize,
    round: Mutex<Round>,
    done: Condvar,
}

/// One rank of a group of threads; every sum waits for all of them.
pub struct Threads {
    rank: usize,
    shared: Arc<Shared>,
}

impl Threads {
    /// The `size` ranks of a new group.
    pub fn group(size: usize) -> Vec<Threads> {
        let shared = Arc::new(Shared {
            size,
            round: Mutex::new(Round::default()),
            done: Condvar::new(),
        });
        (0..size)
            .map(|rank| Threads {
                rank,
                shared: shared.clone(),
            })
            .collect()
    }

    /// The sum in rank order, each addition rounded to `f32` where `narrow` (as MPI sums
    /// `f32` buffers).
    fn sum(&self, values: &mut [f64], narrow: bool) {
        let s = &self.shared;
        let mut r = s.round.lock().unwrap();
        if r.arrived == 0 {
            r.slots = vec![None; s.size];
        }
        r.slots[self.rank] = Some(values.to_vec());
        r.arrived += 1;
        if r.arrived == s.size {
            // In rank order whatever the arrival: the same bits every run.
            let mut total = vec![0.0; values.len()];
            for slot in &r.slots {
                let slot = slot.as_ref().unwrap();
                assert_eq!(slot.len(), total.len(), "the ranks' calls differ");
                for (t, v) in total.iter_mut().zip(slot) {
                    *t = match narrow {
                        true => f64::from(*t as f32 + *v as f32),
                        false => *t + v,
                    };
                }
            }
            r.result = total;
            r.arrived = 0;
            r.generation += 1;
            s.done.notify_all();
        } else {
            let generation = r.generation;
            // A rank that failed never arrives: fail here too instead of hanging.
            let (woken, timeout) = s
                .done
                .wait_timeout_while(r, std::time::Duration::from_secs(20), |r| {
                    r.generation == generation
                })
                .unwrap();
            assert!(
                !timeout.timed_out(),
                "rank {}: the other ranks never came",
                self.rank
            );
            r = woken;
        }
        values.copy_from_slice(&r.result);
    }
}

impl Collective for Threads {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.shared.size
    }
    fn sum_f64(&self, values: &mut [f64]) -> Result<()> {
        self.sum(values, false);
        Ok(())
    }
    fn sum_f32(&self, values: &mut [f32]) -> Result<()> {
        let mut wide: Vec<f64> = values.iter().map(|&v| f64::from(v)).collect();
        self.sum(&mut wide, true);
        for (v, w) in values.iter_mut().zip(wide) {
            *v = w as f32;
        }
        Ok(())
    }
}
