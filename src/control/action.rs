//! Algorithm 2 over a batch of independent decisions on tensors: the settings
//! ([`ControlConfig`]) and [`ActionSolver`], whose host path is in `host.rs`.

use super::adam;
use super::decision::Decision;
use super::problem::ActionProblem;
use super::status::{self, Status};
use crate::error::{Error, Result};
use candle_core::{Tensor, Var};
use serde::{Deserialize, Serialize};

/// How the action moves.
///
/// ```
/// use suffice::control::ActionStep;
/// // As a spec or a JSON file writes it.
/// let step: ActionStep = serde_json::from_str(r#"{ "kind": "adam", "lr": 0.05 }"#).unwrap();
/// assert_eq!(step, ActionStep::Adam { lr: 0.05 });
/// ```
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ActionStep {
    /// `a ← a − lr ∇_a L`, as Algorithm 2 writes it.
    Gradient {
        /// Step size.
        lr: f64,
    },
    /// Adam on `a` (scale-free across action components), its rate decayed linearly to a
    /// tenth over the iterations so that the iterate settles.
    Adam {
        /// Initial step size.
        lr: f64,
    },
}

/// Settings of the controller's solver.
///
/// ```
/// use suffice::control::{ActionSolver, ActionStep, ControlConfig};
/// let config = ControlConfig {
///     step: ActionStep::Adam { lr: 0.05 },
///     lower: vec![-1.0, -1.0],
///     upper: vec![1.0, 1.0],
///     ..ControlConfig::default()
/// };
/// assert!(ActionSolver::new(config.clone()).is_ok());
/// // Bounds that cross are refused by name.
/// let crossed = ControlConfig { lower: vec![2.0, -1.0], ..config };
/// assert!(ActionSolver::new(crossed).unwrap_err().to_string().contains("lower"));
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControlConfig {
    /// The primal step.
    pub step: ActionStep,
    /// Dual step size.
    pub dual_lr: f64,
    /// Iteration limit.
    pub iterations: usize,
    /// Stop early when no action component moves more than this in an iteration.
    pub tol: f64,
    /// The KKT residual a decision must reach to be reported converged
    /// ([`Status`]); it does not stop the iterations.
    #[serde(default = "default_kkt_tol")]
    pub kkt_tol: f64,
    /// Stop as soon as the KKT residual at the current plan and multipliers is within
    /// `kkt_tol` (every row, on the tensor path), returning that pair: a solved decision
    /// takes only the iterations it needs. Off by default (Algorithm 2 as the paper runs
    /// it).
    #[serde(default)]
    pub stop_when_solved: bool,
    /// Lower bounds per action component (may be `-inf`).
    pub lower: Vec<f64>,
    /// Upper bounds per action component (may be `inf`).
    pub upper: Vec<f64>,
}

fn default_kkt_tol() -> f64 {
    1e-6
}

impl Default for ControlConfig {
    /// Adam at 0.05 decaying to a tenth, dual step 0.5, 100 iterations, no early stop,
    /// KKT tolerance 1e-6, and no bounds: set `lower` and `upper`, one per action
    /// component (infinite bounds are allowed).
    fn default() -> Self {
        ControlConfig {
            step: ActionStep::Adam { lr: 0.05 },
            dual_lr: 0.5,
            iterations: 100,
            tol: 0.0,
            kkt_tol: default_kkt_tol(),
            stop_when_solved: false,
            lower: Vec::new(),
            upper: Vec::new(),
        }
    }
}

impl ControlConfig {
    /// Checks the settings.
    pub fn check(&self) -> Result<()> {
        let lr = match self.step {
            ActionStep::Gradient { lr } | ActionStep::Adam { lr } => lr,
        };
        if !(lr.is_finite() && lr > 0.0) {
            return Err(Error::invalid(
                "control.step.lr",
                format!("must be finite and > 0, got {lr}"),
            ));
        }
        if !(self.dual_lr.is_finite() && self.dual_lr >= 0.0) {
            return Err(Error::invalid(
                "control.dual_lr",
                format!("must be finite and ≥ 0, got {}", self.dual_lr),
            ));
        }
        if self.iterations == 0 {
            return Err(Error::invalid("control.iterations", "must be at least 1"));
        }
        if !(self.kkt_tol.is_finite() && self.kkt_tol >= 0.0) {
            return Err(Error::invalid(
                "control.kkt_tol",
                format!("must be finite and ≥ 0, got {}", self.kkt_tol),
            ));
        }
        if self.lower.len() != self.upper.len() {
            return Err(Error::invalid(
                "control.upper",
                "needs as many bounds as control.lower",
            ));
        }
        for (j, (l, u)) in self.lower.iter().zip(&self.upper).enumerate() {
            if l.is_nan() || u.is_nan() || l > u {
                return Err(Error::invalid(
                    format!("control.lower[{j}]"),
                    format!("need lower ≤ upper, got {l}, {u}"),
                ));
            }
        }
        Ok(())
    }
}

