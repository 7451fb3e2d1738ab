//! What a controller solves, in the four shapes it comes in: one batch of decisions on
//! tensors ([`ActionProblem`]) or one decision on the host ([`HostActionProblem`]), and a
//! problem over a horizon on tensors ([`HorizonProblem`]) or on the host
//! ([`HostHorizonProblem`], the one both receding-horizon policies take).

use crate::error::{Error, Result};
use candle_core::Tensor;

/// A batch of decisions: `B` rows, each an action of `d` numbers.
pub trait ActionProblem {
    /// Number of constraints per row.
    fn num_constraints(&self) -> usize;

    /// `(cost (B,), constraints (B, m))` at `action (B, d)`; a constraint is met when `≤ 0`.
    fn evaluate(&self, action: &Tensor) -> Result<(Tensor, Tensor)>;
}

/// One decision whose Lagrangian gradient the problem computes itself.
pub trait HostActionProblem {
    /// Number of constraints.
    fn num_constraints(&self) -> usize;

    /// The cost and the constraint values at `action`; writes
    /// `∇_a (cost + Σ_k lambda_k g_k)` into `grad`.
    fn evaluate(
        &mut self,
        action: &[f64],
        lambda: &[f64],
        grad: &mut [f64],
    ) -> Result<(f64, Vec<f64>)>;
}

/// A horizon problem on tensors: states `(1, n)`, actions `(1, d)`; the gradient comes
/// from autograd through the rolled-out model, so any candle model serves.
pub trait HorizonProblem {
    /// Constraints per step (`g_s`).
    fn stage_constraints(&self) -> usize;
    /// Constraints on the final state (`g_f`).
    fn final_constraints(&self) -> usize;
    /// The model: `s_{t+1} = φ(s_t, a_t)`.
    fn dynamics(&self, state: &Tensor, action: &Tensor) -> Result<Tensor>;
    /// `(c_s, g_s)` at step `t`: a scalar and `(stage_constraints,)` values.
    fn stage(&self, t: usize, state: &Tensor, action: &Tensor) -> Result<(Tensor, Tensor)>;
    /// `(c_f, g_f)`: a scalar and `(final_constraints,)` values.
    fn terminal(&self, state: &Tensor) -> Result<(Tensor, Tensor)>;
}

/// A stage's (or the final state's) values and derivatives at one point, in
/// `z = (s, a)` (`z = s` for the final state). The solver zeroes it before each call.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Expansion {
    /// The cost.
    pub cost: f64,
    /// `∇_z cost`.
    pub gradient: Vec<f64>,
    /// `∇²_z (cost + λ·g)`, row-major: the constraints' curvature weighted by the
    /// multipliers the call is given. First-order solvers do not read it.
    pub hessian: Vec<f64>,
    /// The constraint values `g` (met when `≤ 0`).
    pub constraints: Vec<f64>,
    /// `∂g/∂z`, row-major `(constraints, z)`.
    pub jacobian: Vec<f64>,
}

impl Expansion {
    /// Zeroed fields for a point of `width` components and `constraints` constraints.
    pub(super) fn sized(width: usize, constraints: usize) -> Self {
        Expansion {
            cost: 0.0,
            gradient: vec![0.0; width],
            hessian: vec![0.0; width * width],
            constraints: vec![0.0; constraints],
            jacobian: vec![0.0; constraints * width],
        }
    }

