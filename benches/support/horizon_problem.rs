//! The receding-horizon benchmark's problem: a pendulum-sized model (state `(θ, ω)`,
//! torque `u`; an MLP 3 → 64 → 64 → 2, PReLU as in the paper, predicting the increment), `T = 20`.
//! `benches/baseline/torch_bench.py::horizon_decision_latency` runs the same loop.

use suffice::control::{HostHorizonProblem, MlpDynamics};
use suffice::prelude::*;

/// `c_s = θ² + 0.1 ω² + 0.01 u²`, `g_s = ω² − 4`; `c_f = 10 (θ² + ω²)`, `g_f = θ² − 0.0025`.
pub struct PendulumMpc {
    /// The learned model.
    pub model: MlpDynamics,
}

impl HostHorizonProblem for PendulumMpc {
    fn state_dim(&self) -> usize {
        2
    }
    fn stage_constraints(&self) -> usize {
        1
    }
    fn final_constraints(&self) -> usize {
        1
    }
    fn step(&mut self, t: usize, s: &[f64], a: &[f64], next: &mut [f64]) -> Result<()> {
        self.model.step(t, s, a, next)
    }
    fn step_vjp(&mut self, t: usize, p: &[f64], gs: &mut [f64], ga: &mut [f64]) -> Result<()> {
        self.model.vjp(t, p, gs, ga)
    }
    fn stage(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        lambda: &[f64],
        g: &mut [f64],
        gs: &mut [f64],
        ga: &mut [f64],
    ) -> Result<f64> {
        let (th, om, u) = (s[0], s[1], a[0]);
        g[0] = om * om - 4.0;
        gs[0] += 2.0 * th;
        gs[1] += 0.2 * om + lambda[0] * 2.0 * om;
        ga[0] += 0.02 * u;
        Ok(th * th + 0.1 * om * om + 0.01 * u * u)
    }
    fn terminal(&mut self, s: &[f64], mu: &[f64], g: &mut [f64], gs: &mut [f64]) -> Result<f64> {
        let (th, om) = (s[0], s[1]);
        g[0] = th * th - 0.0025;
        gs[0] += 20.0 * th + mu[0] * 2.0 * th;
        gs[1] += 20.0 * om;
        Ok(10.0 * (th * th + om * om))
    }
}
