//! The common horizon problem declared by its parts instead of written as a trait: bring
//! the state to a reference through a network, with quadratic costs and box and linear
//! state constraints, for [`SqpPolicy`](super::SqpPolicy).
//!
//! `c_s(s, a) = Σ_i q_i (s_i − r_i)² + Σ_j ρ_j a_j²`, `c_f(s) = Σ_i q_f,i (s_i − r_i)²`,
//! on every step `l ≤ s ≤ u` and `G s ≤ h` (bounds may be infinite: no constraint), and
//! at the end `l_f ≤ s_T ≤ u_f`. The constraints are linear in the state, so their
//! curvature is zero; the network's comes from [`JetDynamics`].

use super::dynamics::JetDynamics;
use super::problem::{Expansion, HostHorizonProblem};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// The costs and constraints of a [`Tracking`] problem; every field is per state (or
/// action) component, and empty bounds mean none.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingCost {
    /// The state to reach, `r`.
    pub reference: Vec<f64>,
    /// `q ≥ 0`, the stage weights of the state's error.
    pub state_weight: Vec<f64>,
    /// `ρ ≥ 0`, the stage weights of the action.
    pub action_weight: Vec<f64>,
    /// `q_f ≥ 0`, the final state's weights.
    pub final_weight: Vec<f64>,
    /// `l` on every step's state (`-inf`: none).
    #[serde(default)]
    pub state_lower: Vec<f64>,
    /// `u` on every step's state (`inf`: none).
    #[serde(default)]
    pub state_upper: Vec<f64>,
    /// Rows of `G` (each as wide as the state) for `G s ≤ h` on every step.
    #[serde(default)]
    pub linear: Vec<Vec<f64>>,
    /// `h`, one per row of `linear`.
    #[serde(default)]
    pub linear_bound: Vec<f64>,
    /// `l_f` on the final state.
    #[serde(default)]
    pub final_lower: Vec<f64>,
    /// `u_f` on the final state.
    #[serde(default)]
    pub final_upper: Vec<f64>,
}

/// One linear constraint `a · s ≤ b`.
#[derive(Clone, Debug, PartialEq)]
struct Row {
    a: Vec<f64>,
    b: f64,
}

/// The box `l ≤ s ≤ u` as rows: `s_i − u_i ≤ 0` and `l_i − s_i ≤ 0` for each finite bound.
fn box_rows(n: usize, lower: &[f64], upper: &[f64], field: &str) -> Result<Vec<Row>> {
    let (lower, upper) = match (lower.len(), upper.len()) {
        (0, 0) => return Ok(Vec::new()),
        (l, u) if l == n && u == n => (lower, upper),
        (l, u) => {
            return Err(Error::invalid(
                format!("{field}_lower"),
                format!(
                    "{field}_lower and {field}_upper need {n} values each (or none), got {l} and {u}"
                ),
            ));
        }
    };
    let mut rows = Vec::new();
    for (i, (&l, &u)) in lower.iter().zip(upper).enumerate() {
        if l.is_nan() || u.is_nan() || l > u || l == f64::INFINITY || u == f64::NEG_INFINITY {
            return Err(Error::invalid(
                format!("{field}_lower[{i}]"),
                format!("need lower ≤ upper with each finite or ∓inf, got {l}, {u}"),
            ));
        }
        let unit = |sign: f64| {
            let mut a = vec![0.0; n];
            a[i] = sign;
            a
        };
        if u.is_finite() {
            rows.push(Row { a: unit(1.0), b: u });
        }
        if l.is_finite() {
            rows.push(Row {
                a: unit(-1.0),
                b: -l,
            });
        }
    }
    Ok(rows)
}

fn weights(name: &str, w: &[f64], n: usize) -> Result<()> {
    if w.len() != n {
        return Err(Error::invalid(
            name,
            format!("needs {n} values, got {}", w.len()),
        ));
    }
    match w.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
        Some(i) => Err(Error::invalid(
            format!("{name}[{i}]"),
            format!("must be finite and ≥ 0, got {}", w[i]),
        )),
        None => Ok(()),
    }
}

