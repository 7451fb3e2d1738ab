//! The stochastic primal–dual method (the paper's Algorithm 1).
//!
//! Each step draws a batch, estimates the Lagrangian
//! `L(θ, λ) = E[l · I_K0] + Σ λ_i (E[h_i · I_Ki] − ε_i)`, takes a primal step on `θ`
//! (Adam or SGD) and a dual step on `λ` (by a [`DualRule`]), then projects `λ ≥ 0`.

use super::dual::{DualConfig, DualRule};
use super::optim::{PrimalConfig, PrimalOptimizer};
use super::problem::StochasticProblem;
use crate::error::{Error, Result};
use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};

/// When the dual step sees the primal step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpdateOrder {
    /// Both steps use the slacks at `θ_t` (Algorithm 1 as written).
    #[default]
    Simultaneous,
    /// Primal step first; the dual step uses the slacks at `θ_{t+1}` on the same batch
    /// (one more forward pass per step).
    Alternating,
}

/// Solver settings, unchecked; [`PrimalDualConfig::build`] validates them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrimalDualConfig {
    /// The primal optimiser.
    pub primal: PrimalConfig,
    /// The dual rule.
    #[serde(default)]
    pub dual: DualConfig,
    /// Initial multiplier `λ_0` for every constraint.
    #[serde(default)]
    pub lambda0: f64,
    /// Update order.
    #[serde(default)]
    pub order: UpdateOrder,
    /// Step size of the per-sample multipliers of pointwise constraints:
    /// `μ_j ← [μ_j + η (h_j − ε)]_+` for each sample `j` of the batch in the region.
    #[serde(default = "default_pointwise_lr")]
    pub pointwise_lr: f64,
}

fn default_pointwise_lr() -> f64 {
    1.0
}

impl Default for PrimalDualConfig {
    /// Adam at lr 1e-3 and dual gradient ascent at 0.01, from `λ_0 = 0`, simultaneous.
    fn default() -> Self {
        PrimalDualConfig {
            primal: PrimalConfig::adam(1e-3),
            dual: DualConfig::default(),
            lambda0: 0.0,
            order: UpdateOrder::Simultaneous,
            pointwise_lr: default_pointwise_lr(),
        }
    }
}

impl PrimalDualConfig {
    /// The validated solver.
    pub fn build(&self) -> Result<PrimalDual> {
        self.primal.check()?;
        if !(self.lambda0.is_finite() && self.lambda0 >= 0.0) {
            return Err(Error::invalid(
                "lambda0",
                format!("must be finite and ≥ 0, got {}", self.lambda0),
            ));
        }
        if !(self.pointwise_lr.is_finite() && self.pointwise_lr >= 0.0) {
            return Err(Error::invalid(
                "pointwise_lr",
                format!("must be finite and ≥ 0, got {}", self.pointwise_lr),
            ));
        }
        Ok(PrimalDual {
            pointwise_lr: self.pointwise_lr,
            mu: Vec::new(),
            primal: self.primal.clone(),
            rule: self.dual.build()?,
            lambda0: self.lambda0,
            order: self.order,
            optimizer: None,
            lambda: Vec::new(),
            step: 0,
        })
    }
}

/// What one step did, as observers see it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    /// Step number, from 1.
    pub step: u64,
    /// `E[l · I_K0]` on the batch, at `θ_t`.
    pub objective: f64,
    /// `L(θ_t, λ_t)` on the batch.
    pub lagrangian: f64,
    /// `E[h_i · I_Ki]` on the batch, at `θ_t`.
    pub constraints: Vec<f64>,
    /// `λ_{t+1}`, after the dual step and the projection.
    pub lambda: Vec<f64>,
}

/// The primal–dual solver and its running state (`λ`, the optimiser, the step count).
pub struct PrimalDual {
    pointwise_lr: f64,
    mu: Vec<Vec<f64>>,
    primal: PrimalConfig,
    rule: Box<dyn DualRule>,
    lambda0: f64,
    order: UpdateOrder,
    optimizer: Option<PrimalOptimizer>,
    lambda: Vec<f64>,
    step: u64,
}

