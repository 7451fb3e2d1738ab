//! Data-parallel training across processes: what the solver needs of a group of ranks.
//!
//! Every rank holds the whole model, the whole sampler state and the same multipliers. A
//! step draws the same global batch on every rank; each rank evaluates its contiguous
//! share of it ([`shard`]), and sums over ranks give every rank the global estimates and
//! the global gradient, so every rank takes the same step. [`SingleProcess`] is today's
//! one-process run at no cost; `Mpi` (feature `mpi`) is the MPI implementation.
//! docs/scaling.md gives the reduction of each estimator.

#[cfg(feature = "mpi")]
mod mpi;

#[cfg(feature = "mpi")]
pub use self::mpi::Mpi;

use crate::error::{Error, Result};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

/// A group of ranks that sums numbers element-wise.
///
/// Every rank must make the same calls in the same order with buffers of the same
/// lengths, and must get the same result: the solver's decisions (the multipliers, when to
/// stop) are computed from these sums on every rank.
pub trait Collective: Send + Sync {
    /// This process's rank, `0..size()`.
    fn rank(&self) -> usize;

    /// Ranks in the group.
    fn size(&self) -> usize;

    /// Whether this is one process with nothing to reduce (then the step skips the
    /// reductions entirely). An MPI group of one rank is not: it still reduces.
    fn is_single(&self) -> bool {
        false
    }

    /// Replaces each entry of `values` by its sum over all ranks.
    fn sum_f64(&self, values: &mut [f64]) -> Result<()>;

    /// Replaces each entry of `values` by its sum over all ranks.
    fn sum_f32(&self, values: &mut [f32]) -> Result<()>;
}

/// One process: every sum is the value itself.
#[derive(Clone, Copy, Debug, Default)]
pub struct SingleProcess;

impl Collective for SingleProcess {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn is_single(&self) -> bool {
        true
    }
    fn sum_f64(&self, _: &mut [f64]) -> Result<()> {
        Ok(())
    }
    fn sum_f32(&self, _: &mut [f32]) -> Result<()> {
        Ok(())
    }
}

/// The one-process group, for defaults that return a reference.
pub static SINGLE: SingleProcess = SingleProcess;

/// One rank's share of a global batch: what the estimates need to be summed over ranks.
#[derive(Clone, Copy)]
pub struct Shard<'a> {
    /// The group.
    pub collective: &'a dyn Collective,
    /// Rows in the global batch.
    pub rows: usize,
    /// Where this rank's rows start in it.
    pub offset: usize,
    /// The data-set index of every row of the global batch.
    pub indices: &'a [usize],
}

/// The rows `[start, end)` of a global batch of `rows` that `rank` of `size` evaluates:
/// contiguous shares in rank order, the first `rows % size` ranks one row more.
pub fn shard(rows: usize, rank: usize, size: usize) -> (usize, usize) {
    let size = size.max(1);
    let (base, extra) = (rows / size, rows % size);
    let start = rank * base + rank.min(extra);
    (start, start + base + usize::from(rank < extra))
}

/// Sums the gradients of `params` over the ranks in one reduction, in place. Every rank
/// must list the same variables in the same order (the sum is by position; the
/// [`crate::solver::Trainer`] checks that the ranks start alike).
///
/// A variable with a gradient on no rank keeps none (the optimiser then treats it as one
/// process would); one with a gradient on some rank gets the sum, zeros standing in for
/// the ranks without. Gradients are summed as `f32`, or as `f64` where a variable is.
pub fn sum_gradients(
    collective: &dyn Collective,
    params: &[Var],
    grads: &mut GradStore,
) -> Result<()> {
    if collective.is_single() {
        return Ok(());
    }
    if params.iter().any(|v| v.dtype() == candle_core::DType::F64) {
        sum_as::<f64>(params, grads, |b| collective.sum_f64(b))
    } else {
        sum_as::<f32>(params, grads, |b| collective.sum_f32(b))
    }
}

