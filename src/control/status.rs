//! Whether a decision is solved: its KKT residual and what ended its iterations.
//!
//! For `min c(a)  s.t.  g(a) ≤ 0,  l ≤ a ≤ u` with multipliers `λ ≥ 0`, the residual at
//! `(a, λ)` has four parts, each a max-norm: stationarity `‖a − Π(a − ∇_a L(a, λ))‖`
//! (the projected gradient, zero at a KKT point on the bounds too), primal feasibility
//! `max(0, g)`, dual feasibility `max(0, −λ)`, and complementarity `|λ_k g_k|`.

use serde::{Deserialize, Serialize};

/// The KKT residual of a decision, part by part.
///
/// ```
/// use suffice::control::Kkt;
/// // min (a − 1)² s.t. a − 0.5 ≤ 0 at a = 0.5, λ = 1: ∇_a L = 2(a − 1) + λ = 0.
/// let k = Kkt::at(&[0.5], (&[-2.0], &[2.0]), &[0.0], &[0.0], &[1.0]);
/// assert_eq!(k.max(), 0.0);
/// // At a = 0.6 the constraint is violated by 0.1, and λ g is 0.1 too.
/// let k = Kkt::at(&[0.6], (&[-2.0], &[2.0]), &[0.2], &[0.1], &[1.0]);
/// assert!((k.primal - 0.1).abs() < 1e-12 && (k.complementarity - 0.1).abs() < 1e-12);
/// // A NaN anywhere is never read as solved.
/// assert!(Kkt { stationarity: f64::NAN, ..Kkt::default() }.max().is_nan());
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Kkt {
    /// `‖a − Π(a − ∇_a L)‖_∞`.
    pub stationarity: f64,
    /// `max_k max(0, g_k)`.
    pub primal: f64,
    /// `max_k max(0, −λ_k)`.
    pub dual: f64,
    /// `max_k |λ_k g_k|`.
    pub complementarity: f64,
}

impl Kkt {
    /// The largest part (NaN if any part is: a NaN is never "solved").
    pub fn max(&self) -> f64 {
        let parts = [
            self.stationarity,
            self.primal,
            self.dual,
            self.complementarity,
        ];
        if parts.iter().any(|p| p.is_nan()) {
            return f64::NAN;
        }
        parts.into_iter().fold(0.0, f64::max)
    }

    /// The residual at `action` within `[lower, upper]`, with `grad` = `∇_a L(a, λ)`,
    /// constraint values `g` and multipliers `lambda`.
    pub fn at(
        action: &[f64],
        (lower, upper): (&[f64], &[f64]),
        grad: &[f64],
        g: &[f64],
        lambda: &[f64],
    ) -> Kkt {
        let stationarity = action
            .iter()
            .zip(grad)
            .zip(lower.iter().zip(upper))
            .map(|((a, d), (l, u))| (a - (a - d).clamp(*l, *u)).abs())
            .fold(0.0, nan_max);
        let primal = g.iter().map(|v| v.max(0.0)).fold(0.0, nan_max);
        let dual = lambda.iter().map(|l| (-l).max(0.0)).fold(0.0, nan_max);
        let complementarity = g
            .iter()
            .zip(lambda)
            .map(|(v, l)| (v * l).abs())
            .fold(0.0, nan_max);
        Kkt {
            stationarity,
            primal,
            dual,
            complementarity,
        }
    }
}

/// `f64::max` that keeps a NaN (`f64::max` drops it, and a NaN residual would read 0).
fn nan_max(a: f64, b: f64) -> f64 {
    if a.is_nan() || b.is_nan() {
        f64::NAN
    } else {
        a.max(b)
    }
}

/// What ended a decision's iterations.
///
/// ```
/// use suffice::control::Outcome;
/// // As a decision's JSON status (and Python's) spells it.
/// assert_eq!(serde_json::to_string(&Outcome::IterationCap).unwrap(), "\"iteration_cap\"");
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// The KKT residual is within `ControlConfig::kkt_tol`.
    Converged,
    /// The iteration limit came first.
    IterationCap,
    /// The plan stopped moving (`tol`) before the KKT tolerance was reached.
    Stalled,
    /// The last iterates alternate between two plans: the steps are too large to settle.
    Oscillating,
    /// A constraint is violated that no action changes (one on the given state, say):
    /// see [`Status::unreachable`]; or, from [`SqpPolicy`](super::SqpPolicy), the
    /// linearised constraints could not be met at any penalty and the plan is one of
    /// least violation (its multipliers are then the penalty, not a KKT point's).
    Infeasible,
}

