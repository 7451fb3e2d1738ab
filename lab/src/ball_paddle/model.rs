//! A controller's impact model in both forms: the candle module (what Algorithm 2
//! differentiates by autograd and what every prediction reports) and its `f64` jet for
//! the second-order controller, built once from the same weights.

use super::analytic::Analytic;
use super::second_order::{ImpactJet, SMOOTHING};
use candle_core::{Module, Tensor};
use suffice::Result;
use suffice::model::{HostMlp, JetMlp, Mlp, Residual};

/// An impact model: Eq. 15, a network, or Eq. 15 plus a network.
pub struct PaddleModel {
    module: Box<dyn Module>,
    jet: ImpactJet,
}

fn jet_of(net: &Mlp) -> Result<JetMlp> {
    JetMlp::from_host(&HostMlp::from_mlp(net)?).smoothed(SMOOTHING)
}

impl PaddleModel {
    /// Eq. 15 alone.
    pub fn analytic(base: Analytic) -> Self {
        PaddleModel {
            module: Box::new(base),
            jet: ImpactJet::Analytic(base),
        }
    }

    /// A network predicting the rebound.
    pub fn full(net: Mlp) -> Result<Self> {
        Ok(PaddleModel {
            jet: ImpactJet::Full(jet_of(&net)?),
            module: Box::new(net),
        })
    }

    /// Eq. 15 plus a network's correction.
    pub fn residual(base: Analytic, net: Mlp) -> Result<Self> {
        Ok(PaddleModel {
            jet: ImpactJet::Residual(base, jet_of(&net)?),
            module: Box::new(Residual::new(base, net)),
        })
    }

    /// The `f64` form with derivatives (PReLU kinks rounded by [`SMOOTHING`]).
    pub fn jet(&self) -> &ImpactJet {
        &self.jet
    }
}

impl Module for PaddleModel {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        self.module.forward(xs)
    }
}
