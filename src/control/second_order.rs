//! The horizon problem with second derivatives, for [`SqpPolicy`](super::SqpPolicy): the
//! model gives its Jacobian (and, if it can, its curvature), the stages their gradients,
//! Hessians and constraint Jacobians; [`Linearization`] rolls a plan out and assembles
//! the reduced problem in the actions alone (single shooting: the states follow).
//!
//! With `z_t = (s_t, a_t)` and `Z_t = ∂z_t/∂plan`, the Lagrangian's Hessian in the plan is
//! `Σ_t Z_tᵀ (∇²ℓ_t + Σ_k p_{t+1,k} ∇²φ_k) Z_t + S_Tᵀ ∇²ℓ_f S_T`, where `ℓ` are the stage
//! and final Lagrangians and `p` the costates of the adjoint recursion: exact when the
//! model gives its curvature, Gauss–Newton when it does not.

use crate::error::{Error, Result};
use crate::model::{Jet, JetMlp};

/// A stage's (or the final state's) values and derivatives at one point, in
/// `z = (s, a)` (`z = s` for the final state). The solver zeroes it before each call.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Expansion {
    /// The cost.
    pub cost: f64,
    /// `∇_z cost`.
    pub gradient: Vec<f64>,
    /// `∇²_z (cost + λ·g)`, row-major: the constraints' curvature weighted by the
    /// multipliers the call is given.
    pub hessian: Vec<f64>,
    /// The constraint values `g` (met when `≤ 0`).
    pub constraints: Vec<f64>,
    /// `∂g/∂z`, row-major `(constraints, z)`.
    pub jacobian: Vec<f64>,
}

impl Expansion {
    fn sized(width: usize, constraints: usize) -> Self {
        Expansion {
            cost: 0.0,
            gradient: vec![0.0; width],
            hessian: vec![0.0; width * width],
            constraints: vec![0.0; constraints],
            jacobian: vec![0.0; constraints * width],
        }
    }

    fn clear(&mut self) {
        self.cost = 0.0;
        for v in [
            &mut self.gradient,
            &mut self.hessian,
            &mut self.constraints,
            &mut self.jacobian,
        ] {
            v.iter_mut().for_each(|x| *x = 0.0);
        }
    }
}

/// A horizon problem with second-order information, in `f64`: the same problem as
/// [`HostHorizonProblem`](super::HostHorizonProblem) (`min c_f(s_T) + Σ c_s` subject to
/// `g_s ≤ 0`, `g_f ≤ 0` and the model), given by Jacobians instead of products.
pub trait SecondOrderHorizon {
    /// State width `n`.
    fn state_dim(&self) -> usize;
    /// Constraints per step (`g_s`).
    fn stage_constraints(&self) -> usize;
    /// Constraints on the final state (`g_f`).
    fn final_constraints(&self) -> usize;
    /// `s_{t+1} = φ(s_t, a_t)` into `next` and `[∂φ/∂s ∂φ/∂a]` (row-major
    /// `(n, n + d)`) into `jac`; may keep what [`curvature`](Self::curvature) needs for
    /// this `t`.
    fn linearize(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()>;
    /// Adds `Σ_k p_k ∇²φ_k` (row-major `(n + d, n + d)`) at the point of the latest
    /// [`linearize`](Self::linearize) for this `t`. The default adds nothing: the solver
    /// is then Gauss–Newton in the model (exact for piecewise-linear networks).
    fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        let _ = (t, p, hess);
        Ok(())
    }
    /// Stage `t` at `(state, action)` with its multipliers `lambda`.
    fn stage(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        lambda: &[f64],
        out: &mut Expansion,
    ) -> Result<()>;
    /// The final state with its multipliers `mu`.
    fn terminal(&mut self, state: &[f64], mu: &[f64], out: &mut Expansion) -> Result<()>;
}

/// A [`JetMlp`] as the model: `s_{t+1} = φ([s_t, a_t])`, or `s_t + φ(…)` for a network
/// trained on increments; exact curvature for tanh networks.
#[derive(Clone, Debug)]
pub struct JetDynamics {
    net: JetMlp,
    increment: bool,
    jets: Vec<Jet>,
    input: Vec<f64>,
}

impl JetDynamics {
    /// The network predicts the next state.
    pub fn next_state(net: JetMlp) -> Self {
        JetDynamics {
            net,
            increment: false,
            jets: Vec::new(),
            input: Vec::new(),
        }
    }

    /// The network predicts the change of state.
    pub fn increment(net: JetMlp) -> Self {
        JetDynamics {
            increment: true,
            ..Self::next_state(net)
        }
    }

