//! The stochastic primal–dual method (the paper's Algorithm 1).
//!
//! Each step draws a batch, estimates the Lagrangian
//! `L(θ, λ) = E[l · I_K0] + Σ λ_i (E[h_i · I_Ki] − ε_i)`, takes a primal step on `θ`
//! (Adam or SGD) and a dual step on `λ` (by a [`DualRule`], one per group of
//! constraints), then projects `λ ≥ 0` for inequalities; an equality's multiplier is free.
//! The step itself is in `step.rs`.

use super::dual::{DualConfig, DualRule};
use super::optim::{PrimalConfig, PrimalOptimizer};
use super::problem::StochasticProblem;
use crate::error::{Error, Result};
use crate::problem::Sense;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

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
    /// Extragradient (Korpelevich, 1976): a trial step of both players from `(θ_t, λ_t)`
    /// to `(θ', λ')`, then the real step from `(θ_t, λ_t)` with the gradients at
    /// `(θ', λ')`, on the same batch (two forward and backward passes per step). It damps
    /// the oscillation of simultaneous updates around a saddle point.
    Extragradient,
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
    /// Dual rules for single constraints, by name, instead of `dual` (a step size of its
    /// own, say, for a constraint on another scale).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub per_constraint: BTreeMap<String, DualConfig>,
    /// The primal rate over the run (default: constant).
    #[serde(default, skip_serializing_if = "is_default")]
    pub schedule: super::Schedule,
    /// Scale the primal gradient down to this global L2 norm where it is longer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_grad_norm: Option<f64>,
    /// Parameters with a rate (and weight decay) of their own, by name prefix.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<super::ParamGroup>,
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// The default step of the per-sample multipliers (also the spec's).
pub(crate) fn default_pointwise_lr() -> f64 {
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
            per_constraint: BTreeMap::new(),
            schedule: super::Schedule::default(),
            clip_grad_norm: None,
            groups: Vec::new(),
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
        self.schedule.check()?;
        if let Some(c) = self.clip_grad_norm.filter(|c| !(c.is_finite() && *c > 0.0)) {
            return Err(Error::invalid(
                "clip_grad_norm",
                format!("must be finite and > 0, got {c}"),
            ));
        }
        super::schedule::check_groups(&self.groups)?;
        let mut overrides = Vec::with_capacity(self.per_constraint.len());
        for (name, config) in &self.per_constraint {
            let rule = config.build().map_err(|e| match e {
                Error::InvalidParameter { name: n, reason } => {
                    Error::invalid(format!("per_constraint.{name}.{n}"), reason)
                }
                other => other,
            })?;
            overrides.push((name.clone(), rule));
        }
        Ok(PrimalDual {
            pointwise_lr: self.pointwise_lr,
            mu: Vec::new(),
            primal: self.primal.clone(),
            schedule: self.schedule,
            clip_grad_norm: self.clip_grad_norm,
            param_groups: self.groups.clone(),
            main: Some(self.dual.build()?),
            overrides,
            groups: Vec::new(),
            senses: Vec::new(),
            names: Vec::new(),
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

/// Constraints that share a dual rule.
pub(super) struct Group {
    /// Their indices among the problem's constraints.
    pub indices: Vec<usize>,
    /// The rule.
    pub rule: Box<dyn DualRule>,
}

/// The primal–dual solver and its running state (`λ`, the optimiser, the step count).
pub struct PrimalDual {
    pub(super) pointwise_lr: f64,
    pub(super) mu: Vec<Vec<f64>>,
    primal: PrimalConfig,
    schedule: super::Schedule,
    clip_grad_norm: Option<f64>,
    param_groups: Vec<super::ParamGroup>,
    /// The rule for constraints without one of their own, until `init` groups them.
    main: Option<Box<dyn DualRule>>,
    overrides: Vec<(String, Box<dyn DualRule>)>,
    pub(super) groups: Vec<Group>,
    pub(super) senses: Vec<Sense>,
    /// The constraints' names, read once by `init`.
    pub(super) names: Vec<String>,
    lambda0: f64,
    pub(super) order: UpdateOrder,
    pub(super) optimizer: Option<PrimalOptimizer>,
    pub(super) lambda: Vec<f64>,
    pub(super) step: u64,
}

impl PrimalDual {
    /// Replaces the dual rule (of every constraint without one of its own) with one of
    /// the user's. Before the first step only.
    pub fn with_rule(mut self, rule: Box<dyn DualRule>) -> Self {
        self.main = Some(rule);
        self
    }

    /// Prepares for `problem`: the optimiser over its variables, `λ = λ_0`, the groups of
    /// constraints by dual rule. Called by the first [`PrimalDual::step`]; does nothing
    /// once initialised.
    pub fn init<P: StochasticProblem + ?Sized>(&mut self, problem: &P) -> Result<()> {
        if self.optimizer.is_some() {
            return Ok(());
        }
        let names = problem.constraint_names();
        let m = problem.tolerances().len();
        let senses = problem.senses();
        // Names and values against tolerances: checked by the step, which sees all three.
        if senses.len() != m {
            return Err(Error::Shape {
                context: "StochasticProblem".into(),
                reason: format!(
                    "{m} tolerances and {} senses: one of each per constraint",
                    senses.len()
                ),
            });
        }
        let mut own = vec![false; m];
        let mut groups = Vec::new();
        for (name, rule) in std::mem::take(&mut self.overrides) {
            let i = names.iter().position(|n| *n == name).ok_or_else(|| {
                Error::invalid(
                    format!("per_constraint.{name}"),
                    format!("no constraint is named `{name}` (there are {names:?})"),
                )
            })?;
            match own.get_mut(i) {
                Some(o) => *o = true,
                None => {
                    return Err(Error::Shape {
                        context: "StochasticProblem".into(),
                        reason: format!("{} names for {m} tolerances", names.len()),
                    });
                }
            }
            groups.push(Group {
                indices: vec![i],
                rule,
            });
        }
        let main = self
            .main
            .take()
            .ok_or_else(|| Error::invalid("solver", "initialised twice"))?;
        groups.insert(
            0,
            Group {
                indices: (0..m).filter(|&i| !own[i]).collect(),
                rule: main,
            },
        );
        let eps = problem.tolerances();
        for g in &groups {
            let unitless = g.rule.in_units_of_epsilon();
            if let Some(&i) = g
                .indices
                .iter()
                .find(|&&i| unitless && (eps[i].is_nan() || eps[i] <= 0.0))
            {
                return Err(Error::invalid(
                    format!("constraints[{i}]"),
                    format!(
                        "the `{}` rule measures violations in units of ε, and `{}` has ε = {}: give it ε > 0 or another rule",
                        g.rule.name(),
                        names[i],
                        eps[i]
                    ),
                ));
            }
            if let Some(&i) = g.indices.iter().find(|&&i| !g.rule.supports(senses[i])) {
                return Err(Error::invalid(
                    format!("constraints[{i}]"),
                    format!(
                        "the `{}` rule cannot take the equality constraint `{}`",
                        g.rule.name(),
                        names[i]
                    ),
                ));
            }
        }
        if self.order == UpdateOrder::Extragradient && !problem.pointwise().is_empty() {
            return Err(Error::invalid(
                "order",
                "extragradient does not take pointwise constraints; use `simultaneous` or `alternating`",
            ));
        }
        let params = problem.params();
        let per_param = super::schedule::resolve_groups(
            &self.param_groups,
            &problem.param_names(),
            params.len(),
            self.primal.weight_decay(),
        )?;
        let controls = super::Controls {
            schedule: self.schedule,
            clip_grad_norm: self.clip_grad_norm,
            per_param: if self.param_groups.is_empty() {
                Vec::new()
            } else {
                per_param
            },
        };
        self.optimizer =
            Some(PrimalOptimizer::new(self.primal.clone(), params)?.with_controls(controls)?);
        if self.lambda.len() != m {
            self.lambda = vec![self.lambda0; m];
        }
        for (l, s) in self.lambda.iter_mut().zip(&senses) {
            *l = s.project(*l);
        }
        let sizes: Vec<usize> = problem.pointwise().iter().map(|p| p.2).collect();
        if self.mu.iter().map(Vec::len).collect::<Vec<_>>() != sizes {
            self.mu = sizes.iter().map(|&n| vec![0.0; n]).collect();
        }
        self.groups = groups;
        self.senses = senses;
        self.names = names;
        Ok(())
    }

    /// Current multipliers.
    pub fn lambda(&self) -> &[f64] {
        &self.lambda
    }

    /// Sets the multipliers (to resume, or to fix `λ` with a zero dual step). Negative
    /// or non-finite values are refused.
    pub fn set_lambda(&mut self, lambda: Vec<f64>) -> Result<()> {
        if !self.senses.is_empty() && lambda.len() != self.senses.len() {
            return Err(Error::invalid(
                "lambda",
                format!(
                    "{} values for {} constraints",
                    lambda.len(),
                    self.senses.len()
                ),
            ));
        }
        for (i, &l) in lambda.iter().enumerate() {
            let sense = self.senses.get(i).copied().unwrap_or_default();
            if !sense.admits(l) {
                return Err(Error::invalid(
                    format!("lambda[{i}]"),
                    match sense {
                        Sense::AtMost => format!("must be finite and ≥ 0, got {l}"),
                        Sense::Equal => format!("must be finite, got {l}"),
                    },
                ));
            }
        }
        self.lambda = lambda;
        Ok(())
    }

    /// The constraints' senses (known once initialised).
    pub fn senses(&self) -> &[Sense] {
        &self.senses
    }

    /// The per-sample multipliers of each pointwise constraint, indexed by sample.
    pub fn pointwise_multipliers(&self) -> &[Vec<f64>] {
        &self.mu
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The dual rules' names, one per group (the first holds the constraints without a
    /// rule of their own), with the constraints each moves.
    pub fn rules(&self) -> Vec<(&'static str, Vec<usize>)> {
        self.groups
            .iter()
            .map(|g| (g.rule.name(), g.indices.clone()))
            .collect()
    }

    /// By how much each constraint's tolerance was relaxed, where its rule relaxes.
    pub fn relaxations(&self) -> Vec<Option<f64>> {
        let mut out = vec![None; self.lambda.len()];
        for g in &self.groups {
            if let Some(u) = g.rule.relaxation() {
                for (&i, u) in g.indices.iter().zip(u) {
                    if let Some(o) = out.get_mut(i) {
                        *o = Some(u);
                    }
                }
            }
        }
        out
    }

    /// The primal optimiser, once initialised.
    pub fn optimizer(&self) -> Option<&PrimalOptimizer> {
        self.optimizer.as_ref()
    }
}
