//! Layer normalisation over the last axis, `y = (x − μ)/√(σ² + eps) · γ + β`: on a CPU
//! `f32` matrix one operation with a hand-written backward (`ops/layer_norm.rs`;
//! candle-nn's fused op has none), on other devices and types the composed candle ops
//! (they have autograd).

use crate::ops::{fusable, layer_norm as fused};
use candle_core::{Module, Tensor};
use candle_nn::{Init, VarBuilder};

/// A layer norm with a learned scale and shift, as `candle_nn::layer_norm(size, eps, vb)`
/// (variables `weight` and `bias`).
#[derive(Clone, Debug)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

/// A layer norm over `size` features, scale 1 and shift 0 at the start.
pub fn layer_norm(size: usize, eps: f64, vb: VarBuilder) -> candle_core::Result<LayerNorm> {
    Ok(LayerNorm {
        weight: vb.get_with_hints(size, "weight", Init::Const(1.0))?,
        bias: vb.get_with_hints(size, "bias", Init::Const(0.0))?,
        eps,
    })
}

impl LayerNorm {
    /// A layer norm from its scale and shift, `(size,)` each.
    pub fn new(weight: Tensor, bias: Tensor, eps: f64) -> Self {
        LayerNorm { weight, bias, eps }
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let (w, b) = (&self.weight, &self.bias);
        if fusable(&[x, w, b]) && x.rank() == 2 {
            return fused(x, w, b, self.eps);
        }
        let d = x.dim(candle_core::D::Minus1)? as f64;
        let centred = x.broadcast_sub(&(x.sum_keepdim(candle_core::D::Minus1)? / d)?)?;
        let var = (centred.sqr()?.sum_keepdim(candle_core::D::Minus1)? / d)?;
        centred
            .broadcast_div(&(var + self.eps)?.sqrt()?)?
            .broadcast_mul(w)?
            .broadcast_add(b)
    }
}