fn sum_as<T: candle_core::WithDType>(
    params: &[Var],
    grads: &mut GradStore,
    sum: impl Fn(&mut [T]) -> Result<()>,
) -> Result<()> {
    let sizes: Vec<usize> = params.iter().map(|v| v.elem_count()).collect();
    let total: usize = sizes.iter().sum();
    // One flag per variable after the values: whether this rank has its gradient.
    let mut buf = Vec::with_capacity(total + params.len());
    let mut flags = Vec::with_capacity(params.len());
    for (v, &n) in params.iter().zip(&sizes) {
        let g = grads.get(v.as_tensor());
        flags.push(T::from_f64(f64::from(u8::from(g.is_some()))));
        match g {
            Some(g) if g.elem_count() == n => append(&mut buf, g)?,
            Some(g) => {
                return Err(Error::Shape {
                    context: "the gradients' sum over ranks".into(),
                    reason: format!("a gradient of {} entries for {n}", g.elem_count()),
                });
            }
            None => buf.resize(buf.len() + n, T::zero()),
        }
    }
    buf.extend(flags);
    sum(&mut buf)?;
    let (values, flags) = buf.split_at(total);
    let mut offset = 0;
    for ((v, &n), flag) in params.iter().zip(&sizes).zip(flags) {
        let part = &values[offset..offset + n];
        offset += n;
        if flag.to_f64() == 0.0 {
            continue;
        }
        let g = Tensor::from_slice(part, v.shape(), v.device())?.to_dtype(v.dtype())?;
        grads.insert(v.as_tensor(), g);
    }
    Ok(())
}

/// Checks that every rank holds the same `hash` (of its weights and multipliers, say):
/// ranks that drifted apart would each go on training a model of their own unseen.
pub fn agree(collective: &dyn Collective, what: &str, hash: u32) -> Result<()> {
    if collective.is_single() {
        return Ok(());
    }
    // Twenty bits, so that the sums below are exact in f64; all ranks agree exactly when
    // the variance of their values is zero.
    let x = f64::from(hash & 0xF_FFFF);
    let mut sums = [x, x * x];
    collective.sum_f64(&mut sums)?;
    let n = collective.size() as f64;
    if n * sums[1] != sums[0] * sums[0] {
        return Err(Error::Collective {
            operation: format!("the check that every rank holds the same {what}"),
            reason: "the ranks differ: their reductions did not give every rank the same \
                     numbers"
                .into(),
        });
    }
    Ok(())
}

/// Appends the values of `t` as `T`: straight from its storage where it is a contiguous
/// CPU tensor of that type (a gradient almost always is), else through a copy.
fn append<T: candle_core::WithDType>(buf: &mut Vec<T>, t: &Tensor) -> Result<()> {
    if t.dtype() == T::DTYPE && t.device().is_cpu() {
        let (storage, layout) = t.storage_and_layout();
        if let candle_core::Storage::Cpu(cpu) = &*storage
            && let Ok(all) = cpu.as_slice::<T>()
            && let Some((a, b)) = layout.contiguous_offsets()
        {
            buf.extend_from_slice(&all[a..b]);
            return Ok(());
        }
    }
    buf.extend(t.to_dtype(T::DTYPE)?.flatten_all()?.to_vec1::<T>()?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plays this rank and one more, which holds `0` in `sum_f64`'s first entry and its
    /// square in the second (what `agree` sends).
    struct Twin(f64);

    impl Collective for Twin {
        fn rank(&self) -> usize {
            0
        }
        fn size(&self) -> usize {
            2
        }
        fn sum_f64(&self, values: &mut [f64]) -> Result<()> {
            values[0] += self.0;
            values[1] += self.0 * self.0;
            Ok(())
        }
        fn sum_f32(&self, _: &mut [f32]) -> Result<()> {
            Ok(())
        }
    }

    #[test]
    fn ranks_agree_only_on_the_same_hash() {
        assert!(agree(&Twin(77.0), "state", 77).is_ok());
        let e = agree(&Twin(78.0), "state", 77).unwrap_err().to_string();
        assert!(e.contains("the ranks differ"), "{e}");
        // The hash is cut to twenty bits on every rank alike.
        assert!(agree(&Twin(5.0), "state", (1 << 20) + 5).is_ok());
    }

    #[test]
    fn shards_cover_the_batch_in_order() {
        for rows in 0..20 {
            for size in 1..6 {
                let mut next = 0;
                for rank in 0..size {
                    let (a, b) = shard(rows, rank, size);
                    assert_eq!(a, next);
                    assert!(b - a <= rows.div_ceil(size));
                    next = b;
                }
                assert_eq!(next, rows);
            }
        }
    }
}
