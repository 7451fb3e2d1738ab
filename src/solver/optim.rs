//! Primal optimisers: Adam and SGD over candle `Var`s.
//!
//! Written here rather than taken from candle-nn so that their state (Adam's moments and
//! step count) is ours to save and restore. Adam matches candle-nn's `AdamW` with
//! `weight_decay: 0`, checked in `tests/model.rs`; on the CPU in `f32` it runs as three
//! in-place passes (`adam.rs`, its kernel, not a second Adam) that give the same bits as
//! the tensor form. The controller's Adam (`control/adam.rs`) is another step on
//! purpose: its rate decays within one decision and its state is never saved.

use crate::error::{Error, Result};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

/// A primal optimiser as configuration (the TOML form).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PrimalConfig {
    /// Adam (Kingma & Ba) without weight decay.
    Adam {
        /// Learning rate.
        lr: f64,
        /// First-moment decay.
        #[serde(default = "beta1")]
        beta1: f64,
        /// Second-moment decay.
        #[serde(default = "beta2")]
        beta2: f64,
        /// Denominator offset.
        #[serde(default = "adam_eps")]
        eps: f64,
    },
    /// Plain stochastic gradient descent.
    Sgd {
        /// Learning rate.
        lr: f64,
    },
}

fn beta1() -> f64 {
    0.9
}
fn beta2() -> f64 {
    0.999
}
fn adam_eps() -> f64 {
    1e-8
}

impl PrimalConfig {
    /// Adam with the usual defaults (β = 0.9, 0.999; ε = 1e-8).
    pub fn adam(lr: f64) -> Self {
        PrimalConfig::Adam {
            lr,
            beta1: beta1(),
            beta2: beta2(),
            eps: adam_eps(),
        }
    }

    /// SGD.
    pub fn sgd(lr: f64) -> Self {
        PrimalConfig::Sgd { lr }
    }

    /// Checks the parameters.
    pub fn check(&self) -> Result<()> {
        let pos = |name: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::invalid(
                    name,
                    format!("must be finite and > 0, got {v}"),
                ))
            }
        };
        match *self {
            PrimalConfig::Adam {
                lr,
                beta1,
                beta2,
                eps,
            } => {
                pos("primal.lr", lr)?;
                pos("primal.eps", eps)?;
                for (n, b) in [("primal.beta1", beta1), ("primal.beta2", beta2)] {
                    if !(0.0..1.0).contains(&b) {
                        return Err(Error::invalid(n, format!("must be in [0, 1), got {b}")));
                    }
                }
                Ok(())
            }
            PrimalConfig::Sgd { lr } => pos("primal.lr", lr),
        }
    }
}

/// The optimiser's running state.
pub struct PrimalOptimizer {
    config: PrimalConfig,
    vars: Vec<Var>,
    moments: Vec<(Tensor, Tensor)>,
    t: u64,
}

impl PrimalOptimizer {
    /// An optimiser over `vars` (checked config).
    pub fn new(config: PrimalConfig, vars: Vec<Var>) -> Result<Self> {
        config.check()?;
        let moments = match config {
            PrimalConfig::Adam { .. } => vars
                .iter()
                .map(|v| Ok((v.zeros_like()?, v.zeros_like()?)))
                .collect::<Result<Vec<_>>>()?,
            PrimalConfig::Sgd { .. } => Vec::new(),
        };
        Ok(PrimalOptimizer {
            config,
            vars,
            moments,
            t: 0,
        })
    }

    /// One step along the gradients in `grads`; variables without a gradient stay.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        match self.config {
            PrimalConfig::Sgd { lr } => {
                for v in &self.vars {
                    if let Some(g) = grads.get(v.as_tensor()) {
                        v.set(&v.as_tensor().sub(&g.affine(lr, 0.0)?)?)?;
                    }
                }
            }
            PrimalConfig::Adam {
                lr,
                beta1,
                beta2,
                eps,
            } => {
                let c1 = 1.0 / (1.0 - beta1.powi(self.t.min(i32::MAX as u64) as i32));
                let c2 = 1.0 / (1.0 - beta2.powi(self.t.min(i32::MAX as u64) as i32));
                for (v, (m, s)) in self.vars.iter().zip(self.moments.iter_mut()) {
                    let Some(g) = grads.get(v.as_tensor()) else {
                        continue;
                    };
                    let (betas, corrections) = ((beta1, beta2), (c1, c2));
                    if super::adam::try_step(v.as_tensor(), m, s, g, betas, corrections, lr, eps)? {
                        continue;
                    }
                    *m = ((&*m * beta1)? + (g * (1.0 - beta1))?)?;
                    *s = ((&*s * beta2)? + (g.sqr()? * (1.0 - beta2))?)?;
                    let m_hat = (&*m * c1)?;
                    let s_hat = (&*s * c2)?;
                    let step = m_hat.div(&(s_hat.sqrt()? + eps)?)?;
                    v.set(&v.as_tensor().sub(&(step * lr)?)?)?;
                }
            }
        }
        Ok(())
    }

    /// The variables it updates.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.t
    }

    /// The configuration.
    pub fn config(&self) -> &PrimalConfig {
        &self.config
    }

    /// Adam's `(m, v)` per variable (empty for SGD): part of [`super::SolverState`].
    pub(crate) fn moments(&self) -> &[(Tensor, Tensor)] {
        &self.moments
    }

    /// Checks that `moments` could be this optimiser's: one pair per variable of its
    /// shape (none for SGD), all finite.
    pub(crate) fn check_moments(&self, moments: &[(Tensor, Tensor)]) -> Result<()> {
        if moments.len() != self.moments.len() {
            return Err(Error::invalid(
                "optimizer",
                format!(
                    "{} moment pairs for {} variables",
                    moments.len(),
                    self.moments.len()
                ),
            ));
        }
        for (k, (var, (m, v))) in self.vars.iter().zip(moments).enumerate() {
            for (part, t) in [("m", m), ("v", v)] {
                if t.dims() != var.dims() || crate::transfer::first_non_finite(t)?.is_some() {
                    return Err(Error::invalid(
                        format!("optimizer.{part}[{k}]"),
                        format!("is not {:?} finite values", var.dims()),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Restores moments and step count saved from an optimiser of the same shape.
    pub(crate) fn restore(&mut self, moments: Vec<(Tensor, Tensor)>, t: u64) -> Result<()> {
        self.check_moments(&moments)?;
        // Copies on the variables' device and dtype: the moments are updated in place.
        let like = |x: Tensor, var: &Var| -> Result<Tensor> {
            Ok(x.to_dtype(var.dtype())?.to_device(var.device())?.copy()?)
        };
        self.moments = moments
            .into_iter()
            .zip(&self.vars)
            .map(|((m, v), var)| Ok((like(m, var)?, like(v, var)?)))
            .collect::<Result<_>>()?;
        self.t = t;
        Ok(())
    }
}