    /// [`SecondOrderHorizon::linearize`] through the network.
    pub fn linearize(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        let (n, w) = (state.len(), state.len() + action.len());
        if self.net.output_dim() != n || self.net.input_dim() != w {
            return Err(Error::Shape {
                context: "JetDynamics".into(),
                reason: format!(
                    "a {} → {} network for states of width {n} and actions of width {}",
                    self.net.input_dim(),
                    self.net.output_dim(),
                    action.len()
                ),
            });
        }
        if self.jets.len() <= t {
            self.jets.resize(t + 1, Jet::default());
        }
        self.input.clear();
        self.input.extend_from_slice(state);
        self.input.extend_from_slice(action);
        self.net
            .linearize(&self.input, next, jac, &mut self.jets[t])?;
        if self.increment {
            for i in 0..n {
                next[i] += state[i];
                jac[i * w + i] += 1.0;
            }
        }
        Ok(())
    }

    /// [`SecondOrderHorizon::curvature`] through the network (the increment's identity
    /// adds none).
    pub fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        let jet = self
            .jets
            .get(t)
            .ok_or_else(|| Error::invalid("JetDynamics", format!("no step {t} linearised")))?;
        self.net.curvature(jet, p, hess)
    }
}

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
        problem: &mut dyn SecondOrderHorizon,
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
        problem: &mut dyn SecondOrderHorizon,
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
                context: "SecondOrderHorizon".into(),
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
        let lagrangian = |e: &Expansion, l: &[f64], out: &mut [f64]| {
            out.copy_from_slice(&e.gradient);
            let w = out.len();
            for (k, lk) in l.iter().enumerate() {
                for (o, j) in out.iter_mut().zip(&e.jacobian[k * w..(k + 1) * w]) {
                    *o += lk * j;
                }
            }
        };
        lagrangian(
            &self.terminal,
            &lambda[horizon * m_s..],
            &mut p[horizon * n..],
        );
        let mut z = vec![0.0; w];
        for t in (0..horizon).rev() {
            lagrangian(&self.stages[t], &lambda[t * m_s..(t + 1) * m_s], &mut z);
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
        problem: &mut dyn SecondOrderHorizon,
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

/// Any candle model of `s_{t+1}` from `[s_t, a_t]` (`(rows, n + d) → (rows, n)`) as the
/// model of a second-order horizon problem: the Jacobian by one backward pass through
/// `n` copies of the input (row `i` differentiates output `i`; the rows must not
/// interact, as they do not in any model without batch statistics), no curvature
/// (Gauss–Newton). Slower than [`JetDynamics`] by candle's per-operation overhead.
pub struct ModuleDynamics<M> {
    model: M,
    increment: bool,
    device: candle_core::Device,
    dtype: candle_core::DType,
}

impl<M: candle_core::Module> ModuleDynamics<M> {
    /// The model predicts the next state; it runs on `device` in `dtype`.
    pub fn next_state(model: M, device: &candle_core::Device, dtype: candle_core::DType) -> Self {
        ModuleDynamics {
            model,
            increment: false,
            device: device.clone(),
            dtype,
        }
    }

    /// The model predicts the change of state.
    pub fn increment(model: M, device: &candle_core::Device, dtype: candle_core::DType) -> Self {
        ModuleDynamics {
            increment: true,
            ..Self::next_state(model, device, dtype)
        }
    }

    /// [`SecondOrderHorizon::linearize`] through the model and autograd.
    pub fn linearize(
        &mut self,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        use candle_core::{Tensor, Var};
        let (n, w) = (state.len(), state.len() + action.len());
        if next.len() != n || jac.len() != n * w {
            return Err(Error::Shape {
                context: "ModuleDynamics".into(),
                reason: format!(
                    "next {} and Jacobian {} for n = {n}, n + d = {w}",
                    next.len(),
                    jac.len()
                ),
            });
        }
        let row: Vec<f64> = state.iter().chain(action).copied().collect();
        let rows = Tensor::from_vec(row.repeat(n), (n, w), &self.device)?.to_dtype(self.dtype)?;
        let x = Var::from_tensor(&rows)?;
        let y = self.model.forward(x.as_tensor())?;
        if y.dims() != [n, n] {
            return Err(Error::Shape {
                context: "ModuleDynamics".into(),
                reason: format!(
                    "the model maps ({n}, {w}) to {:?}, expected ({n}, {n})",
                    y.dims()
                ),
            });
        }
        let eye = Tensor::eye(n, self.dtype, &self.device)?;
        let grads = (&y * &eye)?.sum_all()?.backward()?;
        let g = grads.get(x.as_tensor()).ok_or_else(|| {
            Error::invalid("ModuleDynamics", "the output does not depend on the input")
        })?;
        let g = crate::transfer::to_host(g)?;
        let y = crate::transfer::to_host(&y)?;
        for i in 0..n {
            next[i] = y[i * n + i] + if self.increment { state[i] } else { 0.0 };
            jac[i * w..(i + 1) * w].copy_from_slice(&g[i * w..(i + 1) * w]);
            if self.increment {
                jac[i * w + i] += 1.0;
            }
        }
        Ok(())
    }
}
