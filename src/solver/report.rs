//! The final report of a run.

use crate::problem::Sense;
use crate::problem::{MetRule, sig};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Why a run stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The step (or epoch) limit was reached.
    MaxSteps,
    /// The convergence rule fired.
    Converged,
    /// Stopped on request ([`super::Trainer::stop_when`], a signal in the CLI) before its
    /// limit: the checkpoint and the record hold the last step, ready to resume.
    Interrupted,
    /// Validation found no better model in `patience` scorings in a row.
    EarlyStopped,
}

/// One constraint at the end of a run, evaluated on all the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ConstraintReport {
    /// Name.
    pub name: String,
    /// `E[h · I_K]` on all the data.
    pub value: f64,
    /// Tolerance `ε`.
    pub epsilon: f64,
    /// `≤ ε` or `= ε`.
    #[serde(default)]
    pub sense: Sense,
    /// Final multiplier `λ`.
    pub lambda: f64,
    /// Met: the violation is at most `allowance`.
    pub satisfied: bool,
    /// The violation the feasibility tolerance allows at this `ε`.
    #[serde(default)]
    pub allowance: f64,
    /// How much the resilient rule relaxed ε (`None` for other rules).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relaxation: Option<f64>,
    /// No row of the data lies in its region: nothing was measured, and it is not met.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub empty_region: bool,
}

/// The duality gap, estimated: `P̂ − D̂`.
///
/// `P̂` is the objective (on all the data) of the best iterate found feasible among the
/// whole-data evaluations of the run (the final one and those of the gap estimate);
/// `D̂ = min_θ L(θ, λ)` at the final `λ`, approximated by continuing the primal descent
/// at that fixed `λ`. The approximation stops above the true minimum, so `D̂` may exceed
/// the dual function's value: `descent_still_moving` (how much `L` fell over the last
/// tenth of the descent) says how far from settled it was. Weak duality gives
/// `D(λ) ≤ P*` for the true minimum; the paper's Theorem 2 bounds the gap by
/// `‖λ*‖₁ K δ` for a rich enough parametrisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GapEstimate {
    /// `P̂`, or `None` when no evaluated iterate was feasible.
    pub primal: Option<f64>,
    /// `D̂`: `L(θ̂, λ)` after the descent at fixed `λ`.
    pub dual: f64,
    /// `P̂ − D̂`.
    pub gap: Option<f64>,
    /// Steps of descent at fixed `λ`.
    pub steps: u64,
    /// How much `L` fell over the last tenth of those steps (an error bar for `D̂`).
    pub descent_still_moving: f64,
}

/// A constraint that stayed violated while its multiplier kept growing: the tolerance
/// asked for is probably more than the model and data can give.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Infeasible {
    /// The constraint.
    pub name: String,
    /// The tolerance asked for.
    pub epsilon: f64,
    /// The batch value closest to ε in the second half of the run (ε plus the smallest
    /// violation seen there).
    pub best: f64,
    /// The value on all the data at the end.
    pub value: f64,
    /// `λ` halfway through and at the end.
    pub lambda: (f64, f64),
    /// What to do about it.
    pub suggestion: String,
}

/// How far above ε a constraint's starting value must be to be named a matter of scale
/// (`suffice check`'s warning, the infeasibility diagnosis).
pub const FAR_ABOVE: f64 = 100.0;

/// A pointwise constraint at the end of a run, over all the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointwiseReport {
    /// Name.
    pub name: String,
    /// Tolerance `ε`.
    pub epsilon: f64,
    /// Samples in the region.
    pub in_region: usize,
    /// Samples with `h > ε`.
    pub violated: usize,
    /// The largest `h` in the region.
    pub max: f64,
    /// Samples whose multiplier is positive.
    pub active: usize,
    /// The largest multiplier.
    pub max_multiplier: f64,
    /// Whether every sample in the region meets `h ≤ ε` within the run's tolerance (its
    /// largest `h` does): a pointwise constraint is met only where all its samples are,
    /// and not at all over an empty region (nothing was measured).
    pub satisfied: bool,
}