fn scalar(t: &Tensor) -> Result<f64> {
    Ok(t.to_dtype(DType::F64)?.to_scalar::<f64>()?)
}

impl PrimalDual {
    /// Replaces the dual rule with one of the user's.
    pub fn with_rule(mut self, rule: Box<dyn DualRule>) -> Self {
        self.rule = rule;
        self
    }

    /// Prepares for `problem`: the optimiser over its variables and `λ = λ_0`. Called by
    /// the first [`PrimalDual::step`]; does nothing once initialised.
    pub fn init<P: StochasticProblem + ?Sized>(&mut self, problem: &P) -> Result<()> {
        if self.optimizer.is_none() {
            self.optimizer = Some(PrimalOptimizer::new(self.primal.clone(), problem.params())?);
            let m = problem.tolerances().len();
            if self.lambda.len() != m {
                self.lambda = vec![self.lambda0; m];
            }
            let sizes: Vec<usize> = problem.pointwise().iter().map(|p| p.2).collect();
            if self.mu.iter().map(Vec::len).collect::<Vec<_>>() != sizes {
                self.mu = sizes.iter().map(|&n| vec![0.0; n]).collect();
            }
        }
        Ok(())
    }

    /// Current multipliers.
    pub fn lambda(&self) -> &[f64] {
        &self.lambda
    }

    /// Sets the multipliers (to resume, or to fix `λ` with a zero dual step). Negative
    /// or non-finite values are refused.
    pub fn set_lambda(&mut self, lambda: Vec<f64>) -> Result<()> {
        if let Some((i, l)) = lambda
            .iter()
            .enumerate()
            .find(|(_, l)| !(l.is_finite() && **l >= 0.0))
        {
            return Err(Error::invalid(
                format!("lambda[{i}]"),
                format!("must be finite and ≥ 0, got {l}"),
            ));
        }
        self.lambda = lambda;
        Ok(())
    }

    /// The per-sample multipliers of each pointwise constraint, indexed by sample.
    pub fn pointwise_multipliers(&self) -> &[Vec<f64>] {
        &self.mu
    }

