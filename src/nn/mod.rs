//! Layers to build one's own model from, drop-in for candle-nn's and built the same way
//! (`suffice::nn::linear(in, out, vb.pp("l1"))`, the same variable names), on the crate's
//! fast CPU kernels. A parameterless activation between layers is candle-nn's own
//! (`candle_nn::Activation`, or `candle_nn::func(|x| x.tanh())`); the crate's one
//! `Activation` is the MLP's setting, [`crate::model::Activation`].
//!
//! A model built from candle-nn's own layers trains too, with two costs this module
//! removes: candle 0.11's CPU matmul asks the kernel for the CPU topology on every product
//! unless `RAYON_NUM_THREADS` is set (tens of µs per call, most of a small model's time),
//! and `candle_nn::LayerNorm` has no backward pass (`apply_op3_no_bwd`): nothing before it,
//! nor its own scale and shift, receives a gradient.

mod layer_norm;

pub use layer_norm::{LayerNorm, layer_norm};

use candle_core::{Module, Tensor};
use candle_nn::{Init, VarBuilder};

/// `y = x Wᵀ + b`, as `candle_nn::Linear`, through [`crate::ops::linear_forward`] (bias in the
/// product's accumulator, hand-written backward) on a CPU `f32` matrix.
#[derive(Clone, Debug)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// A layer from its weight `(out, in)` and optional bias `(out,)`.
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Self {
        Linear { weight, bias }
    }

    /// The weight, `(out, in)`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, `(out,)`.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        match (&self.bias, x.rank()) {
            (Some(b), 2) => crate::ops::linear_forward(x, &self.weight, b),
            (None, 2) => crate::ops::matmul(x, &self.weight.t()?),
            (Some(b), _) => x.broadcast_matmul(&self.weight.t()?)?.broadcast_add(b),
            (None, _) => x.broadcast_matmul(&self.weight.t()?),
        }
    }
}

/// The weights' and bias's initialisation: candle-nn's (Kaiming-normal weights, a
/// uniform bias of ±1/√in).
fn linear_vars(
    input: usize,
    output: usize,
    bias: bool,
    vb: &VarBuilder,
) -> candle_core::Result<Linear> {
    let weight = vb.get_with_hints(
        (output, input),
        "weight",
        candle_nn::init::DEFAULT_KAIMING_NORMAL,
    )?;
    let bias = bias
        .then(|| {
            let bound = 1.0 / (input as f64).sqrt();
            vb.get_with_hints(
                output,
                "bias",
                Init::Uniform {
                    lo: -bound,
                    up: bound,
                },
            )
        })
        .transpose()?;
    Ok(Linear { weight, bias })
}

/// A linear layer with bias, as `candle_nn::linear`.
pub fn linear(input: usize, output: usize, vb: VarBuilder) -> candle_core::Result<Linear> {
    linear_vars(input, output, true, &vb)
}

/// A linear layer without bias, as `candle_nn::linear_no_bias`.
pub fn linear_no_bias(input: usize, output: usize, vb: VarBuilder) -> candle_core::Result<Linear> {
    linear_vars(input, output, false, &vb)
}
