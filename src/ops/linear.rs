//! A linear layer `y = x Wᵀ + b` as one fused candle operation with a hand-written
//! backward, on the CPU in `f32`.
//!
//! candle's `Linear` is a matmul, a broadcast add and, backward, a strided reduction
//! for the bias; here the bias goes into the product's accumulator and its gradient is
//! one pass over the rows. Other devices and types fall back to candle's ops. Checked
//! against `candle_nn::Linear` in value and gradient in `tests/suite/fused.rs`.

use super::{fusable, matrix, values};
use crate::kernels::{ColumnSums, View, dispatch, matmul};
use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Shape, Tensor};

struct Forward;

impl CustomOp3 for Forward {
    fn name(&self) -> &'static str {
        "suffice-linear"
    }
    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (x, w, b) = (
            values(xs, xl, op)?,
            values(ws, wl, op)?,
            values(bs, bl, op)?,
        );
        let ((n, i), (o, wi)) = (matrix(xl, op)?, matrix(wl, op)?);
        if wi != i || b.len() != o {
            candle_core::bail!(
                "{op}: x {:?}, w {:?}, b {:?}",
                xl.dims(),
                wl.dims(),
                bl.dims()
            );
        }
        let mut y = Vec::with_capacity(n * o);
        for _ in 0..n {
            y.extend_from_slice(b);
        }
        matmul(&mut y, View::rows(x, n, i), View::rows(w, o, i).t(), true)?;
        Ok((CpuStorage::F32(y), Shape::from((n, o))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _y: &Tensor,
        g: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        // Arguments with no variable behind them (data going in, frozen weights) need no
        // gradient: skip their products.
        let gx = x
            .track_op()
            .then(|| g.apply_op2_no_bwd(w, &GradInput))
            .transpose()?;
        let gw = w
            .track_op()
            .then(|| g.apply_op2_no_bwd(x, &GradWeight))
            .transpose()?;
        let gb = b
            .track_op()
            .then(|| g.apply_op1_no_bwd(&GradBias))
            .transpose()?;
        Ok((gx, gw, gb))
    }
}

/// `∂L/∂x = g W`.
struct GradInput;

impl CustomOp2 for GradInput {
    fn name(&self) -> &'static str {
        "suffice-linear-grad-x"
    }
    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (g, w) = (values(gs, gl, op)?, values(ws, wl, op)?);
        let ((n, o), (_, i)) = (matrix(gl, op)?, matrix(wl, op)?);
        let mut gx = vec![0.0; n * i];
        matmul(&mut gx, View::rows(g, n, o), View::rows(w, o, i), false)?;
        Ok((CpuStorage::F32(gx), Shape::from((n, i))))
    }
}

/// `∂L/∂W = gᵀ x`.
struct GradWeight;

impl CustomOp2 for GradWeight {
    fn name(&self) -> &'static str {
        "suffice-linear-grad-w"
    }
    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (g, x) = (values(gs, gl, op)?, values(xs, xl, op)?);
        let ((n, o), (_, i)) = (matrix(gl, op)?, matrix(xl, op)?);
        let mut gw = vec![0.0; o * i];
        matmul(&mut gw, View::rows(g, n, o).t(), View::rows(x, n, i), false)?;
        Ok((CpuStorage::F32(gw), Shape::from((o, i))))
    }
}

/// `∂L/∂b = Σ_rows g`.
struct GradBias;

impl CustomOp1 for GradBias {
    fn name(&self) -> &'static str {
        "suffice-linear-grad-b"
    }
    fn cpu_fwd(&self, gs: &CpuStorage, gl: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let g = values(gs, gl, op)?;
        let (_, o) = matrix(gl, op)?;
        let mut gb = vec![0.0f32; o];
        dispatch(ColumnSums { m: g, out: &mut gb });
        Ok((CpuStorage::F32(gb), Shape::from(o)))
    }
}

/// `x Wᵀ + b` for `x` of shape `(n, i)`, `w` of shape `(o, i)` and `b` of shape `(o,)`;
/// fused on the CPU in `f32`, candle's ops otherwise.
pub fn linear_forward(x: &Tensor, w: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    if fusable(&[x, w, b]) && x.rank() == 2 && w.rank() == 2 && b.rank() == 1 {
        x.contiguous()?
            .apply_op3(&w.contiguous()?, &b.contiguous()?, Forward)
    } else {
        x.broadcast_matmul(&w.t()?)?.broadcast_add(b)
    }
}