/// The result of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Steps taken.
    pub steps: u64,
    /// Why it stopped.
    pub stop: StopReason,
    /// Wall time of the training steps of this run (a resumed run counts its own), s.
    #[serde(default)]
    pub seconds: f64,
    /// Samples the steps drew per second of `seconds`, where the problem counts samples.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples_per_second: Option<f64>,
    /// `E[l · I_K0]` on all the data.
    pub objective: f64,
    /// `L(θ, λ)` on all the data, at the final `θ` and `λ`.
    pub lagrangian: f64,
    /// The complementary-slackness term `Σ λ_i g_i = L − objective` at the final `(θ, λ)`:
    /// zero at a KKT point, but also whenever `λ = 0`, so it is *not* a duality gap.
    pub complementary_slackness: f64,
    /// An estimate of the duality gap itself, when the run was asked for one
    /// ([`crate::solver::Trainer::duality_gap`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duality_gap: Option<GapEstimate>,
    /// Per constraint.
    pub constraints: Vec<ConstraintReport>,
    /// Constraints diagnosed as infeasible.
    #[serde(default)]
    pub infeasible: Vec<Infeasible>,
    /// Pointwise constraints.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pointwise: Vec<PointwiseReport>,
    /// What scoring on held-out rows during the run found.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<super::ValidationReport>,
}

impl Report {
    /// Whether every constraint is met on all the data: each expectation constraint, and
    /// each pointwise constraint at every sample of its region.
    pub fn feasible(&self) -> bool {
        self.constraints.iter().all(|c| c.satisfied) && self.pointwise.iter().all(|p| p.satisfied)
    }

