//! The final report of a run.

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
    /// Final multiplier `λ`.
    pub lambda: f64,
    /// `value ≤ ε`.
    pub satisfied: bool,
    /// How much the resilient rule relaxed ε (`None` for other rules).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub relaxation: Option<f64>,
}

/// A constraint that stayed violated while its multiplier kept growing: the tolerance
/// asked for is probably more than the model and data can give.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Infeasible {
    /// The constraint.
    pub name: String,
    /// The tolerance asked for.
    pub epsilon: f64,
    /// The smallest batch estimate seen during the run.
    pub best: f64,
    /// The value on all the data at the end.
    pub value: f64,
    /// `λ` halfway through and at the end.
    pub lambda: (f64, f64),
    /// What to do about it.
    pub suggestion: String,
}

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
}

/// The result of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Report {
    /// Steps taken.
    pub steps: u64,
    /// Why it stopped.
    pub stop: StopReason,
    /// `E[l · I_K0]` on all the data.
    pub objective: f64,
    /// `L(θ, λ)` on all the data, at the final `θ` and `λ`.
    pub lagrangian: f64,
    /// Estimated duality gap: objective minus Lagrangian, `−Σ λ_i g_i`. Near zero at a
    /// solution (complementary slackness); negative while a constraint is violated.
    pub duality_gap: f64,
    /// Per constraint.
    pub constraints: Vec<ConstraintReport>,
    /// Constraints diagnosed as infeasible.
    #[serde(default)]
    pub infeasible: Vec<Infeasible>,
    /// Pointwise constraints.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pointwise: Vec<PointwiseReport>,
}

impl Report {
    /// Whether every constraint is met on all the data.
    pub fn feasible(&self) -> bool {
        self.constraints.iter().all(|c| c.satisfied)
    }

    /// Builds the report from whole-data estimates.
    pub fn new(
        steps: u64,
        stop: StopReason,
        objective: f64,
        values: &[f64],
        names: &[String],
        tolerances: &[f64],
        lambda: &[f64],
    ) -> Self {
        let constraints: Vec<ConstraintReport> = names
            .iter()
            .zip(values)
            .zip(tolerances.iter().zip(lambda))
            .map(|((name, &value), (&epsilon, &lambda))| ConstraintReport {
                name: name.clone(),
                value,
                epsilon,
                lambda,
                satisfied: value <= epsilon,
                relaxation: None,
            })
            .collect();
        let penalty: f64 = constraints
            .iter()
            .map(|c| c.lambda * (c.value - c.epsilon))
            .sum();
        Report {
            steps,
            stop,
            objective,
            lagrangian: objective + penalty,
            duality_gap: -penalty,
            constraints,
            infeasible: Vec::new(),
            pointwise: Vec::new(),
        }
    }

    /// Flags each constraint unmet at the end whose `λ` grew over the second half of the
    /// run; `best` is the smallest batch value seen, `lambda_mid` the multipliers halfway.
    pub fn diagnose(&mut self, best: &[f64], lambda_mid: &[f64]) {
        self.infeasible = self
            .constraints
            .iter()
            .zip(best.iter().zip(lambda_mid))
            .filter(|(c, (_, mid))| !c.satisfied && c.lambda > **mid)
            .map(|(c, (&best, &mid))| {
                let looser = best.max(c.value);
                Infeasible {
                    name: c.name.clone(),
                    epsilon: c.epsilon,
                    best,
                    value: c.value,
                    lambda: (mid, c.lambda),
                    suggestion: format!(
                        "`{}` stayed above ε = {} (best batch value {:.4e}, final {:.4e}) while λ grew from {:.4e} to {:.4e}; \
                         loosen ε to at least {:.4e}, let the resilient dual rule (`kind = \"resilient\"`) find \
                         the relaxation, or train longer if λ was still settling",
                        c.name, c.epsilon, best, c.value, mid, c.lambda, looser
                    ),
                }
            })
            .collect();
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "steps {} ({:?})", self.steps, self.stop)?;
        writeln!(f, "objective   {:.6}", self.objective)?;
        writeln!(f, "lagrangian  {:.6}", self.lagrangian)?;
        writeln!(f, "duality gap {:.3e}", self.duality_gap)?;
        for c in &self.constraints {
            writeln!(
                f,
                "constraint {:<16} {:.6} {} ε = {}  λ = {:.4}",
                c.name,
                c.value,
                if c.satisfied { "≤" } else { ">" },
                c.epsilon,
                c.lambda
            )?;
            if let Some(u) = c.relaxation {
                writeln!(f, "  relaxed by u = {u:.6} (ε + u = {:.6})", c.epsilon + u)?;
            }
        }
        for p in &self.pointwise {
            writeln!(
                f,
                "pointwise  {:<16} max {:.6} (ε = {}), {} of {} samples above ε, {} active multipliers (max {:.4})",
                p.name, p.max, p.epsilon, p.violated, p.in_region, p.active, p.max_multiplier
            )?;
        }
        for d in &self.infeasible {
            writeln!(f, "infeasible: {}", d.suggestion)?;
        }
        Ok(())
    }
}