    pub(super) fn clear(&mut self) {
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

    /// `∇_z (cost + Σ_k λ_k g_k)` into `out`.
    pub(super) fn lagrangian_gradient(&self, lambda: &[f64], out: &mut [f64]) {
        out.copy_from_slice(&self.gradient);
        let w = out.len();
        for (k, lk) in lambda.iter().enumerate() {
            for (o, j) in out.iter_mut().zip(&self.jacobian[k * w..(k + 1) * w]) {
                *o += lk * j;
            }
        }
    }
}

/// A horizon problem on the host, in `f64`: `min c_f(s_T) + Σ_t c_s(t, s_t, a_t)` subject
/// to `g_s ≤ 0` on every step, `g_f(s_T) ≤ 0` and the model `s_{t+1} = φ(s_t, a_t)`.
/// Written once, it serves both receding-horizon policies: Algorithm 2's
/// [`HorizonPolicy`](super::HorizonPolicy) reads the gradients (through
/// [`step`](Self::step) and [`step_vjp`](Self::step_vjp)), the second-order
/// [`SqpPolicy`](super::SqpPolicy) the Jacobians and Hessians as well.
///
/// The model is given by its Jacobian ([`linearize`](Self::linearize)); a first-order
/// solver's products default to it. Where a vector–Jacobian product is cheaper than the
/// Jacobian (a network: one backward pass instead of `n`), override `step` and
/// `step_vjp` with it, as [`MlpDynamics`](super::MlpDynamics) allows.
///
/// ```
/// use suffice::control::{
///     ActionStep, ControlConfig, Expansion, HorizonPolicy, HostHorizonProblem, Policy, SqpConfig,
///     SqpPolicy,
/// };
/// /// s' = s + a; cost Σ (s − 1)² + 0.1 a², the final state weighted by 10.
/// struct Reach;
/// impl HostHorizonProblem for Reach {
///     fn state_dim(&self) -> usize { 1 }
///     fn stage_constraints(&self) -> usize { 0 }
///     fn final_constraints(&self) -> usize { 0 }
///     fn linearize(&mut self, _: usize, s: &[f64], a: &[f64], next: &mut [f64], jac: &mut [f64])
///         -> suffice::Result<()> {
///         next[0] = s[0] + a[0];
///         jac.copy_from_slice(&[1.0, 1.0]);
///         Ok(())
///     }
///     fn stage(&mut self, _: usize, s: &[f64], a: &[f64], _: &[f64], e: &mut Expansion)
///         -> suffice::Result<()> {
///         e.cost = (s[0] - 1.0).powi(2) + 0.1 * a[0] * a[0];
///         e.gradient.copy_from_slice(&[2.0 * (s[0] - 1.0), 0.2 * a[0]]);
///         e.hessian.copy_from_slice(&[2.0, 0.0, 0.0, 0.2]);
///         Ok(())
///     }
///     fn terminal(&mut self, s: &[f64], _: &[f64], e: &mut Expansion) -> suffice::Result<()> {
///         e.cost = 10.0 * (s[0] - 1.0).powi(2);
///         e.gradient[0] = 20.0 * (s[0] - 1.0);
///         e.hessian[0] = 20.0;
///         Ok(())
///     }
/// }
/// let bounds = (vec![-2.0], vec![2.0]);
/// let config = ControlConfig {
///     step: ActionStep::Gradient { lr: 0.02 },
///     iterations: 3000,
///     lower: bounds.0.clone(),
///     upper: bounds.1.clone(),
///     ..ControlConfig::default()
/// };
/// let sqp = SqpConfig { lower: bounds.0, upper: bounds.1, ..SqpConfig::default() };
/// let mut policies: Vec<Box<dyn Policy>> =
///     vec![Box::new(HorizonPolicy::new(config, 3)?), Box::new(SqpPolicy::new(sqp, 3)?)];
/// let first: Vec<f64> = policies
///     .iter_mut()
///     .map(|p| p.decide(&mut Reach, &[0.0], None))
///     .map(|d| d.map(|d| { assert!(d.status.converged(), "{:?}", d.status); d.action[0] }))
///     .collect::<suffice::Result<_>>()?;
/// assert!((first[0] - first[1]).abs() < 1e-5, "{first:?}");
/// # Ok::<(), suffice::Error>(())
/// ```
pub trait HostHorizonProblem {
    /// State width `n`.
    fn state_dim(&self) -> usize;
    /// Constraints per step (`g_s`).
    fn stage_constraints(&self) -> usize;
    /// Constraints on the final state (`g_f`).
    fn final_constraints(&self) -> usize;
    /// `s_{t+1} = φ(s_t, a_t)` into `next` and `[∂φ/∂s ∂φ/∂a]` (row-major
    /// `(n, n + d)`, every entry written) into `jac`; may keep what
    /// [`curvature`](Self::curvature) needs for this `t`.
    fn linearize(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()>;
    /// Adds `Σ_k p_k ∇²φ_k` (row-major `(n + d, n + d)`) at the point of the latest
    /// [`linearize`](Self::linearize) for this `t`. The default adds nothing: the
    /// second-order solver is then Gauss–Newton in the model (exact for piecewise-linear
    /// networks).
    fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        let _ = (t, p, hess);
        Ok(())
    }
    /// The model's step for a first-order solver: `s_{t+1}` into `next`, and into
    /// `jac` whatever [`step_vjp`](Self::step_vjp) will need for this `t` (the solver
    /// keeps one per step). The default is [`linearize`](Self::linearize), the Jacobian
    /// in `jac`; an override that keeps its own record may leave `jac` alone.
    fn step(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut Vec<f64>,
    ) -> Result<()> {
        jac.resize(next.len() * (state.len() + action.len()), 0.0);
        self.linearize(t, state, action, next, jac)
    }
    /// Adds `(∂φ/∂s)ᵀ p` to `gs` and `(∂φ/∂a)ᵀ p` to `ga` at the point of the latest
    /// [`step`](Self::step) for this `t`, whose `jac` is passed back. The default is the
    /// product with that Jacobian.
    fn step_vjp(
        &mut self,
        t: usize,
        p: &[f64],
        jac: &[f64],
        gs: &mut [f64],
        ga: &mut [f64],
    ) -> Result<()> {
        let _ = t;
        jacobian_product(p, jac, gs, ga)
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

/// Adds `Jᵀ p` to `(gs, ga)` for a Jacobian `J` (row-major `(n, n + d)`, `n = p.len()`):
/// [`HostHorizonProblem::step_vjp`]'s default, for an override that uses it for some of
/// its models.
pub fn jacobian_product(p: &[f64], jac: &[f64], gs: &mut [f64], ga: &mut [f64]) -> Result<()> {
    let (n, w) = (p.len(), gs.len() + ga.len());
    if n == 0 {
        return Ok(());
    }
    if jac.len() != n * w {
        return Err(Error::Shape {
            context: "the model's Jacobian".into(),
            reason: format!("{} values for ({n}, {w})", jac.len()),
        });
    }
    for (j, g) in gs.iter_mut().chain(ga.iter_mut()).enumerate() {
        // Σ_i p_i ∂φ_i/∂z_j, summed from the first row on.
        let mut s = jac[j] * p[0];
        for i in 1..n {
            s += jac[i * w + j] * p[i];
        }
        *g += s;
    }
    Ok(())
}
