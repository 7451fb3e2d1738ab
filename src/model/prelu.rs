//! PReLU as one fused candle operation with a hand-written backward, on the CPU in `f32`.
//!
//! candle's elementwise form (`relu(x) + a (x − relu(x))`) costs four operations forward
//! and about eight backward over the whole activation; this is one forward and two
//! backward. Other devices and types fall back to the elementwise form. Checked against
//! the elementwise form in value and gradient in `tests/model.rs`.
//!
//! [`Mlp`](super::Mlp) does not use it yet: its floating-point sums differ from the
//! elementwise form's in the last bits, so switching changes every trained model slightly,
//! and the measured results in `docs/` would need to be measured again.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Device, Layout, Shape, Tensor};

fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("prelu: f32 only")
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("prelu: needs contiguous inputs"),
    }
}

/// `y = x` where `x > 0`, `a_j x` elsewhere, for `x` of shape `(n, h)` and `a` of shape `(h,)`.
struct Forward;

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
        let h = a.len();
        let mut y = Vec::with_capacity(x.len());
        for row in x.chunks_exact(h) {
            y.extend(
                row.iter()
                    .zip(a)
                    .map(|(&x, &a)| if x > 0.0 { x } else { a * x }),
            );
        }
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
        let gx = x.apply_op3_no_bwd(a, &g, &GradX)?;
        let ga = x.apply_op2_no_bwd(&g, &GradA)?;
        Ok((Some(gx), Some(ga)))
    }
}

/// `∂L/∂x = g` where `x > 0`, `a_j g` elsewhere.
struct GradX;

impl CustomOp3 for GradX {
    fn name(&self) -> &'static str {
        "suffice-prelu-grad-x"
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
        let mut out = Vec::with_capacity(x.len());
        for (xr, gr) in x.chunks_exact(h).zip(g.chunks_exact(h)) {
            out.extend(
                xr.iter()
                    .zip(gr)
                    .zip(a)
                    .map(|((&x, &g), &a)| if x > 0.0 { g } else { a * g }),
            );
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `∂L/∂a_j = Σ_i g_ij min(x_ij, 0)`.
struct GradA;

impl CustomOp2 for GradA {
    fn name(&self) -> &'static str {
        "suffice-prelu-grad-a"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (x, g) = (slice(s1, l1)?, slice(s2, l2)?);
        let h = l1.dims().last().copied().unwrap_or(1).max(1);
        let mut out = vec![0.0f32; h];
        for (xr, gr) in x.chunks_exact(h).zip(g.chunks_exact(h)) {
            for ((o, &x), &g) in out.iter_mut().zip(xr).zip(gr) {
                if x <= 0.0 {
                    *o += g * x;
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from(h)))
    }
}

/// PReLU of `x` (`(n, h)`) with per-unit slopes `a` (`(h,)`).
pub fn prelu(x: &Tensor, a: &Tensor) -> candle_core::Result<Tensor> {
    let fused = x.dtype() == DType::F32
        && a.dtype() == DType::F32
        && matches!(x.device(), Device::Cpu)
        && x.rank() == 2;
    if fused && a.dims() == [x.dim(1)?] {
        x.contiguous()?.apply_op2(&a.contiguous()?, Forward)
    } else {
        let r = x.relu()?;
        r.clone() + (x - r)?.broadcast_mul(a)?
    }
}