/// The primal–dual solver over actions (Algorithm 2).
///
/// ```
/// use candle_core::{Device, Tensor};
/// use suffice::control::{ActionProblem, ActionSolver, ActionStep, ControlConfig};
/// /// `min (a − 1)²  s.t.  a − 0.5 ≤ 0`, one row per decision.
/// struct Reach;
/// impl ActionProblem for Reach {
///     fn num_constraints(&self) -> usize { 1 }
///     fn evaluate(&self, a: &Tensor) -> suffice::Result<(Tensor, Tensor)> {
///         Ok(((a - 1.0)?.sqr()?.sum(1)?, (a - 0.5)?))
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
/// let start = Tensor::zeros((3, 1), candle_core::DType::F64, &Device::Cpu)?;
/// let d = solver.solve(&Reach, &start, None)?;
/// for (row, status) in d.action.to_vec2::<f64>()?.iter().zip(&d.status) {
///     assert!(status.converged(), "{status:?}");
///     assert!((row[0] - 0.5).abs() < 1e-5); // on the constraint, λ = 1
/// }
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct ActionSolver {
    config: ControlConfig,
}

impl ActionSolver {
    /// A solver with checked settings.
    pub fn new(config: ControlConfig) -> Result<Self> {
        config.check()?;
        Ok(ActionSolver { config })
    }

    /// The settings.
    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// Clamps every row of `action` into the bounds.
    pub fn project(&self, action: &Tensor) -> Result<Tensor> {
        let d = action.dim(1)?;
        if d != self.config.lower.len() {
            return Err(Error::Shape {
                context: "action bounds".into(),
                reason: format!(
                    "{} bounds for actions of width {d}",
                    self.config.lower.len()
                ),
            });
        }
        let row = |v: &[f64]| -> Result<Tensor> {
            let v: Vec<f64> = v.iter().map(|b| b.clamp(-1e30, 1e30)).collect();
            crate::transfer::from_host(&v, (1, d), action)
        };
        Ok(action
            .broadcast_maximum(&row(&self.config.lower)?)?
            .broadcast_minimum(&row(&self.config.upper)?)?)
    }

    /// Solves every row from `initial` actions and, for a warm start, `lambda` (else zero).
    pub fn solve(
        &self,
        problem: &dyn ActionProblem,
        initial: &Tensor,
        lambda: Option<&Tensor>,
    ) -> Result<Decision> {
        let (b, _) = initial.dims2()?;
        let m = problem.num_constraints();
        let dev = initial.device();
        let mut lam = match lambda {
            Some(l) if l.dims() == [b, m] => l.relu()?,
            Some(l) => {
                return Err(Error::Shape {
                    context: "warm-start multipliers".into(),
                    reason: format!("expected ({b}, {m}), got {:?}", l.dims()),
                });
            }
            None => Tensor::zeros((b, m), initial.dtype(), dev)?,
        };
        let a = Var::from_tensor(&self.project(initial)?)?;
        let mut moments: Option<(Tensor, Tensor)> = None;
        let iters = self.config.iterations;
        let mut taken = 0;
        let mut stopped = false;
        let mut cycle = Vec::with_capacity(status::CYCLE_MEMORY);
        for it in 0..iters {
            taken = it + 1;
            // Only the window a cycle is looked for in: no transfer on the other iterations.
            if it + status::CYCLE_MEMORY >= iters {
                let at = (
                    crate::transfer::to_host(a.as_tensor())?,
                    crate::transfer::to_host(&lam)?,
                );
                cycle.push(at);
            }
            let (cost, g) = problem.evaluate(a.as_tensor())?;
            let lagrangian = (cost.sum_all()? + g.mul(&lam)?.sum_all()?)?;
            let grads = lagrangian.backward()?;
            let grad = grads.get(a.as_tensor()).ok_or_else(|| {
                Error::invalid("action", "the cost does not depend on the action")
            })?;
            if self.config.stop_when_solved
                && self.all_solved((a.as_tensor(), grad), &g, &lam, m)?
            {
                taken = it;
                stopped = true;
                break;
            }
            let step = match self.config.step {
                ActionStep::Gradient { lr } => (grad * lr)?,
                ActionStep::Adam { lr } => adam::step_tensor(&mut moments, grad, (lr, it, iters))?,
            };
            // Dual ascent on the slacks at the current action (Algorithm 2's order).
            lam = (lam + (g.detach() * self.config.dual_lr)?)?.relu()?;
            let next = self.project(&a.as_tensor().sub(&step)?)?;
            let moved = crate::transfer::scalar(&next.sub(a.as_tensor())?.abs()?.max_all()?)?;
            if !moved.is_finite() {
                return Err(Error::NonFinite {
                    step: taken as u64,
                    quantity: "action".into(),
                });
            }
            a.set(&next)?;
            if moved < self.config.tol {
                stopped = true;
                break;
            }
        }
        let (cost, g) = problem.evaluate(a.as_tensor())?;
        let lagrangian = (cost.sum_all()? + g.mul(&lam)?.sum_all()?)?;
        let grads = lagrangian.backward()?;
        let grad = grads
            .get(a.as_tensor())
            .ok_or_else(|| Error::invalid("action", "the cost does not depend on the action"))?;
        let f64s = crate::transfer::to_host;
        let (constraints, mut lambda) = (f64s(&g)?, f64s(&lam)?);
        let unreachable = self.unreachable(&a, &g, &constraints, m)?;
        if unreachable.iter().any(|u| !u.is_empty()) {
            for (r, ks) in unreachable.iter().enumerate() {
                for &k in ks {
                    lambda[r * m + k] = 0.0;
                }
            }
            lam = crate::transfer::from_host(&lambda, (b, m), &lam)?;
        }
        let (plan, grad) = (f64s(a.as_tensor())?, f64s(grad)?);
        let status = self.statuses(
            (&plan, &grad, &constraints, &lambda),
            m,
            &cycle,
            unreachable,
            (taken, stopped),
        );
        Ok(Decision {
            action: a.as_tensor().detach(),
            lambda: lam,
            iterations: taken,
            cost: f64s(&cost)?,
            constraints,
            status,
        })
    }

