//! Models: the MLP of the paper and the residual wrapper over an analytic base.

mod fused_mlp;
mod host;
mod linear;
mod matmul;
mod mlp;
pub(crate) mod prelu;
mod residual;

pub use crate::kernels::generic_ops;
pub use host::{HostMlp, SampleTape};
pub use linear::linear;
pub use matmul::matmul;
pub use mlp::{Activation, Mlp, MlpConfig};
pub use prelu::prelu;
pub use residual::Residual;

/// Any model behind a box: candle implements `Module` for closures but not for
/// `Box<dyn Module>`, so a model chosen at run time (from a spec, say) goes in one of these.
pub struct BoxModel(pub Box<dyn candle_nn::Module>);

impl candle_nn::Module for BoxModel {
    fn forward(&self, xs: &candle_core::Tensor) -> candle_core::Result<candle_core::Tensor> {
        self.0.forward(xs)
    }
}