/// A decision's status: how it ended and how far from a KKT point it is.
///
/// ```
/// use suffice::control::{Kkt, Outcome, Status};
/// let s = Status { outcome: Outcome::Stalled, kkt: Kkt::default(), iterations: 40, unreachable: vec![] };
/// assert!(!s.converged()); // only `Converged` is solved, whatever the residual reads
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Status {
    /// What ended the iterations.
    pub outcome: Outcome,
    /// The residual at the returned action and multipliers.
    pub kkt: Kkt,
    /// Iterations taken.
    pub iterations: usize,
    /// Violated constraints whose gradient in the actions is zero: no action can meet
    /// them. Their multipliers are returned as 0 (left to grow, they would only carry
    /// into the next warm start).
    pub unreachable: Vec<usize>,
}

impl Status {
    /// Whether the decision is solved to the KKT tolerance.
    pub fn converged(&self) -> bool {
        self.outcome == Outcome::Converged
    }
}

/// How many past iterates a cycle is looked for in: periods up to this long are found.
pub(super) const CYCLE_MEMORY: usize = 16;

/// Watches the last iterates `(plan, λ)` for a cycle: an iteration that comes back to
/// where it was a few iterations ago while its steps stay large.
#[derive(Default)]
pub(super) struct Cycle {
    past: std::collections::VecDeque<Vec<f64>>,
}

impl Cycle {
    /// Records the plan and multipliers an iteration starts from.
    pub(super) fn push(&mut self, plan: &[f64], lambda: &[f64]) {
        if self.past.len() == CYCLE_MEMORY {
            self.past.pop_front();
        }
        self.past
            .push_back(plan.iter().chain(lambda).copied().collect());
    }

    /// Whether `(plan, lambda)` is back where the iteration was two or more iterations
    /// ago while the last step moved it far: a cycle, not convergence.
    pub(super) fn oscillating(&self, plan: &[f64], lambda: &[f64]) -> bool {
        let now: Vec<f64> = plan.iter().chain(lambda).copied().collect();
        let dist = |x: &[f64]| {
            x.iter()
                .zip(&now)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max)
        };
        let Some(last) = self.past.back() else {
            return false;
        };
        let step = dist(last);
        step > 1e-6
            && self
                .past
                .iter()
                .rev()
                .skip(1)
                .any(|earlier| dist(earlier) < 1e-3 * step)
    }
}

/// The outcome from the residual and how the loop ended.
pub(super) fn outcome(
    kkt: &Kkt,
    tol: f64,
    hit_cap: bool,
    cycling: bool,
    unreachable: bool,
) -> Outcome {
    if kkt.max() <= tol {
        Outcome::Converged
    } else if unreachable {
        Outcome::Infeasible
    } else if cycling {
        Outcome::Oscillating
    } else if hit_cap {
        Outcome::IterationCap
    } else {
        Outcome::Stalled
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cycle_is_told_from_convergence() {
        let mut c = Cycle::default();
        c.push(&[0.0, 1.0], &[0.0]);
        c.push(&[1.0, 0.0], &[0.0]);
        assert!(c.oscillating(&[0.0, 1.0], &[0.0]));
        // Period 3, in the multipliers only.
        let mut three = Cycle::default();
        for l in [0.0, 5.0, 10.0] {
            three.push(&[1.0], &[l]);
        }
        assert!(three.oscillating(&[1.0], &[0.0]));
        let mut settling = Cycle::default();
        settling.push(&[0.0, 1.0], &[1.0]);
        settling.push(&[0.5, 0.5], &[1.0]);
        assert!(!settling.oscillating(&[0.5, 0.5], &[1.0]));
        assert!(!settling.oscillating(&[0.75, 0.25], &[1.0]));
    }

    #[test]
    fn a_nan_residual_is_never_within_tolerance() {
        let k = Kkt {
            stationarity: f64::NAN,
            ..Kkt::default()
        };
        assert!(k.max().is_nan());
        assert_ne!(outcome(&k, 1e-6, false, false, false), Outcome::Converged);
    }
}
