//! Layer normalisation over the last axis as one CPU `f32` operation with a hand-written
//! backward, for [`nn::LayerNorm`](crate::nn::LayerNorm): candle-nn's fused op has none.

use super::values;
use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};

/// `(x − μ)/√(σ² + eps) · w + b` over the last axis of a CPU `f32` matrix `x`.
pub(crate) fn layer_norm(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    eps: f64,
) -> candle_core::Result<Tensor> {
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, Forward(eps as f32))
}

/// Each row's mean and `1/√(σ² + eps)`, then `f(j, x̂_j)` for every entry.
fn rows(x: &[f32], d: usize, eps: f32, mut f: impl FnMut(usize, &[f32], f32, f32)) {
    for (r, row) in x.chunks_exact(d).enumerate() {
        let mean = row.iter().sum::<f32>() / d as f32;
        let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / d as f32;
        f(r, row, mean, 1.0 / (var + eps).sqrt());
    }
}

fn dims(xl: &Layout, wl: &Layout, bl: &Layout, op: &str) -> candle_core::Result<(usize, usize)> {
    match (xl.dims(), wl.dims(), bl.dims()) {
        (&[n, d], &[dw], &[db]) if dw == d && db == d && d > 0 => Ok((n, d)),
        (x, w, b) => candle_core::bail!("{op}: x {x:?}, weight {w:?}, bias {b:?}"),
    }
}

struct Forward(f32);

impl CustomOp3 for Forward {
    fn name(&self) -> &'static str {
        "suffice-layer-norm"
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
        let (n, d) = dims(xl, wl, bl, op)?;
        let (x, w, b) = (
            values(xs, xl, op)?,
            values(ws, wl, op)?,
            values(bs, bl, op)?,
        );
        let mut y = Vec::with_capacity(n * d);
        rows(x, d, self.0, |_, row, mean, rstd| {
            y.extend((0..d).map(|j| (row[j] - mean) * rstd * w[j] + b[j]));
        });
        Ok((CpuStorage::F32(y), Shape::from((n, d))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _y: &Tensor,
        g: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, d) = x.dims2()?;
        // One pass gives all three: rows 0..n are ∂L/∂x, row n ∂L/∂γ, row n+1 ∂L/∂β.
        let all = x.apply_op3_no_bwd(w, &g.contiguous()?, &Backward(self.0))?;
        let part = |t: &Tensor, start: usize, len: usize| {
            t.track_op().then(|| all.narrow(0, start, len)).transpose()
        };
        Ok((
            part(x, 0, n)?,
            part(w, n, 1)?.map(|t| t.reshape(d)).transpose()?,
            part(b, n + 1, 1)?.map(|t| t.reshape(d)).transpose()?,
        ))
    }
}

/// `∂L/∂x = rstd · (γg − mean(γg) − x̂ · mean(γg · x̂))`, `∂L/∂γ = Σ g x̂`, `∂L/∂β = Σ g`.
struct Backward(f32);

impl CustomOp3 for Backward {
    fn name(&self) -> &'static str {
        "suffice-layer-norm-grad"
    }
    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (x, w, g) = (
            values(xs, xl, op)?,
            values(ws, wl, op)?,
            values(gs, gl, op)?,
        );
        let (n, d) = dims(xl, wl, wl, op)?;
        if g.len() != n * d {
            candle_core::bail!("{op}: gradient {:?} for x {:?}", gl.dims(), xl.dims());
        }
        let mut out = vec![0.0f32; (n + 2) * d];
        let (gx, sums) = out.split_at_mut(n * d);
        let (gw, gb) = sums.split_at_mut(d);
        let mut xhat = vec![0.0f32; d];
        rows(x, d, self.0, |r, row, mean, rstd| {
            let gr = &g[r * d..(r + 1) * d];
            let (mut m1, mut m2) = (0.0f32, 0.0f32);
            for j in 0..d {
                xhat[j] = (row[j] - mean) * rstd;
                let wg = w[j] * gr[j];
                m1 += wg;
                m2 += wg * xhat[j];
                gw[j] += gr[j] * xhat[j];
                gb[j] += gr[j];
            }
            let (m1, m2) = (m1 / d as f32, m2 / d as f32);
            for j in 0..d {
                gx[r * d + j] = rstd * (w[j] * gr[j] - m1 - xhat[j] * m2);
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((n + 2, d))))
    }
}