    /// Builds the report from whole-data estimates; "met" is judged by `rule`.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        steps: u64,
        stop: StopReason,
        objective: f64,
        values: &[f64],
        names: &[String],
        tolerances: &[f64],
        senses: &[Sense],
        lambda: &[f64],
        rule: &MetRule,
    ) -> Self {
        let constraints: Vec<ConstraintReport> = names
            .iter()
            .zip(values)
            .zip(tolerances.iter().zip(lambda))
            .zip(senses)
            .enumerate()
            .map(
                |(i, (((name, &value), (&epsilon, &lambda)), &sense))| ConstraintReport {
                    name: name.clone(),
                    value,
                    epsilon,
                    sense,
                    lambda,
                    satisfied: rule.met(i, sense, value, epsilon),
                    allowance: rule.of(i).allowance(epsilon),
                    relaxation: None,
                    empty_region: false,
                },
            )
            .collect();
        let penalty: f64 = constraints
            .iter()
            .map(|c| c.lambda * (c.value - c.epsilon))
            .sum();
        Report {
            steps,
            stop,
            seconds: 0.0,
            samples_per_second: None,
            objective,
            lagrangian: objective + penalty,
            complementary_slackness: penalty,
            duality_gap: None,
            constraints,
            infeasible: Vec::new(),
            pointwise: Vec::new(),
            validation: None,
        }
    }

    /// Flags each constraint unmet at the end whose violation persisted (its best batch
    /// value over the second half of the run still misses ε by more than the tolerance
    /// allows) while `|λ|` grew over that half by more than rounding; `best` holds, per
    /// constraint, the smallest batch violation of the second half, `lambda_mid` the
    /// multipliers halfway, `start` the batch values at the run's first step (when known):
    /// one that began over [`FAR_ABOVE`] × ε is named as a likely matter of scale.
    pub fn diagnose(&mut self, best: &[f64], lambda_mid: &[f64], start: Option<&[f64]>) {
        self.infeasible = self
            .constraints
            .iter()
            .zip(best.iter().zip(lambda_mid))
            .filter(|(c, (best, mid))| {
                let grew = c.lambda.abs() > mid.abs() * (1.0 + 1e-6) + 1e-12;
                !c.satisfied && **best > c.allowance && grew
            })
            .enumerate()
            .map(|(i, (c, (&best, &mid)))| {
                let scale = match start.and_then(|s| s.get(i)) {
                    Some(&h0) if c.sense == Sense::AtMost && c.epsilon > 0.0 && h0 > FAR_ABOVE * c.epsilon => {
                        format!(
                            ". It started at {}, {:.0}× ε: λ grew before the model had learned the targets' scale, \
                             which is often the cause; standardise the model (`[model] standardize = true`) or take a \
                             smaller dual step (docs/training.md, \"The dual step and ε\")",
                            sig(h0),
                            h0 / c.epsilon
                        )
                    }
                    _ => String::new(),
                };
                let reached = c.epsilon + best;
                let looser = reached.max(c.value);
                Infeasible {
                    name: c.name.clone(),
                    epsilon: c.epsilon,
                    best: reached,
                    value: c.value,
                    lambda: (mid, c.lambda),
                    suggestion: match c.sense {
                        Sense::AtMost => format!(
                            "`{}` stayed above ε = {} (closest batch value in the second half {}, final {}) while |λ| grew from {} to {}; \
                             loosen ε to at least {}, let the resilient dual rule (`kind = \"resilient\"`) find \
                             the relaxation, or train longer if λ was still settling{}",
                            crate::problem::shown(&c.name),
                            sig(c.epsilon),
                            sig(reached),
                            sig(c.value),
                            sig(mid),
                            sig(c.lambda),
                            sig(looser),
                            scale
                        ),
                        // An equality has no looser side: the target itself is what the model
                        // cannot reach.
                        Sense::Equal => format!(
                            "`{}` stayed away from its target {} (closest batch value in the second half within {} of it, final {}) while |λ| grew from {} to {}; \
                             set the target to a value the model can reach (the final value is one), make it an inequality, \
                             or train longer if λ was still settling",
                            crate::problem::shown(&c.name),
                            sig(c.epsilon),
                            sig(best),
                            sig(c.value),
                            sig(mid),
                            sig(c.lambda)
                        ),
                    },
                }
            })
            .collect();
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "steps {} ({:?}) in {:.2} s",
            self.steps, self.stop, self.seconds
        )?;
        match self.samples_per_second {
            Some(r) => writeln!(f, ", {r:.0} samples/s")?,
            None => writeln!(f)?,
        }
        writeln!(f, "objective   {:.6}", self.objective)?;
        writeln!(f, "lagrangian  {:.6}", self.lagrangian)?;
        writeln!(f, "Σ λ·g       {}", sig(self.complementary_slackness))?;
        if let Some(g) = &self.duality_gap {
            let opt = |v: Option<f64>| v.map_or_else(|| "— (no feasible iterate)".into(), sig);
            writeln!(
                f,
                "duality gap {} (primal {}, dual {} after {} steps at fixed λ, still moving {})",
                opt(g.gap),
                opt(g.primal),
                sig(g.dual),
                g.steps,
                sig(g.descent_still_moving)
            )?;
        }
        for c in &self.constraints {
            if c.empty_region {
                writeln!(
                    f,
                    "constraint {:<16} — (no row in its region: not measured, not met) ε = {}  λ = {}",
                    crate::problem::shown(&c.name),
                    sig(c.epsilon),
                    sig(c.lambda),
                )?;
                continue;
            }
            let sign = if c.satisfied {
                c.sense.symbol()
            } else {
                c.sense.negated()
            };
            writeln!(
                f,
                "constraint {:<16} {} {sign} ε = {}  λ = {}{}",
                crate::problem::shown(&c.name),
                sig(c.value),
                sig(c.epsilon),
                sig(c.lambda),
                if c.satisfied && c.sense.violation(c.value, c.epsilon) > 0.0 {
                    format!("  (within the tolerance {})", sig(c.allowance))
                } else {
                    String::new()
                }
            )?;
            if let Some(u) = c.relaxation {
                writeln!(
                    f,
                    "  relaxed by u = {} (ε + u = {})",
                    sig(u),
                    sig(c.epsilon + u)
                )?;
            }
        }
        for p in &self.pointwise {
            let max = match p.in_region {
                0 => "— (no sample in its region)".to_string(),
                _ => sig(p.max),
            };
            writeln!(
                f,
                "pointwise  {:<16} max {max} ≤ {} {}, {} of {} samples above ε, {} active multipliers (max {})",
                crate::problem::shown(&p.name),
                sig(p.epsilon),
                match (p.in_region, p.satisfied) {
                    (0, _) => "not measured",
                    (_, true) => "met",
                    (_, false) => "NOT met",
                },
                p.violated,
                p.in_region,
                p.active,
                sig(p.max_multiplier)
            )?;
        }
        for d in &self.infeasible {
            writeln!(f, "infeasible: {}", d.suggestion)?;
        }
        if let Some(v) = &self.validation {
            let best = match &v.best {
                Some(b) if b.feasible => format!(
                    "best feasible at step {}: objective {}{}",
                    b.step,
                    b.objective.map_or_else(|| "—".into(), sig),
                    v.kept
                        .as_ref()
                        .map_or_else(String::new, |p| format!(", kept in {}", p.display()))
                ),
                Some(b) => format!(
                    "none feasible; the closest at step {} (relative violation {}{})",
                    b.step,
                    sig(b.violation),
                    match b.unmeasured {
                        0 => String::new(),
                        n => format!("; {n} constraints with no validation row in their region"),
                    }
                ),
                None => "none made".into(),
            };
            writeln!(f, "validation  {} scorings; {best}", v.scorings)?;
            if v.stopped_early {
                writeln!(
                    f,
                    "            stopped early: no better scoring within the patience"
                )?;
            }
        }
        Ok(())
    }
}
