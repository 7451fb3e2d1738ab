//! The MLP's hidden activation: a setting of the model (`model::Activation`, its one
//! public path), defined here because the fused kernels branch on it.

use serde::{Deserialize, Serialize};

/// Hidden-layer activation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// Parametric ReLU with one learned slope per unit, initialised at 0.25 (He et al.).
    #[default]
    Prelu,
    /// ReLU.
    Relu,
    /// tanh.
    Tanh,
}
