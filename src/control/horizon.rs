//! Model-predictive control over a horizon (the paper's Section IV):
//!
//! `min_{a_0..a_{T-1}} c_f(s_T) + Σ_t c_s(t, s_t, a_t)` subject to `g_s(t, s_t, a_t) ≤ 0`,
//! `g_f(s_T) ≤ 0`, `s_{t+1} = φ(s_t, a_t)` and the action bounds, solved by Algorithm 2 over
//! the stacked actions with one multiplier per constraint and step, then applied one action
//! at a time: [`HorizonPolicy`] keeps the last solution and starts the next decision from it
//! shifted by one step.
//!
//! Two ways to give the problem: [`HorizonProblem`] with candle tensors (any model, the
//! gradient by autograd through the rolled-out model, [`HorizonPolicy::decide_autograd`]),
//! or [`HostHorizonProblem`] on the host with the model's vector–Jacobian products (the
//! fast path, [`Policy::decide`]; for example a [`HostMlp`](crate::model::HostMlp) through
//! [`MlpDynamics`](super::MlpDynamics)).

use super::decision::{HorizonDecision, HostDecision, Policy};
use super::problem::{ActionProblem, HorizonProblem, HostActionProblem, HostHorizonProblem};
use super::{ActionSolver, ControlConfig};
use crate::error::{Error, Result};
use candle_core::Tensor;

/// Receding-horizon control with Algorithm 2: the solver, the horizon and the warm start.
///
/// ```
/// use suffice::control::{
///     ActionStep, ControlConfig, HorizonPolicy, JetDynamics, Policy, Tracking, TrackingCost,
/// };
/// use suffice::model::{Activation, HostLayer, HostMlp};
/// // s' = s + 0.1 a through a one-layer "network" (linear, no hidden layer).
/// let layer = HostLayer { weight: vec![1.0f32, 0.1], bias: vec![0.0], n_in: 2, n_out: 1 };
/// let net = HostMlp::from_weights(&[layer], &[], Activation::Tanh)?;
/// use suffice::model::JetMlp;
/// let cost = TrackingCost {
///     reference: vec![1.0],
///     state_weight: vec![1.0],
///     action_weight: vec![0.01],
///     final_weight: vec![10.0],
///     ..TrackingCost::default()
/// };
/// let mut problem = Tracking::new(cost, JetDynamics::next_state(JetMlp::from_host(&net)), 1)?;
/// let config = ControlConfig {
///     step: ActionStep::Adam { lr: 0.2 },
///     iterations: 2000,
///     stop_when_solved: true,
///     lower: vec![-2.0],
///     upper: vec![2.0],
///     ..ControlConfig::default()
/// };
/// let mut policy = HorizonPolicy::new(config, 10)?;
/// let d = policy.decide(&mut problem, &[0.0], None)?;
/// assert!(d.status.converged(), "{:?}", d.status);
/// assert_eq!(d.plan.len(), 10);
/// assert!(d.action[0] > 0.0); // it pushes the state towards 1
/// // The next decision starts from this plan, shifted by a step.
/// let again = policy.decide(&mut problem, &[0.05], None)?;
/// assert!(again.iterations <= d.iterations, "{} {}", again.iterations, d.iterations);
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct HorizonPolicy {
    solver: ActionSolver,
    warm: super::warm::Warm,
}

impl HorizonPolicy {
    /// A policy over `horizon` steps; `config`'s bounds are per step (one per action
    /// component) and hold at every step.
    pub fn new(config: ControlConfig, horizon: usize) -> Result<Self> {
        config.check()?;
        if horizon == 0 {
            return Err(Error::invalid("horizon", "must be at least 1"));
        }
        let width = config.lower.len();
        let repeat = |b: &[f64]| b.repeat(horizon);
        let stacked = ControlConfig {
            lower: repeat(&config.lower),
            upper: repeat(&config.upper),
            ..config
        };
        Ok(HorizonPolicy {
            solver: ActionSolver::new(stacked)?,
            warm: super::warm::Warm::new(horizon, width),
        })
    }

    /// The solver over the stacked actions.
    pub fn solver(&self) -> &ActionSolver {
        &self.solver
    }

    /// The next decision's starting plan and multipliers: the last solution moved one step
    /// on, its last step repeated. `None` before the first decision.
    pub fn warm_start(&self, stage_constraints: usize) -> Option<(Vec<f64>, Vec<f64>)> {
        self.warm.shifted(stage_constraints)
    }

    fn start(
        &self,
        guess: Option<&[f64]>,
        m_s: usize,
        m_f: usize,
    ) -> Result<(Vec<f64>, Option<Vec<f64>>)> {
        let c = self.solver.config();
        let d = self.warm.width;
        self.warm
            .start(guess, (m_s, m_f), (&c.lower[..d], &c.upper[..d]))
    }

    fn finish(&mut self, d: HostDecision) -> HorizonDecision {
        self.warm.keep(&d.action, &d.lambda);
        HorizonDecision {
            action: d.action[..self.warm.width].to_vec(),
            plan: d.action,
            lambda: d.lambda,
            iterations: d.iterations,
            cost: d.cost,
            constraints: d.constraints,
            status: d.status,
        }
    }

