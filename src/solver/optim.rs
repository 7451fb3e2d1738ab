//! Primal optimisers: Adam and SGD over candle `Var`s.
//!
//! Written here rather than taken from candle-nn so that their state (Adam's moments and
//! step count) is ours to save and restore. Adam matches candle-nn's `AdamW` with
//! `weight_decay: 0`, checked in `tests/suite/model.rs`; on the CPU in `f32` it runs as three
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
    /// Adam (Kingma & Ba); with `weight_decay`, AdamW (Loshchilov & Hutter): the decay
    /// decoupled from the moments, `θ ← θ (1 − lr·wd)` before each step.
    Adam {
        /// Learning rate.
        lr: f64,
        /// Decoupled weight decay (0: plain Adam).
        #[serde(default, skip_serializing_if = "is_zero")]
        weight_decay: f64,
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
        /// Weight decay: `θ ← θ (1 − lr·wd)` before each step (L2 regularisation).
        #[serde(default, skip_serializing_if = "is_zero")]
        weight_decay: f64,
    },
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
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
            weight_decay: 0.0,
            beta1: beta1(),
            beta2: beta2(),
            eps: adam_eps(),
        }
    }

    /// AdamW: Adam with decoupled weight decay `wd`.
    pub fn adam_w(lr: f64, wd: f64) -> Self {
        match Self::adam(lr) {
            PrimalConfig::Adam {
                beta1, beta2, eps, ..
            } => PrimalConfig::Adam {
                lr,
                weight_decay: wd,
                beta1,
                beta2,
                eps,
            },
            other => other,
        }
    }

    /// SGD.
    pub fn sgd(lr: f64) -> Self {
        PrimalConfig::Sgd {
            lr,
            weight_decay: 0.0,
        }
    }

    /// The same optimiser without weight decay.
    pub fn without_weight_decay(&self) -> Self {
        let mut c = self.clone();
        match &mut c {
            PrimalConfig::Adam { weight_decay, .. } | PrimalConfig::Sgd { weight_decay, .. } => {
                *weight_decay = 0.0
            }
        }
        c
    }

    /// The learning rate.
    pub fn lr(&self) -> f64 {
        match *self {
            PrimalConfig::Adam { lr, .. } | PrimalConfig::Sgd { lr, .. } => lr,
        }
    }

    /// The weight decay.
    pub fn weight_decay(&self) -> f64 {
        match *self {
            PrimalConfig::Adam { weight_decay, .. } | PrimalConfig::Sgd { weight_decay, .. } => {
                weight_decay
            }
        }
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
        let wd = self.weight_decay();
        if !(wd.is_finite() && wd >= 0.0) {
            return Err(Error::invalid(
                "primal.weight_decay",
                format!("must be finite and ≥ 0, got {wd}"),
            ));
        }
        match *self {
            PrimalConfig::Adam {
                lr,
                beta1,
                beta2,
                eps,
                ..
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
            PrimalConfig::Sgd { lr, .. } => pos("primal.lr", lr),
        }
    }
}

/// What shapes a primal step beyond the optimiser: the rate's schedule, the clipping of
/// the gradient's norm, and per parameter a multiplier of the rate and a weight decay.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Controls {
    /// The rate over the run.
    pub schedule: super::Schedule,
    /// Scale the gradient down to this global L2 norm where it is longer.
    pub clip_grad_norm: Option<f64>,
    /// Per parameter `(rate multiplier, weight decay)`; empty: `(1, the optimiser's)`.
    pub per_param: Vec<(f64, f64)>,
}

