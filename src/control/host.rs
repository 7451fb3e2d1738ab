//! Algorithm 2 on the host, one decision at a time, for fast control loops: the problem
//! gives the gradient itself (for example through [`crate::model::HostMlp::vjp`]), and
//! the iteration is the same as [`ActionSolver::solve`]'s, in `f64` without tensors.
//!
//! Written out a second time rather than shared through a trait over "tensor or slice":
//! the tensor path runs a batch of rows through autograd, this one a single decision whose
//! gradient the problem gives, and the Adam step they share is one (`adam.rs`).
//! `tests/suite/horizon.rs` (the same iterates) and the ball-paddle tests (the same decision)
//! hold the two together.

use super::decision::HostDecision;
use super::problem::HostActionProblem;
use super::status::{CYCLE_MEMORY, Cycle, Kkt, Status, outcome};
use super::{ActionSolver, ActionStep};
use crate::error::{Error, Result};

impl ActionSolver {
    fn project_host(&self, a: &mut [f64]) {
        let c = self.config();
        for ((x, lo), hi) in a.iter_mut().zip(&c.lower).zip(&c.upper) {
            *x = x.clamp(*lo, *hi);
        }
    }

    /// [`ActionSolver::solve`] for one decision on the host.
    pub fn solve_host(
        &self,
        problem: &mut dyn HostActionProblem,
        initial: &[f64],
        lambda: Option<&[f64]>,
    ) -> Result<HostDecision> {
        let c = self.config();
        let d = c.lower.len();
        let m = problem.num_constraints();
        if initial.len() != d {
            return Err(Error::Shape {
                context: "host action".into(),
                reason: format!("{} components for {d} bounds", initial.len()),
            });
        }
        let mut lam: Vec<f64> = match lambda {
            Some(l) if l.len() == m => l.iter().map(|v| v.max(0.0)).collect(),
            Some(l) => {
                return Err(Error::Shape {
                    context: "warm-start multipliers".into(),
                    reason: format!("{} for {m} constraints", l.len()),
                });
            }
            None => vec![0.0; m],
        };
        let mut a = initial.to_vec();
        self.project_host(&mut a);
        let (mut m1, mut m2) = (vec![0.0; d], vec![0.0; d]);
        let mut grad = vec![0.0; d];
        let mut taken = 0;
        let (mut cycle, mut stopped) = (Cycle::default(), false);
        for it in 0..c.iterations {
            taken = it + 1;
            // Only the window a cycle is looked for in: no copy on the other iterations.
            if it + CYCLE_MEMORY >= c.iterations {
                cycle.push(&a, &lam);
            }
            grad.iter_mut().for_each(|g| *g = 0.0);
            let (_, g) = problem.evaluate(&a, &lam, &mut grad)?;
            if c.stop_when_solved
                && Kkt::at(&a, (&c.lower, &c.upper), &grad, &g, &lam).max() <= c.kkt_tol
            {
                // The final evaluation below is at this same pair: the status will say so.
                taken = it;
                stopped = true;
                break;
            }
            let mut next = a.clone();
            match c.step {
                ActionStep::Gradient { lr } => {
                    for (x, gr) in next.iter_mut().zip(&grad) {
                        *x -= lr * gr;
                    }
                }
                ActionStep::Adam { lr } => {
                    let state = (m1.as_mut_slice(), m2.as_mut_slice());
                    super::adam::step_host(state, &grad, &mut next, (lr, it, c.iterations));
                }
            }
            for (l, gk) in lam.iter_mut().zip(&g) {
                *l = (*l + c.dual_lr * gk).max(0.0);
            }
            self.project_host(&mut next);
            // `f64::max` skips NaN, so a NaN action would look as if it had not moved.
            let finite = next.iter().chain(&lam).all(|v| v.is_finite());
            let moved = next
                .iter()
                .zip(&a)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            if !finite || !moved.is_finite() {
                return Err(Error::NonFinite {
                    step: taken as u64,
                    quantity: "action".into(),
                });
            }
            a = next;
            if moved < c.tol {
                stopped = true;
                break;
            }
        }
        grad.iter_mut().for_each(|g| *g = 0.0);
        let (cost, constraints) = problem.evaluate(&a, &lam, &mut grad)?;
        if !cost.is_finite() || constraints.iter().any(|g| !g.is_finite()) {
            return Err(Error::NonFinite {
                step: taken as u64,
                quantity: "cost or constraint at the final action".into(),
            });
        }
        let unreachable = unreachable(problem, &a, &constraints, c.kkt_tol)?;
        for &k in &unreachable {
            lam[k] = 0.0;
        }
        let kkt = Kkt::at(&a, (&c.lower, &c.upper), &grad, &constraints, &lam);
        let status = Status {
            outcome: outcome(
                &kkt,
                c.kkt_tol,
                !stopped,
                cycle.oscillating(&a, &lam),
                !unreachable.is_empty(),
            ),
            kkt,
            iterations: taken,
            unreachable,
        };
        Ok(HostDecision {
            action: a,
            lambda: lam,
            iterations: taken,
            cost,
            constraints,
            status,
        })
    }
}

/// The violated constraints (`g_k > tol`) whose gradient in the action is zero, found
/// by one more evaluation at `λ = 0` and one at `λ = e_k` for each violated `k`.
fn unreachable(
    problem: &mut dyn HostActionProblem,
    action: &[f64],
    g: &[f64],
    tol: f64,
) -> Result<Vec<usize>> {
    let violated: Vec<usize> = (0..g.len()).filter(|&k| g[k] > tol).collect();
    if violated.is_empty() {
        return Ok(violated);
    }
    let d = action.len();
    let mut base = vec![0.0; d];
    let mut lam = vec![0.0; g.len()];
    problem.evaluate(action, &lam, &mut base)?;
    let mut out = Vec::new();
    for k in violated {
        lam[k] = 1.0;
        let mut with = vec![0.0; d];
        problem.evaluate(action, &lam, &mut with)?;
        lam[k] = 0.0;
        let moved = with
            .iter()
            .zip(&base)
            .map(|(w, b)| (w - b).abs())
            .fold(0.0, f64::max);
        let scale = base.iter().map(|b| b.abs()).fold(1.0, f64::max);
        if moved <= 1e-12 * scale {
            out.push(k);
        }
    }
    Ok(out)
}