    /// One decision from `state` (`(1, n)`) through autograd, for a model only candle
    /// can differentiate; `guess` as in [`Policy::decide`].
    pub fn decide_autograd(
        &mut self,
        problem: &dyn HorizonProblem,
        state: &Tensor,
        guess: Option<&[f64]>,
    ) -> Result<HorizonDecision> {
        let (m_s, m_f) = (problem.stage_constraints(), problem.final_constraints());
        if state.rank() != 2 || state.dim(0)? != 1 {
            return Err(Error::Shape {
                context: "horizon state".into(),
                reason: format!("expected one state as (1, n), got {:?}", state.dims()),
            });
        }
        if let Some(i) = crate::transfer::first_non_finite(state)? {
            return Err(Error::invalid(
                format!("state[{i}]"),
                "the state to decide from must be finite",
            ));
        }
        let (plan, lambda) = self.start(guess, m_s, m_f)?;
        let like = state;
        let a0 = crate::transfer::from_host(&plan, (1, plan.len()), like)?;
        let l0 = lambda
            .map(|l| crate::transfer::from_host(&l, (1, l.len()), like))
            .transpose()?;
        let rolled = Rollout {
            problem,
            state,
            horizon: self.warm.horizon,
            width: self.warm.width,
        };
        let d = self.solver.solve(&rolled, &a0, l0.as_ref())?;
        let status = d
            .status
            .first()
            .cloned()
            .ok_or_else(|| Error::invalid("horizon", "no decision was made"))?;
        Ok(self.finish(HostDecision {
            action: crate::transfer::to_host(&d.action)?,
            lambda: crate::transfer::to_host(&d.lambda)?,
            iterations: d.iterations,
            cost: d.cost.first().copied().unwrap_or(f64::NAN),
            constraints: d.constraints,
            status,
        }))
    }
}

/// Algorithm 2 over the plan, the problem giving its own gradients.
impl Policy for HorizonPolicy {
    fn horizon(&self) -> usize {
        self.warm.horizon
    }

    fn reset(&mut self) {
        self.warm.reset();
    }

    fn decide(
        &mut self,
        problem: &mut dyn HostHorizonProblem,
        state: &[f64],
        guess: Option<&[f64]>,
    ) -> Result<HorizonDecision> {
        let (m_s, m_f) = (problem.stage_constraints(), problem.final_constraints());
        let (plan, lambda) = self.start(guess, m_s, m_f)?;
        let mut rolled = super::horizon_host::HostRollout::new(
            problem,
            state,
            self.warm.horizon,
            self.warm.width,
        )?;
        let d = self
            .solver
            .solve_host(&mut rolled, &plan, lambda.as_deref())?;
        Ok(self.finish(d))
    }
}

/// The rolled-out Lagrangian `c_f + Σ c_s + λ·g` of `plan` (`T × d`) from `state` at
/// multipliers `lambda` (laid out as [`HorizonDecision::lambda`]), on the host:
/// `(cost, constraint values, ∇_plan)`.
pub fn host_lagrangian(
    problem: &mut dyn HostHorizonProblem,
    state: &[f64],
    horizon: usize,
    plan: &[f64],
    lambda: &[f64],
) -> Result<(f64, Vec<f64>, Vec<f64>)> {
    if horizon == 0 || !plan.len().is_multiple_of(horizon) {
        return Err(Error::Shape {
            context: "horizon plan".into(),
            reason: format!("{} values for {horizon} steps", plan.len()),
        });
    }
    let mut rolled =
        super::horizon_host::HostRollout::new(problem, state, horizon, plan.len() / horizon)?;
    let mut grad = vec![0.0; plan.len()];
    let (cost, g) = rolled.evaluate(plan, lambda, &mut grad)?;
    Ok((cost, g, grad))
}

/// The horizon problem as one decision over the stacked actions `(1, T·d)`.
struct Rollout<'a> {
    problem: &'a dyn HorizonProblem,
    state: &'a Tensor,
    horizon: usize,
    width: usize,
}

impl ActionProblem for Rollout<'_> {
    fn num_constraints(&self) -> usize {
        self.horizon * self.problem.stage_constraints() + self.problem.final_constraints()
    }

    fn evaluate(&self, action: &Tensor) -> Result<(Tensor, Tensor)> {
        let mut s = self.state.clone();
        let mut cost: Option<Tensor> = None;
        let mut g = Vec::with_capacity(self.horizon + 1);
        let add = |c: Option<Tensor>, x: Tensor| -> Result<Option<Tensor>> {
            let x = x.flatten_all()?;
            Ok(Some(match c {
                Some(c) => (c + x)?,
                None => x,
            }))
        };
        for t in 0..self.horizon {
            let a = action.narrow(1, t * self.width, self.width)?;
            let (c, gs) = self.problem.stage(t, &s, &a)?;
            cost = add(cost, c)?;
            g.push(gs.flatten_all()?);
            s = self.problem.dynamics(&s, &a)?;
        }
        let (c, gf) = self.problem.terminal(&s)?;
        cost = add(cost, c)?;
        g.push(gf.flatten_all()?);
        let cost = cost.ok_or_else(|| Error::invalid("horizon", "no cost"))?;
        if cost.elem_count() != 1 {
            return Err(Error::Shape {
                context: "horizon cost".into(),
                reason: format!(
                    "stage and final costs must be scalars, got {} values",
                    cost.elem_count()
                ),
            });
        }
        let g = Tensor::cat(&g, 0)?;
        let m = self.num_constraints();
        if g.elem_count() != m {
            return Err(Error::Shape {
                context: "horizon constraints".into(),
                reason: format!("{} values for {m} (T × stage + final)", g.elem_count()),
            });
        }
        Ok((cost.reshape(1)?, g.reshape((1, m))?))
    }
}
