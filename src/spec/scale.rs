//! Constraints that start orders of magnitude above their ε: found by `check` on the
//! rows its dry run reads, at the weights training starts from.

use super::Experiment;
use crate::data::Dataset;
use crate::error::Result;
use candle_core::Device;
use serde::Serialize;

pub use crate::solver::FAR_ABOVE;

/// A constraint whose value at the initial weights is more than [`FAR_ABOVE`] times its
/// ε. The dual step and ε act in the units of `h`, so such a start is usually a matter
/// of scale (`docs/training.md`, "The dual step and ε").
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FarAboveEpsilon {
    /// The constraint's name.
    pub name: String,
    /// Its value at the initial weights on the rows read.
    pub value: f64,
    /// Its ε.
    pub epsilon: f64,
    /// Whether the model is standardised already (`[model] standardize = true`).
    #[serde(skip)]
    pub standardized: bool,
}

impl std::fmt::Display for FarAboveEpsilon {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "`{}` starts at {:.4e}, {:.0}× its ε = {:e}: ε and the dual step act in its units, \
             so λ grows by about the dual step × {:.3e} a step at first ({}, \
             or see docs/training.md, \"The dual step and ε\")",
            self.name,
            self.value,
            self.value / self.epsilon,
            self.epsilon,
            self.value,
            if self.standardized {
                "the model is standardised: a smaller dual step, or an ε in h's units"
            } else {
                "standardise the model, `[model] standardize = true`"
            }
        )
    }
}

impl Experiment {
    /// The expected-value constraints (not rates, whose `h` is an indicator) whose value
    /// on `sample` at the initial weights is more than [`FAR_ABOVE`] × their ε > 0.
    /// Nothing where the terms cannot be scored there (the dry run reports why).
    pub(crate) fn far_above_epsilon(&self, sample: &Dataset) -> Result<Vec<FarAboveEpsilon>> {
        let varmap = candle_nn::VarMap::new();
        let dev = Device::Cpu;
        let model = self.build_model(sample, &varmap, &dev)?;
        let p = self.problem();
        let rule = crate::problem::MetRule::default();
        let Ok(scores) = crate::problem::evaluate(p, &model, sample, &dev, &rule) else {
            return Ok(Vec::new());
        };
        Ok(p.constraints()
            .iter()
            .filter(|c| c.exact.is_none() && c.epsilon > 0.0)
            .filter_map(|c| {
                let value = scores.get(&c.name)?.value?;
                (value.is_finite() && value > FAR_ABOVE * c.epsilon).then(|| FarAboveEpsilon {
                    name: c.name.clone(),
                    value,
                    epsilon: c.epsilon,
                    standardized: self.spec.model.standardize,
                })
            })
            .collect())
    }
}
