//! Models: the MLP of the paper and the residual wrapper over an analytic base.

mod mlp;
mod residual;

pub use mlp::{Activation, Mlp, MlpConfig};
pub use residual::Residual;
