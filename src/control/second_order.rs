//! The reduced problem of a plan, for [`SqpPolicy`](super::SqpPolicy): the model gives
//! its Jacobian (and, if it can, its curvature), the stages their gradients, Hessians and
//! constraint Jacobians; [`Linearization`] rolls a plan out and assembles the reduced
//! problem in the actions alone (single shooting: the states follow).
//!
//! With `z_t = (s_t, a_t)` and `Z_t = ∂z_t/∂plan`, the Lagrangian's Hessian in the plan is
//! `Σ_t Z_tᵀ (∇²ℓ_t + Σ_k p_{t+1,k} ∇²φ_k) Z_t + S_Tᵀ ∇²ℓ_f S_T`, where `ℓ` are the stage
//! and final Lagrangians and `p` the costates of the adjoint recursion: exact when the
//! model gives its curvature, Gauss–Newton when it does not.

use super::problem::{Expansion, HostHorizonProblem};
use crate::error::{Error, Result};

/// A plan rolled out with every step's expansion: what an iteration of the second-order
/// solver needs, and what its line search compares.
pub(super) struct Linearization {
    n: usize,
    d: usize,
    m_s: usize,
    states: Vec<f64>,
    /// Per step `[A B]`, `(n, n + d)`.
    jac: Vec<Vec<f64>>,
    stages: Vec<Expansion>,
    terminal: Expansion,
    /// `c_f + Σ c_s`.
    pub(super) cost: f64,
    /// Every constraint, `T × m_s` then `m_f`.
    pub(super) g: Vec<f64>,
}

impl Linearization {
    /// Rolls `plan` out from `s0` and expands every stage at multipliers `lambda`.
    pub(super) fn at(
        problem: &mut dyn HostHorizonProblem,
        s0: &[f64],
        plan: &[f64],
        lambda: &[f64],
        horizon: usize,
    ) -> Result<Self> {
        let mut lin = Self::empty();
        lin.refill(problem, s0, plan, lambda, horizon)?;
        Ok(lin)
    }

    /// No rollout yet: buffers to [`refill`](Self::refill).
    pub(super) fn empty() -> Self {
        Linearization {
            n: 0,
            d: 0,
            m_s: 0,
            states: Vec::new(),
            jac: Vec::new(),
            stages: Vec::new(),
            terminal: Expansion::default(),
            cost: 0.0,
            g: Vec::new(),
        }
    }

    /// [`at`](Self::at) into this one's buffers (the line search's trial points).
    pub(super) fn refill(
        &mut self,
        problem: &mut dyn HostHorizonProblem,
        s0: &[f64],
        plan: &[f64],
        lambda: &[f64],
        horizon: usize,
    ) -> Result<()> {
        let (n, m_s, m_f) = (
            problem.state_dim(),
            problem.stage_constraints(),
            problem.final_constraints(),
        );
        let d = plan.len() / horizon;
        let w = n + d;
        let fits = self.n == n
            && self.d == d
            && self.m_s == m_s
            && self.stages.len() == horizon
            && self.terminal.constraints.len() == m_f
            && self.terminal.gradient.len() == n
            && self
                .stages
                .iter()
                .all(|e| e.gradient.len() == w && e.hessian.len() == w * w);
        if !fits {
            self.states = vec![0.0; (horizon + 1) * n];
            self.jac = vec![vec![0.0; n * w]; horizon];
            self.stages = vec![Expansion::sized(w, m_s); horizon];
            self.terminal = Expansion::sized(n, m_f);
            (self.n, self.d, self.m_s) = (n, d, m_s);
        }
        self.states[..n].copy_from_slice(s0);
        let mut cost = 0.0;
        self.g.clear();
        for t in 0..horizon {
            let (done, rest) = self.states.split_at_mut((t + 1) * n);
            let (s, a) = (&done[t * n..], &plan[t * d..(t + 1) * d]);
            let e = &mut self.stages[t];
            e.clear();
            problem.stage(t, s, a, &lambda[t * m_s..(t + 1) * m_s], e)?;
            cost += e.cost;
            self.g.extend_from_slice(&e.constraints);
            problem.linearize(t, s, a, &mut rest[..n], &mut self.jac[t])?;
        }
        self.terminal.clear();
        problem.terminal(
            &self.states[horizon * n..],
            &lambda[horizon * m_s..],
            &mut self.terminal,
        )?;
        cost += self.terminal.cost;
        self.g.extend_from_slice(&self.terminal.constraints);
        let sizes_ok = self
            .stages
            .iter()
            .chain(std::iter::once(&self.terminal))
            .zip(std::iter::repeat_n(w, horizon).chain([n]))
            .all(|(e, w)| e.gradient.len() == w && e.hessian.len() == w * w)
            && self.g.len() == horizon * m_s + m_f;
        if !sizes_ok {
            // Rebuilt at the next call.
            self.stages.clear();
            return Err(Error::Shape {
                context: "HostHorizonProblem".into(),
                reason: "a stage or terminal expansion changed the length of its fields".into(),
            });
        }
        self.cost = cost;
        Ok(())
    }

    /// Whether the cost, constraints and states are finite.
    pub(super) fn finite(&self) -> bool {
        self.cost.is_finite() && self.g.iter().chain(&self.states).all(|v| v.is_finite())
    }

