//! Buffers handed back after a step and taken again by the next, so that a training
//! loop does not allocate its activations afresh: at batch 4096 each is half a
//! megabyte, and the allocator gives blocks that size back to the system, so every
//! step paid for fresh zeroed pages again (5–7 % of the step in `perf`).

use std::sync::Mutex;

/// At most this many buffers are kept; more are freed.
const KEEP: usize = 64;

/// A set of spare `f32` buffers, shared by every clone of one network's plan.
#[derive(Debug, Default)]
pub(crate) struct Pool(Mutex<Vec<Vec<f32>>>);

impl Pool {
    /// An empty buffer with room for at least `len` values: the smallest spare one that
    /// fits, else a new one.
    pub fn take(&self, len: usize) -> Vec<f32> {
        if let Ok(mut spare) = self.0.lock() {
            let fits = spare
                .iter()
                .enumerate()
                .filter(|(_, b)| b.capacity() >= len)
                .min_by_key(|(_, b)| b.capacity())
                .map(|(i, _)| i);
            if let Some(i) = fits {
                let mut b = spare.swap_remove(i);
                b.clear();
                return b;
            }
        }
        Vec::with_capacity(len)
    }

    /// Keeps `buffer` for a later [`take`](Self::take); with [`KEEP`] kept already, the
    /// smallest of them and `buffer` is freed, so small buffers cannot crowd out the
    /// big ones.
    pub fn give(&self, buffer: Vec<f32>) {
        let Ok(mut spare) = self.0.lock() else { return };
        if buffer.capacity() == 0 {
            return;
        }
        if spare.len() < KEEP {
            spare.push(buffer);
            return;
        }
        let smallest = spare.iter().enumerate().min_by_key(|(_, b)| b.capacity());
        if let Some((i, b)) = smallest
            && b.capacity() < buffer.capacity()
        {
            spare[i] = buffer;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_given_buffer_is_taken_again_and_the_smallest_that_fits_is_chosen() {
        let pool = Pool::default();
        let (big, small) = (vec![1.0f32; 1000], vec![2.0f32; 100]);
        let (big_at, small_at) = (big.as_ptr(), small.as_ptr());
        pool.give(big);
        pool.give(small);
        let b = pool.take(50);
        assert!(b.is_empty() && b.as_ptr() == small_at);
        let b = pool.take(500);
        assert!(b.is_empty() && b.as_ptr() == big_at);
        // Nothing left that fits: a new buffer.
        assert!(pool.take(10).capacity() >= 10);
        // A full pool keeps the biggest buffers.
        for _ in 0..KEEP + 5 {
            pool.give(vec![0.0; 4]);
        }
        assert_eq!(pool.0.lock().unwrap().len(), KEEP);
        let big = vec![0.0f32; 2000];
        let big_at = big.as_ptr();
        pool.give(big);
        pool.give(vec![0.0; 3]);
        assert_eq!(pool.0.lock().unwrap().len(), KEEP);
        let b = pool.take(1500);
        assert_eq!(b.as_ptr(), big_at);
    }
}