    /// Sets them (to resume); the sizes must match the problem's.
    pub fn set_pointwise_multipliers(&mut self, mu: Vec<Vec<f64>>) -> Result<()> {
        if mu.iter().flatten().any(|m| !(m.is_finite() && *m >= 0.0)) {
            return Err(Error::invalid(
                "pointwise multipliers",
                "must be finite and ≥ 0",
            ));
        }
        self.mu = mu;
        Ok(())
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The dual rule.
    pub fn rule(&self) -> &dyn DualRule {
        self.rule.as_ref()
    }

    /// Mutable access to the dual rule (to restore its state).
    pub fn rule_mut(&mut self) -> &mut dyn DualRule {
        self.rule.as_mut()
    }

    /// The primal optimiser, once initialised.
    pub fn optimizer(&self) -> Option<&PrimalOptimizer> {
        self.optimizer.as_ref()
    }

    /// Mutable access to the primal optimiser (to restore its state).
    pub fn optimizer_mut(&mut self) -> Option<&mut PrimalOptimizer> {
        self.optimizer.as_mut()
    }

    /// Sets the step counter (to resume).
    pub fn set_steps(&mut self, step: u64) {
        self.step = step;
    }

    /// One iteration of Algorithm 1.
    pub fn step<P: StochasticProblem + ?Sized>(&mut self, problem: &mut P) -> Result<StepRecord> {
        self.init(problem)?;
        let step = self.step + 1;
        let eps = problem.tolerances();
        if eps.len() != self.lambda.len() {
            return Err(Error::invalid(
                "lambda",
                format!(
                    "{} multipliers for {} constraints",
                    self.lambda.len(),
                    eps.len()
                ),
            ));
        }
        problem.draw()?;
        let eval = problem.evaluate()?;
        let names = problem.constraint_names();
        if eval.constraints.len() != eps.len() || names.len() != eps.len() {
            return Err(Error::Shape {
                context: "StochasticProblem".into(),
                reason: format!(
                    "{} tolerances, {} constraint names and {} constraint values: one of each per constraint",
                    eps.len(),
                    names.len(),
                    eval.constraints.len()
                ),
            });
        }
        let objective = scalar(&eval.objective)?;
        if !objective.is_finite() {
            return Err(Error::NonFinite {
                step,
                quantity: "objective".into(),
            });
        }
        let mut loss = eval.objective.clone();
        let mut values = Vec::with_capacity(eps.len());
        let mut lagrangian = objective;
        for (i, c) in eval.constraints.iter().enumerate() {
            let v = scalar(c)?;
            if !v.is_finite() {
                return Err(Error::NonFinite {
                    step,
                    quantity: format!("constraint '{}'", names[i]),
                });
            }
            let slack = c.affine(1.0, -eps[i])?;
            loss = (loss + self.rule.penalty(self.lambda[i], &slack)?)?;
            lagrangian += self.lambda[i] * (v - eps[i]);
            values.push(v);
        }
        let pw = problem.pointwise();
        if pw.len() != eval.pointwise.len() || pw.len() != self.mu.len() {
            return Err(Error::invalid(
                "pointwise",
                "the problem's pointwise constraints changed",
            ));
        }
        let mut pointwise_slacks = Vec::with_capacity(pw.len());
        for (k, (p, (_, eps_k, _))) in eval.pointwise.iter().zip(&pw).enumerate() {
            if p.indices.is_empty() {
                pointwise_slacks.push(Vec::new());
                continue;
            }
            let mu = self.mu[k].as_slice();
            let weights: Vec<f64> = p
                .indices
                .iter()
                .map(|&j| mu.get(j).copied().unwrap_or(0.0))
                .collect();
            let w = Tensor::from_vec(weights, p.indices.len(), p.values.device())?
                .to_dtype(p.values.dtype())?;
            let slack = p.values.affine(1.0, -eps_k)?;
            loss = (loss
                + slack
                    .mul(&w)?
                    .sum_all()?
                    .affine(1.0 / p.rows.max(1) as f64, 0.0)?)?;
            let s = slack.to_dtype(DType::F64)?.to_vec1::<f64>()?;
            if s.iter().any(|v| !v.is_finite()) {
                return Err(Error::NonFinite {
                    step,
                    quantity: format!("pointwise constraint '{}'", pw[k].0),
                });
            }
            pointwise_slacks.push(s);
        }
        let grads = loss.backward()?;
        let optimizer = self
            .optimizer
            .as_mut()
            .ok_or_else(|| Error::invalid("solver", "not initialised"))?;
        optimizer.step(&grads)?;

        let slacks: Vec<f64> = match self.order {
            UpdateOrder::Simultaneous => values.iter().zip(&eps).map(|(v, e)| v - e).collect(),
            UpdateOrder::Alternating => {
                let after = problem.evaluate()?;
                after
                    .constraints
                    .iter()
                    .zip(&eps)
                    .map(|(c, e)| Ok(scalar(c)? - e))
                    .collect::<Result<_>>()?
            }
        };
        self.rule.update(&mut self.lambda, &slacks);
        for (i, l) in self.lambda.iter_mut().enumerate() {
            if !l.is_finite() {
                return Err(Error::NonFinite {
                    step,
                    quantity: format!("lambda '{}'", names[i]),
                });
            }
            *l = l.max(0.0);
        }
        for ((mu, p), slacks) in self
            .mu
            .iter_mut()
            .zip(&eval.pointwise)
            .zip(&pointwise_slacks)
        {
            for (&j, g) in p.indices.iter().zip(slacks) {
                if let Some(m) = mu.get_mut(j) {
                    *m = (*m + self.pointwise_lr * g).max(0.0);
                }
            }
        }
        self.step = step;
        Ok(StepRecord {
            step,
            objective,
            lagrangian,
            constraints: values,
            lambda: self.lambda.clone(),
        })
    }
}