    /// The costates `p_0 … p_T` (`(T + 1) × n`) and `∇_plan L` at multipliers `lambda`,
    /// by the adjoint recursion.
    pub(super) fn adjoint(&self, lambda: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let (n, d, m_s) = (self.n, self.d, self.m_s);
        let (horizon, w) = (self.stages.len(), n + d);
        let mut p = vec![0.0; (horizon + 1) * n];
        let mut grad = vec![0.0; horizon * d];
        self.terminal
            .lagrangian_gradient(&lambda[horizon * m_s..], &mut p[horizon * n..]);
        let mut z = vec![0.0; w];
        for t in (0..horizon).rev() {
            self.stages[t].lagrangian_gradient(&lambda[t * m_s..(t + 1) * m_s], &mut z);
            let (now, next) = p.split_at_mut((t + 1) * n);
            let next = &next[..n];
            for (i, pi) in next.iter().enumerate() {
                for (zj, j) in z.iter_mut().zip(&self.jac[t][i * w..(i + 1) * w]) {
                    *zj += pi * j;
                }
            }
            now[t * n..].copy_from_slice(&z[..n]);
            grad[t * d..(t + 1) * d].copy_from_slice(&z[n..]);
        }
        (p, grad)
    }

    /// The reduced problem at this plan: the Lagrangian's Hessian `H` (`N × N`), the
    /// constraints' Jacobian `G` (`M × N`) and the cost's gradient, with the model's
    /// curvature at costates `p` from [`adjoint`](Self::adjoint).
    pub(super) fn assemble(
        &self,
        problem: &mut dyn HostHorizonProblem,
        p: &[f64],
    ) -> Result<(Vec<f64>, Vec<f64>, Vec<f64>)> {
        let (n, d, m_s) = (self.n, self.d, self.m_s);
        let (horizon, w) = (self.stages.len(), n + d);
        let big_n = horizon * d;
        let m = self.g.len();
        let mut h = vec![0.0; big_n * big_n];
        let mut jac_g = vec![0.0; m * big_n];
        let mut grad = vec![0.0; big_n];
        // S_t = ∂s_t/∂plan, (n, N); Z_t = [S_t; E_t], (w, N).
        let mut s = vec![0.0; n * big_n];
        let mut z = vec![0.0; w * big_n];
        let mut mz = vec![0.0; w * big_n];
        let mut curv = vec![0.0; w * w];
        for t in 0..horizon {
            z[..n * big_n].copy_from_slice(&s);
            z[n * big_n..].iter_mut().for_each(|v| *v = 0.0);
            for j in 0..d {
                z[(n + j) * big_n + t * d + j] = 1.0;
            }
            let e = &self.stages[t];
            curv.copy_from_slice(&e.hessian);
            problem.curvature(t, &p[(t + 1) * n..(t + 2) * n], &mut curv)?;
            quadratic(&curv, &z, w, big_n, &mut mz, &mut h);
            linear(&e.gradient, &z, w, big_n, &mut grad);
            for k in 0..m_s {
                let row = &mut jac_g[(t * m_s + k) * big_n..(t * m_s + k + 1) * big_n];
                linear(&e.jacobian[k * w..(k + 1) * w], &z, w, big_n, row);
            }
            // S_{t+1} = [A B] Z_t.
            s.iter_mut().for_each(|v| *v = 0.0);
            for i in 0..n {
                linear(
                    &self.jac[t][i * w..(i + 1) * w],
                    &z,
                    w,
                    big_n,
                    &mut s[i * big_n..(i + 1) * big_n],
                );
            }
        }
        let e = &self.terminal;
        quadratic(&e.hessian, &s, n, big_n, &mut mz, &mut h);
        linear(&e.gradient, &s, n, big_n, &mut grad);
        for k in 0..m - horizon * m_s {
            let row = &mut jac_g[(horizon * m_s + k) * big_n..(horizon * m_s + k + 1) * big_n];
            linear(&e.jacobian[k * n..(k + 1) * n], &s, n, big_n, row);
        }
        Ok((h, jac_g, grad))
    }
}

/// `out += cᵀ Z` for `c` of `w` and `Z` of `(w, N)`.
fn linear(c: &[f64], z: &[f64], w: usize, big_n: usize, out: &mut [f64]) {
    for (r, ck) in c.iter().enumerate().take(w) {
        if *ck != 0.0 {
            for (o, v) in out.iter_mut().zip(&z[r * big_n..(r + 1) * big_n]) {
                *o += ck * v;
            }
        }
    }
}

/// `h += Zᵀ M Z` for `M` of `(w, w)` and `Z` of `(w, N)`, with `mz` as scratch.
fn quadratic(m: &[f64], z: &[f64], w: usize, big_n: usize, mz: &mut [f64], h: &mut [f64]) {
    let mz = &mut mz[..w * big_n];
    mz.iter_mut().for_each(|v| *v = 0.0);
    for a in 0..w {
        linear(
            &m[a * w..(a + 1) * w],
            z,
            w,
            big_n,
            &mut mz[a * big_n..(a + 1) * big_n],
        );
    }
    for a in 0..w {
        let za = &z[a * big_n..(a + 1) * big_n];
        let ma = &mz[a * big_n..(a + 1) * big_n];
        for (i, zi) in za.iter().enumerate() {
            if *zi != 0.0 {
                for (hij, mj) in h[i * big_n..(i + 1) * big_n].iter_mut().zip(ma) {
                    *hij += zi * mj;
                }
            }
        }
    }
}
