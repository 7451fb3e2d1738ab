//! Adam's update as three in-place passes over the CPU `f32` storages (moments, then the
//! variable), instead of about a dozen candle operations that each allocate. Each pass
//! computes exactly the expressions of the tensor form in `optim.rs`, in the same order,
//! so the two give the same bits (checked in `tests/suite/model.rs`). Used by
//! `solver/optim.rs`.

use crate::kernels::{Kernel, dispatch};
use candle_core::{CpuStorage, InplaceOp2, InplaceOp3, Layout, Tensor};

fn dst<'a>(s: &'a mut CpuStorage, l: &Layout) -> candle_core::Result<&'a mut [f32]> {
    super::values_mut(s, l, "adam")
}

fn src<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    super::values(s, l, "adam")
}

/// `m ← m β + g (1 − β)`, or with `g²` for the second moment.
struct Moment {
    decay: f32,
    weight: f32,
    square: bool,
}

struct MomentLoop<'a> {
    m: &'a mut [f32],
    g: &'a [f32],
    op: &'a Moment,
}

impl Kernel for MomentLoop<'_> {
    #[inline(always)]
    fn run(self) {
        let (b, w) = (self.op.decay, self.op.weight);
        // `+ 0.0` where candle's affine adds its zero offset: the same bits.
        if self.op.square {
            for (m, &g) in self.m.iter_mut().zip(self.g) {
                *m = (*m * b + 0.0) + ((g * g) * w + 0.0);
            }
        } else {
            for (m, &g) in self.m.iter_mut().zip(self.g) {
                *m = (*m * b + 0.0) + (g * w + 0.0);
            }
        }
    }
}

impl InplaceOp2 for Moment {
    fn name(&self) -> &'static str {
        "suffice-adam-moment"
    }
    fn cpu_fwd(
        &self,
        m: &mut CpuStorage,
        ml: &Layout,
        g: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<()> {
        let (m, g) = (dst(m, ml)?, src(g, gl)?);
        if m.len() != g.len() {
            candle_core::bail!("adam: {} moments for {} gradients", m.len(), g.len());
        }
        dispatch(MomentLoop { m, g, op: self });
        Ok(())
    }
}

/// `θ ← θ − lr · (m c₁) / (√(v c₂) + ε)`.
struct Apply {
    lr: f32,
    c1: f32,
    c2: f32,
    eps: f32,
}

struct ApplyLoop<'a> {
    p: &'a mut [f32],
    m: &'a [f32],
    v: &'a [f32],
    op: &'a Apply,
}

impl Kernel for ApplyLoop<'_> {
    #[inline(always)]
    fn run(self) {
        let Apply { lr, c1, c2, eps } = *self.op;
        for ((p, &m), &v) in self.p.iter_mut().zip(self.m).zip(self.v) {
            let step = (m * c1 + 0.0) / ((v * c2 + 0.0).sqrt() * 1.0 + eps);
            *p -= step * lr + 0.0;
        }
    }
}

impl InplaceOp3 for Apply {
    fn name(&self) -> &'static str {
        "suffice-adam-apply"
    }
    fn cpu_fwd(
        &self,
        p: &mut CpuStorage,
        pl: &Layout,
        m: &CpuStorage,
        ml: &Layout,
        v: &CpuStorage,
        vl: &Layout,
    ) -> candle_core::Result<()> {
        let (p, m, v) = (dst(p, pl)?, src(m, ml)?, src(v, vl)?);
        if p.len() != m.len() || p.len() != v.len() {
            candle_core::bail!(
                "adam: {} values, {} and {} moments",
                p.len(),
                m.len(),
                v.len()
            );
        }
        dispatch(ApplyLoop { p, m, v, op: self });
        Ok(())
    }
}

fn fusable(ts: &[&Tensor]) -> bool {
    super::fusable(ts) && ts.iter().all(|t| t.is_contiguous())
}

/// One Adam step on `p` with moments `(m, v)` and gradient `g`, all updated in place, if
/// they are contiguous CPU `f32` tensors; `Ok(false)` (nothing done) otherwise.
/// `c1`, `c2` are the bias corrections `1 / (1 − βᵗ)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn try_step(
    p: &Tensor,
    m: &Tensor,
    v: &Tensor,
    g: &Tensor,
    (beta1, beta2): (f64, f64),
    (c1, c2): (f64, f64),
    lr: f64,
    eps: f64,
) -> candle_core::Result<bool> {
    if !fusable(&[p, m, v]) || !super::fusable(&[g]) {
        return Ok(false);
    }
    let g = &g.contiguous()?;
    // The tensor form's scalars: f64 arguments that candle's affine turns into f32.
    let f = |x: f64| x as f32;
    m.inplace_op2(
        g,
        &Moment {
            decay: f(beta1),
            weight: f(1.0 - beta1),
            square: false,
        },
    )?;
    v.inplace_op2(
        g,
        &Moment {
            decay: f(beta2),
            weight: f(1.0 - beta2),
            square: true,
        },
    )?;
    p.inplace_op3(
        m,
        v,
        &Apply {
            lr: f(lr),
            c1: f(c1),
            c2: f(c2),
            eps: f(eps),
        },
    )?;
    Ok(true)
}
