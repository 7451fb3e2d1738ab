//! A learned correction on top of an analytic model: `φ(x) = f̂(x) + r_θ(x)`.

use candle_core::Tensor;
use candle_nn::Module;

/// `base(x) + correction(x)`. The base is any candle [`Module`]; a closure
/// `Fn(&Tensor) -> candle_core::Result<Tensor>` is one. Only the correction's variables
/// are usually trained.
#[derive(Clone, Debug)]
pub struct Residual<B, N> {
    /// The analytic model `f̂`.
    pub base: B,
    /// The learned correction `r_θ`.
    pub correction: N,
}

impl<B: Module, N: Module> Residual<B, N> {
    /// `base + correction`.
    pub fn new(base: B, correction: N) -> Self {
        Residual { base, correction }
    }
}

impl<B: Module, N: Module> Module for Residual<B, N> {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        self.base.forward(xs)? + self.correction.forward(xs)?
    }
}
