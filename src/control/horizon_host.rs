//! The horizon problem on the host for Algorithm 2: the rollout forward, the Lagrangian's
//! gradient by the adjoint recursion backward (one vector–Jacobian product of the model
//! per step).

use super::problem::{Expansion, HostActionProblem, HostHorizonProblem};
use crate::error::{Error, Result};

/// The horizon problem as one host decision over the stacked actions.
pub(super) struct HostRollout<'a> {
    problem: &'a mut dyn HostHorizonProblem,
    s0: Vec<f64>,
    horizon: usize,
    width: usize,
    states: Vec<f64>,
    /// Per step, then the final state: `∇_s` of what follows (the costates).
    gs: Vec<f64>,
    /// Per step, what the model's `step` kept for its product.
    jac: Vec<Vec<f64>>,
    stage: Expansion,
    terminal: Expansion,
    z: Vec<f64>,
}

impl<'a> HostRollout<'a> {
    pub(super) fn new(
        problem: &'a mut dyn HostHorizonProblem,
        state: &[f64],
        horizon: usize,
        width: usize,
    ) -> Result<Self> {
        let n = problem.state_dim();
        super::warm::check_state(state, n)?;
        let (m_s, m_f) = (problem.stage_constraints(), problem.final_constraints());
        Ok(HostRollout {
            problem,
            s0: state.to_vec(),
            horizon,
            width,
            states: vec![0.0; (horizon + 1) * n],
            gs: vec![0.0; (horizon + 1) * n],
            jac: vec![Vec::new(); horizon],
            stage: Expansion::sized(n + width, m_s),
            terminal: Expansion::sized(n, m_f),
            z: vec![0.0; n + width],
        })
    }
}

/// An expansion that kept its fields' lengths, or the error naming `what` changed.
fn check_sizes(e: &Expansion, width: usize, constraints: usize, what: &str) -> Result<()> {
    let fits = e.gradient.len() == width
        && e.hessian.len() == width * width
        && e.constraints.len() == constraints
        && e.jacobian.len() == constraints * width;
    if fits {
        Ok(())
    } else {
        Err(Error::Shape {
            context: "HostHorizonProblem".into(),
            reason: format!("the {what} expansion changed the length of its fields"),
        })
    }
}

impl HostActionProblem for HostRollout<'_> {
    fn num_constraints(&self) -> usize {
        self.horizon * self.problem.stage_constraints() + self.problem.final_constraints()
    }

    fn evaluate(
        &mut self,
        action: &[f64],
        lambda: &[f64],
        grad: &mut [f64],
    ) -> Result<(f64, Vec<f64>)> {
        let (n, d, big_t) = (self.s0.len(), self.width, self.horizon);
        let (m_s, m_f) = (
            self.problem.stage_constraints(),
            self.problem.final_constraints(),
        );
        let mut g = vec![0.0; big_t * m_s + m_f];
        if action.len() != big_t * d || lambda.len() != g.len() || grad.len() != action.len() {
            return Err(Error::Shape {
                context: "horizon".into(),
                reason: format!(
                    "{} actions, {} multipliers for T = {big_t}, d = {d}",
                    action.len(),
                    lambda.len()
                ),
            });
        }
        self.states[..n].copy_from_slice(&self.s0);
        let mut cost = 0.0;
        for t in 0..big_t {
            let (done, rest) = self.states.split_at_mut((t + 1) * n);
            let s = &done[t * n..];
            let a = &action[t * d..(t + 1) * d];
            let l = &lambda[t * m_s..(t + 1) * m_s];
            self.stage.clear();
            self.problem.stage(t, s, a, l, &mut self.stage)?;
            check_sizes(&self.stage, n + d, m_s, "stage")?;
            cost += self.stage.cost;
            g[t * m_s..(t + 1) * m_s].copy_from_slice(&self.stage.constraints);
            // ∇_(s, a) of stage t's Lagrangian: the adjoint below adds the model's part.
            self.stage.lagrangian_gradient(l, &mut self.z);
            self.gs[t * n..(t + 1) * n].copy_from_slice(&self.z[..n]);
            grad[t * d..(t + 1) * d].copy_from_slice(&self.z[n..]);
            self.problem
                .step(t, s, a, &mut rest[..n], &mut self.jac[t])?;
        }
        self.terminal.clear();
        let mu = &lambda[big_t * m_s..];
        self.problem
            .terminal(&self.states[big_t * n..], mu, &mut self.terminal)?;
        check_sizes(&self.terminal, n, m_f, "terminal")?;
        cost += self.terminal.cost;
        g[big_t * m_s..].copy_from_slice(&self.terminal.constraints);
        self.terminal
            .lagrangian_gradient(mu, &mut self.gs[big_t * n..]);
        // Backward: p_T = ∂/∂s_T, then p_t = ∂stage_t/∂s_t + (∂φ/∂s)ᵀ p_{t+1}.
        for t in (0..big_t).rev() {
            let (now, next) = self.gs.split_at_mut((t + 1) * n);
            let p = &next[..n];
            self.problem.step_vjp(
                t,
                p,
                &self.jac[t],
                &mut now[t * n..],
                &mut grad[t * d..(t + 1) * d],
            )?;
        }
        Ok((cost, g))
    }
}
