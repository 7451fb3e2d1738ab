//! The built-in functions' row norms of the residual, `Σ_j (φ_j − f_j)²` and
//! `(Σ_j (φ_j − f_j)² + ε)^½`, each as one candle operation on the CPU in `f32`. Through
//! candle's ops they were four and six nodes per function (`sub`, `sqr`, `sum`, its
//! squeeze, `affine`, `sqrt`), each a pass and an allocation forward and, backward, a
//! zero-filled gradient and an add as well: most of a batch-256 step outside the network
//! (docs/anchors.md).
//!
//! The values and gradients are the bits of candle's ops and of their backward
//! expressions, in the same order (`tests/suite/fused.rs`). Where that order cannot be
//! matched (rows of 16 values or more, which candle sums in vector lanes), another
//! device or dtype, a strided input, or no rows, [`row_norm`] declines and the caller uses
//! candle's ops.

use super::values;
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};

/// Rows narrower than this candle's `sum` over the last dimension adds one value at a
/// time from zero, the order here; from 16 (NEON) or 32 (AVX) it adds vector lanes first.
const SEQUENTIAL: usize = 16;

/// Which norm of the residual.
#[derive(Clone, Copy, Debug)]
pub(crate) enum RowNorm {
    /// `Σ_j r_j²`: `r.sqr().sum(1)`.
    Squared,
    /// `√(Σ_j r_j² + eps)`: `r.sqr().sum(1).affine(1, eps).sqrt()`.
    Norm { eps: f32 },
}

/// The norm of each row of `p − t` (both `(rows, width)`), as one operation with its own
/// backward; `None` where only candle's ops give their bits (see the module docs).
pub(crate) fn row_norm(
    p: &Tensor,
    t: &Tensor,
    kind: RowNorm,
) -> Option<candle_core::Result<Tensor>> {
    let &[rows, width] = p.dims() else {
        return None;
    };
    // An empty batch keeps candle's ops: their gradients of it are what callers know.
    let applies = rows > 0
        && super::fusable(&[p, t])
        && p.dims() == t.dims()
        && (1..SEQUENTIAL).contains(&width)
        && p.is_contiguous()
        && t.is_contiguous();
    applies.then(|| p.apply_op2(t, Forward(kind)))
}

/// `Σ_j r_j²` of a row, in candle's order: from zero, one value at a time.
#[inline(always)]
fn squares(p: &[f32], t: &[f32]) -> f32 {
    p.iter().zip(t).fold(0.0f32, |s, (&a, &b)| {
        let r = a - b;
        s + r * r
    })
}

impl RowNorm {
    fn value(self, s: f32) -> f32 {
        match self {
            RowNorm::Squared => s,
            // `affine(1, eps)` is `s · 1 + eps`; `s · 1` is `s`.
            RowNorm::Norm { eps } => (s + eps).sqrt(),
        }
    }

    /// `∂L/∂(Σ r²)` from `g = ∂L/∂value`, as candle's chain of backward steps rounds it:
    /// `sqrt`'s is `g / value · 0.5`, `affine`'s `· 1`, `squeeze`'s and `sum`'s the
    /// identity. (Each step also adds its result to a zero-filled gradient, which only
    /// turns `−0` into `+0`; nothing here divides by it, and candle adds this
    /// operation's result to `p`'s zero-filled gradient too, so the signs of zeros end
    /// the same.)
    fn back(self, g: f32, s: f32) -> f32 {
        match self {
            RowNorm::Squared => g,
            RowNorm::Norm { .. } => g / self.value(s) * 0.5,
        }
    }
}

struct Forward(RowNorm);

impl CustomOp2 for Forward {
    fn name(&self) -> &'static str {
        "suffice-row-norm"
    }

    fn cpu_fwd(
        &self,
        ps: &CpuStorage,
        pl: &Layout,
        ts: &CpuStorage,
        tl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (rows, width) = shape(pl, tl, op)?;
        let (p, t) = (values(ps, pl, op)?, values(ts, tl, op)?);
        let y = p
            .chunks_exact(width)
            .zip(t.chunks_exact(width))
            .map(|(p, t)| self.0.value(squares(p, t)))
            .collect();
        Ok((CpuStorage::F32(y), Shape::from(rows)))
    }

    fn bwd(
        &self,
        p: &Tensor,
        t: &Tensor,
        _y: &Tensor,
        g: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let gp = g.contiguous()?.apply_op3_no_bwd(p, t, &Backward(self.0))?;
        // `sub`'s backward gives the target `0 − gp`, which is `0 + (−gp)`.
        let gt = t.track_op().then(|| gp.neg()).transpose()?;
        Ok((p.track_op().then_some(gp), gt))
    }
}

/// `∂L/∂p` from `(∂L/∂y, p, t)`: `sqr`'s backward `r · q · 2` for each value of the row
/// (`sub`'s backward passes it to `p` unchanged).
struct Backward(RowNorm);

impl CustomOp3 for Backward {
    fn name(&self) -> &'static str {
        "suffice-row-norm-grad"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
        ts: &CpuStorage,
        tl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (rows, width) = shape(pl, tl, op)?;
        let (g, p, t) = (
            values(gs, gl, op)?,
            values(ps, pl, op)?,
            values(ts, tl, op)?,
        );
        if g.len() != rows {
            candle_core::bail!("{op}: {} gradients for {rows} rows", g.len());
        }
        let mut out = Vec::with_capacity(rows * width);
        for ((p, t), &g) in p.chunks_exact(width).zip(t.chunks_exact(width)).zip(g) {
            let q = self.0.back(g, squares(p, t));
            out.extend(p.iter().zip(t).map(|(&a, &b)| (a - b) * q * 2.0));
        }
        Ok((CpuStorage::F32(out), Shape::from((rows, width))))
    }
}

/// `(rows, width)` of two equal contiguous matrices.
fn shape(pl: &Layout, tl: &Layout, op: &str) -> candle_core::Result<(usize, usize)> {
    match (pl.dims(), tl.dims()) {
        (&[rows, width], t) if t == pl.dims() && width > 0 => Ok((rows, width)),
        (p, t) => candle_core::bail!("{op}: prediction {p:?} and target {t:?}"),
    }
}
