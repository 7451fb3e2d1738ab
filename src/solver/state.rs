//! The solver's running state as one value: what [`PrimalDual`] carries from one step to
//! the next, taken with [`PrimalDual::state`] and put back with [`PrimalDual::restore`]
//! (checkpoints are written from it, `checkpoint.rs`).

use super::primal_dual::PrimalDual;
use crate::error::{Error, Result};
use candle_core::Tensor;

/// A snapshot of [`PrimalDual`]'s running state. The small parts are numbers; Adam's
/// moments are tensors, one `(m, v)` pair per trained variable in the optimiser's order.
#[derive(Clone, Debug)]
pub struct SolverState {
    /// Steps taken.
    pub step: u64,
    /// `λ`, one per constraint.
    pub lambda: Vec<f64>,
    /// Each dual rule's own state, one entry per group of constraints (empty where the
    /// rule keeps none).
    pub rule: Vec<Vec<f64>>,
    /// The per-sample multipliers of each pointwise constraint.
    pub pointwise: Vec<Vec<f64>>,
    /// The primal optimiser's step count.
    pub optimizer_steps: u64,
    /// Adam's `(m, v)` per variable; empty for SGD.
    pub moments: Vec<(Tensor, Tensor)>,
}

impl PrimalDual {
    /// The running state (after [`PrimalDual::init`]; before it, the state of a solver
    /// that has not started).
    pub fn state(&self) -> SolverState {
        let (optimizer_steps, moments) = match &self.optimizer {
            Some(opt) => (opt.steps(), opt.moments().to_vec()),
            None => (0, Vec::new()),
        };
        SolverState {
            step: self.step,
            lambda: self.lambda.clone(),
            rule: self.groups.iter().map(|g| g.rule.state()).collect(),
            pointwise: self.mu.clone(),
            optimizer_steps,
            moments,
        }
    }

    /// Puts a state back, on a solver initialised on the same problem. Every part is
    /// checked against this solver first (counts, shapes, signs, finiteness); on an error
    /// nothing has changed. The error's field names the part (`lambda[2]`, `rule`, …).
    pub fn restore(&mut self, state: SolverState) -> Result<()> {
        self.check_state(&state)?;
        if let Some(opt) = self.optimizer.as_mut() {
            opt.restore(state.moments, state.optimizer_steps)?;
        }
        for (g, s) in self.groups.iter_mut().zip(&state.rule) {
            g.rule.set_state(s)?;
        }
        self.lambda = state.lambda;
        self.mu = state.pointwise;
        self.step = state.step;
        Ok(())
    }

    fn check_state(&self, s: &SolverState) -> Result<()> {
        let Some(opt) = &self.optimizer else {
            return Err(Error::invalid(
                "solver",
                "initialise the solver on its problem before restoring a state",
            ));
        };
        let m = self.lambda.len();
        if s.lambda.len() != m {
            return Err(Error::invalid(
                "lambda",
                format!(
                    "{} multipliers for a problem with {m} constraints",
                    s.lambda.len()
                ),
            ));
        }
        if let Some((i, (l, sense))) = s
            .lambda
            .iter()
            .zip(&self.senses)
            .enumerate()
            .find(|(_, (l, sense))| !sense.admits(**l))
        {
            return Err(Error::invalid(
                format!("lambda[{i}]"),
                format!("{l} is not a multiplier of a `{sense:?}` constraint"),
            ));
        }
        let fits = s.rule.len() == self.groups.len()
            && s.rule.iter().zip(&self.groups).all(|(r, g)| {
                (r.is_empty() || r.len() == g.indices.len()) && r.iter().all(|v| v.is_finite())
            });
        if !fits {
            return Err(Error::invalid(
                "rule",
                format!(
                    "the dual rule's state {:?} is not one set of finite values per rule ({} rules for {m} constraints)",
                    s.rule,
                    self.groups.len()
                ),
            ));
        }
        // Extragradient takes two optimiser steps per solver step.
        if s.optimizer_steps > s.step.saturating_mul(2) {
            return Err(Error::invalid(
                "optimizer_steps",
                format!(
                    "{} optimiser steps in {} solver steps",
                    s.optimizer_steps, s.step
                ),
            ));
        }
        opt.check_moments(&s.moments)?;
        let sizes: Vec<usize> = self.mu.iter().map(Vec::len).collect();
        if s.pointwise.len() != sizes.len() {
            return Err(Error::invalid(
                "pointwise",
                format!(
                    "{} pointwise constraints for a problem with {}",
                    s.pointwise.len(),
                    sizes.len()
                ),
            ));
        }
        for (k, (mu, &n)) in s.pointwise.iter().zip(&sizes).enumerate() {
            if mu.len() != n || mu.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(Error::invalid(
                    format!("pointwise[{k}]"),
                    format!("is not {n} finite values ≥ 0"),
                ));
            }
        }
        Ok(())
    }
}
