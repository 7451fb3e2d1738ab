//! PReLU as one fused candle operation with a hand-written backward, on the CPU in `f32`.
//!
//! candle's elementwise form (`relu(x) + a (x − relu(x))`) costs four operations forward
//! and about eight backward over the whole activation; this is one pass forward and one
//! backward, compiled for AVX-512 or AVX2 where the CPU has them. Other devices and types fall back to the elementwise form. Checked against
//! the elementwise form in value and gradient in `tests/suite/fused.rs`.

use super::{fusable, values};
use crate::kernels::{Kernel, dispatch};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};

fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    values(s, l, "prelu")
}

/// `y = x` where `x > 0`, `a_j x` elsewhere, for `x` of shape `(n, h)` and `a` of shape `(h,)`.
struct Forward;

/// `y = prelu(x)` row by row, `a` the slopes of one row.
pub(crate) struct ForwardLoop<'a> {
    pub x: &'a [f32],
    pub a: &'a [f32],
    pub y: &'a mut [f32],
}

impl Kernel for ForwardLoop<'_> {
    #[inline(always)]
    fn run(self) {
        let h = self.a.len();
        for (yr, xr) in self.y.chunks_exact_mut(h).zip(self.x.chunks_exact(h)) {
            for ((y, &x), &a) in yr.iter_mut().zip(xr).zip(self.a) {
                *y = if x > 0.0 { x } else { a * x };
            }
        }
    }
}

/// [`ForwardLoop`] appended to `y`: the same values, without zero-filling `y` first.
pub(crate) struct ForwardPush<'a> {
    pub x: &'a [f32],
    pub a: &'a [f32],
    pub y: &'a mut Vec<f32>,
}

impl Kernel for ForwardPush<'_> {
    #[inline(always)]
    fn run(self) {
        let h = self.a.len();
        self.y.reserve(self.x.len());
        for xr in self.x.chunks_exact(h) {
            let row = xr.iter().zip(self.a);
            self.y
                .extend(row.map(|(&x, &a)| if x > 0.0 { x } else { a * x }));
        }
    }
}

impl CustomOp2 for Forward {
    fn name(&self) -> &'static str {
        "suffice-prelu"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (x, a) = (slice(s1, l1)?, slice(s2, l2)?);
        if a.is_empty() || x.len() % a.len() != 0 {
            candle_core::bail!("prelu: {} values for {} slopes", x.len(), a.len());
        }
        let mut y = Vec::new();
        dispatch(ForwardPush { x, a, y: &mut y });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        a: &Tensor,
        _y: &Tensor,
        g: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        // One pass: rows 0..n hold ∂L/∂x, row n holds ∂L/∂a.
        let both = x.apply_op3_no_bwd(a, &g, &Backward)?;
        let n = x.dim(0)?;
        let gx = both.narrow(0, 0, n)?;
        let ga = both.narrow(0, n, 1)?.squeeze(0)?;
        Ok((Some(gx), a.track_op().then_some(ga)))
    }
}

/// `g ← g · prelu'(x)` in place, row by row.
pub(crate) struct MaskLoop<'a> {
    pub x: &'a [f32],
    pub a: &'a [f32],
    pub g: &'a mut [f32],
}

impl Kernel for MaskLoop<'_> {
    #[inline(always)]
    fn run(self) {
        let h = self.a.len();
        for (gr, xr) in self.g.chunks_exact_mut(h).zip(self.x.chunks_exact(h)) {
            for ((g, &x), &a) in gr.iter_mut().zip(xr).zip(self.a) {
                // A factor of 1 keeps `g`'s bits; a store on both branches keeps LLVM
                // from masked stores, which are microcoded and slow on AMD's cores.
                *g *= if x > 0.0 { 1.0 } else { a };
            }
        }
    }
}

/// [`BackwardLoop`] in place: `g ← ∂L/∂x`, `ga += ∂L/∂a`, with the same arithmetic.
pub(crate) struct MaskGradLoop<'a> {
    pub x: &'a [f32],
    pub a: &'a [f32],
    pub g: &'a mut [f32],
    pub ga: &'a mut [f32],
}

impl Kernel for MaskGradLoop<'_> {
    #[inline(always)]
    fn run(self) {
        let h = self.a.len();
        for (gr, xr) in self.g.chunks_exact_mut(h).zip(self.x.chunks_exact(h)) {
            for (((g, s), &x), &a) in gr.iter_mut().zip(self.ga.iter_mut()).zip(xr).zip(self.a) {
                let positive = x > 0.0;
                let gv = *g;
                *s += if positive { 0.0 } else { gv * x };
                *g = gv * if positive { 1.0 } else { a };
            }
        }
    }
}

/// `∂L/∂x = g` where `x > 0`, `a_j g` elsewhere; `∂L/∂a_j = Σ_i g_ij min(x_ij, 0)`.
struct Backward;

struct BackwardLoop<'a> {
    x: &'a [f32],
    a: &'a [f32],
    g: &'a [f32],
    out: &'a mut [f32],
}

impl Kernel for BackwardLoop<'_> {
    #[inline(always)]
    fn run(self) {
        let h = self.a.len();
        let (gx, ga) = self.out.split_at_mut(self.x.len());
        let rows = gx
            .chunks_exact_mut(h)
            .zip(self.x.chunks_exact(h))
            .zip(self.g.chunks_exact(h));
        for ((gxr, xr), gr) in rows {
            for ((((o, s), &x), &g), &a) in gxr
                .iter_mut()
                .zip(ga.iter_mut())
                .zip(xr)
                .zip(gr)
                .zip(self.a)
            {
                let positive = x > 0.0;
                *o = if positive { g } else { a * g };
                *s += if positive { 0.0 } else { g * x };
            }
        }
    }
}

impl CustomOp3 for Backward {
    fn name(&self) -> &'static str {
        "suffice-prelu-grad"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (x, a, g) = (slice(s1, l1)?, slice(s2, l2)?, slice(s3, l3)?);
        let h = a.len();
        if h == 0 || x.len() % h != 0 || g.len() != x.len() {
            candle_core::bail!(
                "prelu backward: {} values, {} gradients, {h} slopes",
                x.len(),
                g.len()
            );
        }
        let n = x.len() / h;
        let mut out = vec![0.0; x.len() + h];
        dispatch(BackwardLoop {
            x,
            a,
            g,
            out: &mut out,
        });
        Ok((CpuStorage::F32(out), Shape::from((n + 1, h))))
    }
}

/// PReLU of `x` (`(n, h)`) with per-unit slopes `a` (`(h,)`).
pub fn prelu(x: &Tensor, a: &Tensor) -> candle_core::Result<Tensor> {
    let fused = fusable(&[x, a]) && x.rank() == 2;
    if fused && a.dims() == [x.dim(1)?] {
        x.contiguous()?.apply_op2(&a.contiguous()?, Forward)
    } else {
        let r = x.relu()?;
        r.clone() + (x - r)?.broadcast_mul(a)?
    }
}
