//! The horizon problem on the host: the rollout forward, the Lagrangian's gradient by the
//! adjoint recursion backward (one vector–Jacobian product of the model per step).

use super::host::HostActionProblem;
use crate::error::{Error, Result};
use crate::model::{HostMlp, SampleTape};

/// A horizon problem whose model and costs give their own gradients, in `f64`.
pub trait HostHorizonProblem {
    /// State width `n`.
    fn state_dim(&self) -> usize;
    /// Constraints per step (`g_s`).
    fn stage_constraints(&self) -> usize;
    /// Constraints on the final state (`g_f`).
    fn final_constraints(&self) -> usize;
    /// `s_{t+1} = φ(s_t, a_t)` into `next`; may keep what [`step_vjp`](Self::step_vjp)
    /// needs for this `t`.
    fn step(&mut self, t: usize, state: &[f64], action: &[f64], next: &mut [f64]) -> Result<()>;
    /// Adds `(∂φ/∂s)ᵀ p` to `gs` and `(∂φ/∂a)ᵀ p` to `ga` at the `(s_t, a_t)` of the
    /// latest [`step`](Self::step) for this `t`.
    fn step_vjp(&mut self, t: usize, p: &[f64], gs: &mut [f64], ga: &mut [f64]) -> Result<()>;
    /// `c_s(t, s, a)`; writes `g_s` into `g` and adds `∇_s`, `∇_a` of `c_s + λ·g_s` to
    /// `gs`, `ga`.
    #[allow(clippy::too_many_arguments)]
    fn stage(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        lambda: &[f64],
        g: &mut [f64],
        gs: &mut [f64],
        ga: &mut [f64],
    ) -> Result<f64>;
    /// `c_f(s)`; writes `g_f` into `g` and adds `∇_s (c_f + μ·g_f)` to `gs`.
    fn terminal(&mut self, state: &[f64], mu: &[f64], g: &mut [f64], gs: &mut [f64])
    -> Result<f64>;
}

/// A [`HostMlp`] as the model of a horizon problem: `s_{t+1} = φ([s_t, a_t])`, or
/// `s_t + φ([s_t, a_t])` for a network trained on increments.
pub struct MlpDynamics {
    net: HostMlp,
    increment: bool,
    /// Each step's pass, kept for its product.
    tapes: Vec<SampleTape>,
    input: Vec<f32>,
    grad: Vec<f32>,
}

impl MlpDynamics {
    /// The network predicts the next state.
    pub fn next_state(net: HostMlp) -> Self {
        MlpDynamics {
            net,
            increment: false,
            tapes: Vec::new(),
            input: Vec::new(),
            grad: Vec::new(),
        }
    }

    /// The network predicts the change of state.
    pub fn increment(net: HostMlp) -> Self {
        MlpDynamics {
            increment: true,
            ..Self::next_state(net)
        }
    }

    /// State width (the network's output width).
    pub fn state_dim(&self) -> usize {
        self.net.output_dim()
    }

    /// `φ` at step `t`, keeping its pass for [`vjp`](Self::vjp).
    pub fn step(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
    ) -> Result<()> {
        while self.tapes.len() <= t {
            self.tapes.push(self.net.tape());
        }
        self.input.clear();
        self.input
            .extend(state.iter().chain(action).map(|&v| v as f32));
        let y = self.net.forward(&self.input)?;
        self.net.swap_tape(&mut self.tapes[t])?;
        if y.len() != next.len() || y.len() != state.len() {
            return Err(Error::Shape {
                context: "MlpDynamics".into(),
                reason: format!(
                    "a network of output width {} for states of width {}",
                    y.len(),
                    state.len()
                ),
            });
        }
        for ((n, y), s) in next.iter_mut().zip(&y).zip(state) {
            *n = f64::from(*y) + if self.increment { *s } else { 0.0 };
        }
        Ok(())
    }

    /// The vector–Jacobian product at step `t`'s input, from the pass kept by
    /// [`step`](Self::step).
    pub fn vjp(&mut self, t: usize, p: &[f64], gs: &mut [f64], ga: &mut [f64]) -> Result<()> {
        let tape = self
            .tapes
            .get_mut(t)
            .ok_or_else(|| Error::invalid("MlpDynamics", format!("no step {t} rolled out")))?;
        self.net.swap_tape(tape)?;
        self.grad.clear();
        self.grad.extend(p.iter().map(|&v| v as f32));
        let back = self.net.vjp(&self.grad);
        self.net.swap_tape(tape)?;
        let back = back?;
        let (bs, ba) = back.split_at(gs.len().min(back.len()));
        for (g, b) in gs.iter_mut().zip(bs) {
            *g += f64::from(*b);
        }
        for (g, b) in ga.iter_mut().zip(ba) {
            *g += f64::from(*b);
        }
        if self.increment {
            for (g, p) in gs.iter_mut().zip(p) {
                *g += p;
            }
        }
        Ok(())
    }
}

/// The horizon problem as one host decision over the stacked actions.
pub(super) struct HostRollout<'a> {
    problem: &'a mut dyn HostHorizonProblem,
    s0: Vec<f64>,
    horizon: usize,
    width: usize,
    states: Vec<f64>,
    gs: Vec<f64>,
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
        Ok(HostRollout {
            problem,
            s0: state.to_vec(),
            horizon,
            width,
            states: vec![0.0; (horizon + 1) * n],
            gs: vec![0.0; (horizon + 1) * n],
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
        self.gs.iter_mut().for_each(|v| *v = 0.0);
        grad.iter_mut().for_each(|v| *v = 0.0);
        let mut cost = 0.0;
        for t in 0..big_t {
            let (done, rest) = self.states.split_at_mut((t + 1) * n);
            let s = &done[t * n..];
            let a = &action[t * d..(t + 1) * d];
            cost += self.problem.stage(
                t,
                s,
                a,
                &lambda[t * m_s..(t + 1) * m_s],
                &mut g[t * m_s..(t + 1) * m_s],
                &mut self.gs[t * n..(t + 1) * n],
                &mut grad[t * d..(t + 1) * d],
            )?;
            self.problem.step(t, s, a, &mut rest[..n])?;
        }
        let s_final = &self.states[big_t * n..];
        cost += self.problem.terminal(
            s_final,
            &lambda[big_t * m_s..],
            &mut g[big_t * m_s..],
            &mut self.gs[big_t * n..],
        )?;
        // Backward: p_T = ∂/∂s_T, then p_t = ∂stage_t/∂s_t + (∂φ/∂s)ᵀ p_{t+1}.
        for t in (0..big_t).rev() {
            let (now, next) = self.gs.split_at_mut((t + 1) * n);
            let p = &next[..n];
            self.problem
                .step_vjp(t, p, &mut now[t * n..], &mut grad[t * d..(t + 1) * d])?;
        }
        Ok((cost, g))
    }
}
