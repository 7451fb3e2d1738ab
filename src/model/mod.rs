//! Models: the MLP of the paper and the residual wrapper over an analytic base.
//!
//! The MLP's forward pass exists four ways, one per setting, each checked against candle's
//! plain ops (`tests/suite/fused.rs`, `tests/suite/model.rs`):
//! - `Mlp::forward` on a CPU `f32` batch: the whole network as one autograd node
//!   (`fused_mlp.rs`), where training spends its time;
//! - `Mlp::forward_by_layer`: one node per layer (`linear.rs`, `prelu.rs`), for every
//!   other device, dtype or shape, so any backend trains;
//! - `HostMlp::forward` / `vjp`: one sample on the host without autograd, for a
//!   controller's decision, where candle's per-op overhead would dominate;
//! - `HostMlp::forward_rows` / `vjp_rows`: a batch of rows on the host through the same
//!   matrix kernels as the fused layers, for batched decisions.

mod host;
mod jet;
mod mlp;
mod residual;
mod seeded;
mod standardize;

pub use host::{HostFloat, HostLayer, HostMlp, SampleTape};
pub use jet::{Jet, JetMlp};
pub use mlp::{Activation, Mlp, MlpConfig};
pub use residual::Residual;
pub use seeded::{host_mlp, seeded_var_builder, trainable_by_name, vars_by_name};
pub use standardize::{Affine, STATS_PREFIX, Standardized, Standardizer};

/// Any model behind a box: candle implements `Module` for closures but not for
/// `Box<dyn Module>`, so a model chosen at run time (from a spec, say) goes in one of these.
/// `Send` and `Sync`, as candle's tensors are: a run can train on another thread (a
/// binding releases its interpreter's lock while it trains).
pub struct BoxModel(pub Box<dyn candle_nn::Module + Send + Sync>);

impl candle_nn::Module for BoxModel {
    fn forward(&self, xs: &candle_core::Tensor) -> candle_core::Result<candle_core::Tensor> {
        self.0.forward(xs)
    }
}