/// [`TrackingCost`] through a network: a [`HostHorizonProblem`] for either policy.
///
/// ```
/// use suffice::control::{JetDynamics, Policy, SqpConfig, SqpPolicy, Tracking, TrackingCost};
/// use suffice::model::{Activation, HostLayer, HostMlp, JetMlp};
/// // s' = s + 0.1 a through a one-layer "network" (linear, no hidden layer).
/// let layer = HostLayer { weight: vec![1.0f32, 0.1], bias: vec![0.0], n_in: 2, n_out: 1 };
/// let net = HostMlp::from_weights(&[layer], &[], Activation::Tanh)?;
/// let cost = TrackingCost {
///     reference: vec![1.0],
///     state_weight: vec![1.0],
///     action_weight: vec![0.01],
///     final_weight: vec![10.0],
///     state_upper: vec![0.5],
///     state_lower: vec![f64::NEG_INFINITY],
///     ..TrackingCost::default()
/// };
/// let mut problem = Tracking::new(cost, JetDynamics::next_state(JetMlp::from_host(&net)), 1)?;
/// let config = SqpConfig { lower: vec![-2.0], upper: vec![2.0], ..SqpConfig::default() };
/// let mut policy = SqpPolicy::new(config, 10)?;
/// let d = policy.decide(&mut problem, &[0.0], None)?;
/// assert!(d.status.converged(), "{:?}", d.status);
/// assert!(d.max_violation() <= 1e-6); // the state stays below 0.5 on its way to 1
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct Tracking {
    cost: TrackingCost,
    dynamics: JetDynamics,
    stage: Vec<Row>,
    terminal: Vec<Row>,
    d: usize,
}

impl Tracking {
    /// The problem of `cost` through `dynamics`, for actions of `action_dim` components;
    /// every length, weight and bound is checked, the field named.
    pub fn new(cost: TrackingCost, dynamics: JetDynamics, action_dim: usize) -> Result<Self> {
        let n = cost.reference.len();
        if n == 0 || action_dim == 0 {
            return Err(Error::invalid(
                "reference",
                "needs a state of at least one component, and actions of one",
            ));
        }
        if let Some(i) = cost.reference.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("reference[{i}]"), "must be finite"));
        }
        weights("state_weight", &cost.state_weight, n)?;
        weights("final_weight", &cost.final_weight, n)?;
        weights("action_weight", &cost.action_weight, action_dim)?;
        let mut stage = box_rows(n, &cost.state_lower, &cost.state_upper, "state")?;
        if cost.linear.len() != cost.linear_bound.len() {
            return Err(Error::invalid(
                "linear_bound",
                format!(
                    "one bound per row of `linear`: {} rows, {} bounds",
                    cost.linear.len(),
                    cost.linear_bound.len()
                ),
            ));
        }
        for (k, (a, &b)) in cost.linear.iter().zip(&cost.linear_bound).enumerate() {
            if a.len() != n || a.iter().chain([&b]).any(|v| !v.is_finite()) {
                return Err(Error::invalid(
                    format!("linear[{k}]"),
                    format!("needs {n} finite values and a finite bound"),
                ));
            }
            stage.push(Row { a: a.clone(), b });
        }
        let terminal = box_rows(n, &cost.final_lower, &cost.final_upper, "final")?;
        Ok(Tracking {
            cost,
            dynamics,
            stage,
            terminal,
            d: action_dim,
        })
    }

    /// The costs and constraints.
    pub fn cost(&self) -> &TrackingCost {
        &self.cost
    }
}

/// `Σ w_i (s_i − r_i)²` with its gradient and diagonal Hessian into `e` (its first
/// `s.len()` entries), and `rows` as constraints.
fn expand(s: &[f64], r: &[f64], w: &[f64], rows: &[Row], width: usize, e: &mut Expansion) {
    for i in 0..s.len() {
        let err = s[i] - r[i];
        e.cost += w[i] * err * err;
        e.gradient[i] += 2.0 * w[i] * err;
        e.hessian[i * width + i] += 2.0 * w[i];
    }
    for (k, row) in rows.iter().enumerate() {
        e.constraints[k] = row.a.iter().zip(s).map(|(a, x)| a * x).sum::<f64>() - row.b;
        e.jacobian[k * width..k * width + s.len()].copy_from_slice(&row.a);
    }
}

impl HostHorizonProblem for Tracking {
    fn state_dim(&self) -> usize {
        self.cost.reference.len()
    }
    fn stage_constraints(&self) -> usize {
        self.stage.len()
    }
    fn final_constraints(&self) -> usize {
        self.terminal.len()
    }
    fn linearize(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        self.dynamics.linearize(t, state, action, next, jac)
    }
    fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        self.dynamics.curvature(t, p, hess)
    }
    fn stage(
        &mut self,
        _: usize,
        state: &[f64],
        action: &[f64],
        _: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        let (n, width) = (state.len(), state.len() + self.d);
        let c = &self.cost;
        expand(state, &c.reference, &c.state_weight, &self.stage, width, e);
        for (j, (&a, &rho)) in action.iter().zip(&c.action_weight).enumerate() {
            e.cost += rho * a * a;
            e.gradient[n + j] += 2.0 * rho * a;
            e.hessian[(n + j) * width + n + j] += 2.0 * rho;
        }
        Ok(())
    }
    fn terminal(&mut self, state: &[f64], _: &[f64], e: &mut Expansion) -> Result<()> {
        let c = &self.cost;
        expand(
            state,
            &c.reference,
            &c.final_weight,
            &self.terminal,
            state.len(),
            e,
        );
        Ok(())
    }
}