/// The optimiser's running state.
pub struct PrimalOptimizer {
    config: PrimalConfig,
    controls: Controls,
    vars: Vec<Var>,
    moments: Vec<(Tensor, Tensor)>,
    t: u64,
    last_norm: Option<f64>,
    schedule_step: Option<u64>,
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
            controls: Controls::default(),
            vars,
            moments,
            t: 0,
            last_norm: None,
            schedule_step: None,
        })
    }

    /// The same optimiser under `controls` (checked).
    pub fn with_controls(mut self, controls: Controls) -> Result<Self> {
        controls.schedule.check()?;
        if let Some(c) = controls
            .clip_grad_norm
            .filter(|c| !(c.is_finite() && *c > 0.0))
        {
            return Err(Error::invalid(
                "clip_grad_norm",
                format!("must be finite and > 0, got {c}"),
            ));
        }
        if !controls.per_param.is_empty() && controls.per_param.len() != self.vars.len() {
            return Err(Error::invalid(
                "groups",
                format!(
                    "{} per-parameter settings for {} parameters",
                    controls.per_param.len(),
                    self.vars.len()
                ),
            ));
        }
        self.controls = controls;
        Ok(self)
    }

    /// The controls it runs under.
    pub fn controls(&self) -> &Controls {
        &self.controls
    }

    /// Reads the schedule at step `k` from now on (the solver's step count), instead of
    /// the optimiser's own count.
    pub fn schedule_at(&mut self, k: u64) {
        self.schedule_step = Some(k);
    }

    /// The gradient's global L2 norm at the last step, where clipping measured it.
    pub fn last_grad_norm(&self) -> Option<f64> {
        self.last_norm
    }

    /// The factor clipping puts on this step's gradient (1 when it is short enough).
    /// The norm sums the variables' squares in f64 in a fixed order (sorted), so it does
    /// not depend on the order of the variables.
    fn clip_factor(&mut self, grads: &GradStore) -> Result<f64> {
        let Some(max) = self.controls.clip_grad_norm else {
            return Ok(1.0);
        };
        let mut squares = Vec::with_capacity(self.vars.len());
        for v in &self.vars {
            if let Some(g) = grads.get(v.as_tensor()) {
                let sq = g.to_dtype(candle_core::DType::F64)?.sqr()?.sum_all()?;
                squares.push(crate::transfer::scalar(&sq)?);
            }
        }
        squares.sort_by(f64::total_cmp);
        let norm = squares.iter().sum::<f64>().sqrt();
        self.last_norm = Some(norm);
        if !norm.is_finite() {
            return Err(Error::NonFinite {
                step: self.t,
                quantity: "gradient norm".into(),
            });
        }
        Ok(if norm > max { max / norm } else { 1.0 })
    }

    /// One step along the gradients in `grads`; variables without a gradient stay.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let clip = self.clip_factor(grads)?;
        let at = self.schedule_step.unwrap_or(self.t);
        let rate = self.config.lr() * self.controls.schedule.factor(at);
        let decay = self.config.weight_decay();
        let t = self.t.min(i32::MAX as u64) as i32;
        for (i, v) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(v.as_tensor()) else {
                continue;
            };
            let (scale, wd) = self
                .controls
                .per_param
                .get(i)
                .copied()
                .unwrap_or((1.0, decay));
            let lr = rate * scale;
            let clipped;
            let g = if clip < 1.0 {
                clipped = g.affine(clip, 0.0)?;
                &clipped
            } else {
                g
            };
            if wd > 0.0 {
                v.set(&v.as_tensor().affine(1.0 - lr * wd, 0.0)?)?;
            }
            match self.config {
                PrimalConfig::Sgd { .. } => {
                    v.set(&v.as_tensor().sub(&g.affine(lr, 0.0)?)?)?;
                }
                PrimalConfig::Adam {
                    beta1, beta2, eps, ..
                } => {
                    let c1 = 1.0 / (1.0 - beta1.powi(t));
                    let c2 = 1.0 / (1.0 - beta2.powi(t));
                    let (m, s) = &mut self.moments[i];
                    let (betas, corrections) = ((beta1, beta2), (c1, c2));
                    if crate::ops::adam::try_step(
                        v.as_tensor(),
                        m,
                        s,
                        g,
                        betas,
                        corrections,
                        lr,
                        eps,
                    )? {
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
            // A running mean of squares: a negative entry is a damaged file, not a state
            // training could reach (it would end the run at a NaN step later).
            if let Some(i) = crate::transfer::to_host(v)?.iter().position(|x| *x < 0.0) {
                return Err(Error::invalid(
                    format!("optimizer.v[{k}]"),
                    format!("Adam's second moment is a mean of squares, but entry {i} is negative"),
                ));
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
