//! What a controller returns: a batch of decisions on tensors ([`Decision`]), one on the
//! host ([`HostDecision`]), one receding-horizon decision ([`HorizonDecision`]), and the
//! [`Policy`] that makes the last from a state.

use super::problem::HostHorizonProblem;
use super::status::Status;
use crate::error::Result;
use candle_core::Tensor;

/// The solution of a batch of decisions.
/// [`ActionSolver::solve`](super::ActionSolver::solve) returns one; its example reads
/// the actions and each row's status.
#[derive(Clone, Debug)]
pub struct Decision {
    /// Actions `(B, d)`, within the bounds.
    pub action: Tensor,
    /// Multipliers `(B, m)`, `≥ 0`: pass them back as the next warm start.
    pub lambda: Tensor,
    /// Iterations taken.
    pub iterations: usize,
    /// Cost per row at the returned action.
    pub cost: Vec<f64>,
    /// Constraint values per row at the returned action, row-major `(B, m)`.
    pub constraints: Vec<f64>,
    /// Per row, whether it is solved: the KKT residual at the returned action and
    /// multipliers and what ended it; a violated constraint no action changes is listed
    /// and its multiplier returned as 0.
    pub status: Vec<Status>,
}

/// The solution of one host decision.
///
/// ```
/// use suffice::control::{ActionSolver, ActionStep, ControlConfig, HostActionProblem};
/// /// `min (a − 1)²  s.t.  a − 0.5 ≤ 0`, its Lagrangian's gradient written by hand.
/// struct Reach;
/// impl HostActionProblem for Reach {
///     fn num_constraints(&self) -> usize { 1 }
///     fn evaluate(&mut self, a: &[f64], lambda: &[f64], grad: &mut [f64])
///         -> suffice::Result<(f64, Vec<f64>)> {
///         grad[0] = 2.0 * (a[0] - 1.0) + lambda[0];
///         Ok(((a[0] - 1.0).powi(2), vec![a[0] - 0.5]))
///     }
/// }
/// let solver = ActionSolver::new(ControlConfig {
///     step: ActionStep::Gradient { lr: 0.1 },
///     dual_lr: 1.0,
///     iterations: 2000,
///     stop_when_solved: true,
///     lower: vec![-2.0],
///     upper: vec![2.0],
///     ..ControlConfig::default()
/// })?;
/// let d = solver.solve_host(&mut Reach, &[0.0], None)?;
/// assert!(d.status.converged(), "{:?}", d.status);
/// assert!((d.action[0] - 0.5).abs() < 1e-5 && (d.lambda[0] - 1.0).abs() < 1e-4);
/// // Warm-started from its own multipliers, the next decision is solved at once.
/// let again = solver.solve_host(&mut Reach, &d.action, Some(&d.lambda))?;
/// assert!(again.iterations <= 2, "{}", again.iterations);
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct HostDecision {
    /// The action, within the bounds.
    pub action: Vec<f64>,
    /// The multipliers, for a warm start.
    pub lambda: Vec<f64>,
    /// Iterations taken.
    pub iterations: usize,
    /// Cost at the action.
    pub cost: f64,
    /// Constraint values at the action.
    pub constraints: Vec<f64>,
    /// Whether it is solved: the KKT residual at `(action, lambda)` and what ended it.
    pub status: Status,
}

/// One receding-horizon decision.
/// [`Policy::decide`] returns one; the examples on
/// [`HorizonPolicy`](super::HorizonPolicy) and [`Tracking`](super::Tracking) read its
/// plan, status and [`max_violation`](Self::max_violation).
#[derive(Clone, Debug, PartialEq)]
pub struct HorizonDecision {
    /// The action to apply now, `a_0`.
    pub action: Vec<f64>,
    /// The whole plan, `T × d` row-major.
    pub plan: Vec<f64>,
    /// Multipliers: `T × m_s` stage ones row-major, then the `m_f` final ones.
    pub lambda: Vec<f64>,
    /// Iterations taken.
    pub iterations: usize,
    /// `c_f + Σ c_s` of the plan.
    pub cost: f64,
    /// Constraint values of the plan, laid out as `lambda`.
    pub constraints: Vec<f64>,
    /// Whether the plan is solved: the KKT residual at `(plan, lambda)` and what ended
    /// the iterations. A stage constraint that no action can change (one on the given
    /// state at `t = 0`, say) is listed in `status.unreachable` and its multiplier is 0,
    /// so it does not grow from one warm start to the next.
    pub status: Status,
}

impl HorizonDecision {
    /// The largest constraint value (`≤ 0` when the plan meets them all; `-∞` if none).
    pub fn max_violation(&self) -> f64 {
        self.constraints
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max)
    }
}

/// A receding-horizon controller: one decision per state, each started from the last
/// one's plan moved a step on, until [`reset`](Self::reset). Algorithm 2's
/// [`HorizonPolicy`](super::HorizonPolicy) and the second-order
/// [`SqpPolicy`](super::SqpPolicy) both are one, over the same
/// [`HostHorizonProblem`] (an example is on that trait).
pub trait Policy {
    /// The horizon `T`.
    fn horizon(&self) -> usize;
    /// Forgets the warm start (a new episode).
    fn reset(&mut self);
    /// One decision from `state`; `guess` (`T × d`) replaces the warm start's plan (the
    /// first decision otherwise starts at the middle of the bounds, or 0).
    fn decide(
        &mut self,
        problem: &mut dyn HostHorizonProblem,
        state: &[f64],
        guess: Option<&[f64]>,
    ) -> Result<HorizonDecision>;
}