    /// Each row's status from the host copies of the final plan, gradient, constraints
    /// and multipliers (row-major), and the `(plan, λ)` each of the last iterations
    /// started from.
    fn statuses(
        &self,
        (plan, grad, g, lambda): (&[f64], &[f64], &[f64], &[f64]),
        m: usize,
        last: &[(Vec<f64>, Vec<f64>)],
        unreachable: Vec<Vec<usize>>,
        (taken, stopped): (usize, bool),
    ) -> Vec<Status> {
        let c = &self.config;
        let d = c.lower.len().max(1);
        (0..plan.len() / d)
            .map(|r| {
                let row = |v: &[f64], w: usize| v[r * w..(r + 1) * w].to_vec();
                let (a, gr) = (row(plan, d), row(grad, d));
                let (gv, l) = (row(g, m), row(lambda, m));
                let kkt = status::Kkt::at(&a, (&c.lower, &c.upper), &gr, &gv, &l);
                let mut cycle = status::Cycle::default();
                for (p, lp) in last {
                    cycle.push(&row(p, d), &row(lp, m));
                }
                let cycling = cycle.oscillating(&a, &l);
                let unreachable = unreachable.get(r).cloned().unwrap_or_default();
                let stuck = !unreachable.is_empty();
                Status {
                    outcome: status::outcome(&kkt, c.kkt_tol, !stopped, cycling, stuck),
                    kkt,
                    iterations: taken,
                    unreachable,
                }
            })
            .collect()
    }

    /// Whether every row's KKT residual is within `kkt_tol` at `(a, λ)`.
    fn all_solved(
        &self,
        (a, grad): (&Tensor, &Tensor),
        g: &Tensor,
        lam: &Tensor,
        m: usize,
    ) -> Result<bool> {
        let f64s = crate::transfer::to_host;
        let (plan, grad, g, lam) = (f64s(a)?, f64s(grad)?, f64s(g)?, f64s(lam)?);
        let c = &self.config;
        let d = c.lower.len().max(1);
        fn row(v: &[f64], r: usize, w: usize) -> &[f64] {
            &v[r * w..(r + 1) * w]
        }
        Ok((0..plan.len() / d).all(|r| {
            let (a, gr) = (row(&plan, r, d), row(&grad, r, d));
            let (gv, l) = (row(&g, r, m), row(&lam, r, m));
            status::Kkt::at(a, (&c.lower, &c.upper), gr, gv, l).max() <= c.kkt_tol
        }))
    }

    /// Per row, the violated constraints (`g > kkt_tol`) whose gradient in that row's
    /// action is zero: one backward pass per constraint that some row violates.
    fn unreachable(
        &self,
        a: &Var,
        g: &Tensor,
        values: &[f64],
        m: usize,
    ) -> Result<Vec<Vec<usize>>> {
        let tol = self.config.kkt_tol;
        let rows = values.len().checked_div(m).unwrap_or(0);
        let mut out = vec![Vec::new(); rows];
        for k in 0..m {
            let violated: Vec<usize> = (0..rows).filter(|&r| values[r * m + k] > tol).collect();
            if violated.is_empty() {
                continue;
            }
            let grads = g.narrow(1, k, 1)?.sum_all()?.backward()?;
            let d = a.dim(1)?;
            let grad = match grads.get(a.as_tensor()) {
                Some(t) => crate::transfer::to_host(t)?,
                None => vec![0.0; rows * d],
            };
            for r in violated {
                if grad[r * d..(r + 1) * d].iter().all(|v| v.abs() <= 1e-12) {
                    out[r].push(k);
                }
            }
        }
        Ok(out)
    }
}

/// `∂(Σ_rows output)/∂input` of any function of a tensor, by autograd: for the Jacobian
/// checks of a model's input gradients.
pub fn input_gradient(f: impl Fn(&Tensor) -> Result<Tensor>, input: &Tensor) -> Result<Tensor> {
    let x = Var::from_tensor(input)?;
    let y = f(x.as_tensor())?.sum_all()?;
    let grads = y.backward()?;
    grads
        .get(x.as_tensor())
        .cloned()
        .ok_or_else(|| Error::invalid("input", "the output does not depend on the input"))
}
