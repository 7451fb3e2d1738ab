//! Every candle operation of the crate with a hand-written CPU `f32` kernel, and the one
//! way they read their arguments.
//!
//! Each op runs on the CPU in `f32` and declines elsewhere: its caller checks
//! `fusable` first and uses candle's own ops for other devices and types (so any backend
//! trains), and [`generic_ops`] turns them all off on a thread (to check one path against
//! the other). Where an op promises candle's bits (the row norms, Adam's passes), it
//! computes the same expressions in the same order; where it promises only values
//! (the fused layers), they agree to rounding. `tests/suite/fused.rs` and
//! `tests/suite/model.rs` hold each to its promise.
//!
//! - [`matmul`], [`linear_forward`]: products without candle's per-call thread-count
//!   lookup, the bias in the accumulator;
//! - [`prelu`]: one pass forward and one backward;
//! - `fused_mlp`: the whole [`Mlp`](crate::model::Mlp) as one autograd node;
//! - `layer_norm`: [`nn::LayerNorm`](crate::nn::LayerNorm)'s, with a backward;
//! - `row_norm`: the built-in functions' residual norms, candle's bits;
//! - `adam`: the optimiser's in-place passes, candle's bits.
//!
//! The loops themselves are in `kernels/` (plain slices, no candle types).

pub(crate) mod activation;
pub(crate) mod adam;
pub(crate) mod fused_mlp;
mod layer_norm;
mod linear;
mod matmul;
pub(crate) mod prelu;
mod row_norm;

pub(crate) use layer_norm::layer_norm;
pub use linear::linear_forward;
pub use matmul::matmul;
pub use prelu::prelu;
pub(crate) use row_norm::{RowNorm, row_norm};

use candle_core::{CpuStorage, Layout};

/// The contiguous `f32` values of a CPU storage.
pub(crate) fn values<'a>(
    s: &'a CpuStorage,
    l: &Layout,
    op: &str,
) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{op}: f32 only")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("{op}: needs contiguous inputs"),
    }
}

thread_local! {
    static GENERIC: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f` with the fused CPU kernels off on this thread: candle's own ops throughout,
/// the path every other device takes. For checking one path against the other.
pub fn generic_ops<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            GENERIC.with(|g| g.set(self.0));
        }
    }
    let _restore = Restore(GENERIC.with(|g| g.replace(true)));
    f()
}

/// Whether the fused CPU kernels apply to these tensors (otherwise: plain candle ops).
pub(crate) fn fusable(ts: &[&candle_core::Tensor]) -> bool {
    !GENERIC.with(std::cell::Cell::get)
        && ts.iter().all(|t| {
            t.dtype() == candle_core::DType::F32 && matches!(t.device(), candle_core::Device::Cpu)
        })
}

/// [`values`] for an in-place operation's destination.
pub(crate) fn values_mut<'a>(
    s: &'a mut CpuStorage,
    l: &Layout,
    op: &str,
) -> candle_core::Result<&'a mut [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("{op}: f32 only")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&mut v[a..b]),
        None => candle_core::bail!("{op}: needs contiguous inputs"),
    }
}

/// The rows and columns of a matrix argument.
pub(crate) fn matrix(l: &Layout, op: &str) -> candle_core::Result<(usize, usize)> {
    match l.dims() {
        &[r, c] => Ok((r, c)),
        d => candle_core::bail!("{op}: expected a matrix, got shape {d:?}"),
    }
}
