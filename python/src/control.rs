//! Receding-horizon control over a trained model, its problem declared by keyword (the
//! core's `control::Tracking`): `SqpPolicy` (second order) and `HorizonPolicy`
//! (Algorithm 2's primal-dual iterations, the paper's controller), both through the one
//! host problem the core's policies share; decisions from a simulation loop, each with
//! its plan and its KKT status.

use crate::callback::Costed;
use crate::convert::json;
use crate::model::Model;
use crate::{SufficeError, error};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use suffice::control::{
    ActionStep, ControlConfig, JetDynamics, Policy, SqpConfig, Tracking, TrackingCost,
};
use suffice::model::JetMlp;

fn bound(v: Option<Vec<f64>>) -> Vec<f64> {
    v.unwrap_or_default()
}

/// Callable stage and final costs, each optional.
type Costs = (Option<Py<PyAny>>, Option<Py<PyAny>>);

/// The tracking problem through `model` (its next state, or its change with
/// `increment`), checked against the model's widths, with the callables' costs added;
/// with the state's width.
fn tracking(
    model: &Model,
    lower: &[f64],
    cost: TrackingCost,
    (stage, terminal): Costs,
    increment: bool,
    smoothing: Option<f64>,
) -> PyResult<(Costed, usize)> {
    let (ns, na, nt) = model.widths();
    if nt != ns {
        return Err(SufficeError::new_err(format!(
            "model: predicts {nt} values for a state of {ns}: a controller needs the next \
         state (or its change, increment=True)"
        )));
    }
    if lower.len() != na {
        return Err(SufficeError::new_err(format!(
            "lower: the model's actions have {na} components, got {} bounds",
            lower.len()
        )));
    }
    let mut net = JetMlp::from_host(&model.host()?);
    if let Some(tau) = smoothing {
        net = net.smoothed(tau).map_err(error)?;
    }
    let dynamics = if increment {
        JetDynamics::increment(net)
    } else {
        JetDynamics::next_state(net)
    };
    if cost.reference.len() != ns {
        return Err(SufficeError::new_err(format!(
            "reference: the model's state has {ns} components, got {}",
            cost.reference.len()
        )));
    }
    let problem = Tracking::new(cost, dynamics, na).map_err(error)?;
    Ok((Costed::new(problem, stage, terminal), ns))
}

/// A policy and the problem it solves, as both classes hold them.
struct Controller<P> {
    policy: P,
    problem: Costed,
    state_dim: usize,
}

/// A cost keyword: a callable, or an error naming it.
fn callable(name: &str, f: Option<Bound<'_, PyAny>>) -> PyResult<Option<Py<PyAny>>> {
    match f {
        Some(f) if !f.is_callable() => Err(SufficeError::new_err(format!(
            "{name}: expected a callable, got {}",
            f.get_type().name()?
        ))),
        f => Ok(f.map(Bound::unbind)),
    }
}

impl<P: Policy + Send> Controller<P> {
    /// One decision as a dict; `state` checked against the model's width.
    fn decide<'py>(
        &mut self,
        py: Python<'py>,
        state: Vec<f64>,
        guess: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        if state.len() != self.state_dim {
            return Err(SufficeError::new_err(format!(
                "state: expected {} values, got {}",
                self.state_dim,
                state.len()
            )));
        }
        let (policy, problem) = (&mut self.policy, &mut self.problem);
        let d = py.detach(|| policy.decide(problem, &state, guess.as_deref()));
        // A cost's own exception, as it was raised, rather than the solver's account.
        if let Some(e) = self.problem.failure.take() {
            return Err(e);
        }
        let d = d.map_err(error)?;
        let status =
            serde_json::to_value(&d.status).map_err(|e| SufficeError::new_err(e.to_string()))?;
        let out = PyDict::new(py);
        out.set_item("action", d.action)?;
        out.set_item("plan", d.plan)?;
        out.set_item("lambda", d.lambda)?;
        out.set_item("cost", d.cost)?;
        out.set_item("constraints", d.constraints)?;
        out.set_item("iterations", d.iterations)?;
        out.set_item("status", json(py, &status)?)?;
        Ok(out)
    }

    /// Seconds per cold-started decision (`reset`, then `decide`), over `calls` calls
    /// timed inside Rust: the benchmark's other side.
    fn time_decide(&mut self, state: Vec<f64>, calls: usize) -> PyResult<f64> {
        let calls = calls.max(1);
        let start = std::time::Instant::now();
        for _ in 0..calls {
            self.policy.reset();
            let d = self.policy.decide(&mut self.problem, &state, None);
            if let Some(e) = self.problem.failure.take() {
                return Err(e);
            }
            std::hint::black_box(d.map_err(error)?);
        }
        Ok(start.elapsed().as_secs_f64() / calls as f64)
    }
}

/// The declarative problem's keywords, as both constructors take them.
#[allow(clippy::too_many_arguments)]
fn cost(
    reference: Vec<f64>,
    state_weight: Vec<f64>,
    action_weight: Vec<f64>,
    final_weight: Vec<f64>,
    state_lower: Option<Vec<f64>>,
    state_upper: Option<Vec<f64>>,
    linear: Option<Vec<Vec<f64>>>,
    linear_bound: Option<Vec<f64>>,
    final_lower: Option<Vec<f64>>,
    final_upper: Option<Vec<f64>>,
) -> TrackingCost {
    TrackingCost {
        reference,
        state_weight,
        action_weight,
        final_weight,
        state_lower: bound(state_lower),
        state_upper: bound(state_upper),
        linear: linear.unwrap_or_default(),
        linear_bound: bound(linear_bound),
        final_lower: bound(final_lower),
        final_upper: bound(final_upper),
    }
}

/// `SqpPolicy(model, horizon, lower, upper, reference, state_weight, action_weight,
/// final_weight, …)`: SQP over the plan through `model`, to a KKT residual of `kkt_tol`.
#[pyclass(module = "suffice._native")]
pub struct SqpPolicy(Controller<suffice::control::SqpPolicy>);

#[pymethods]
impl SqpPolicy {
    #[new]
    #[pyo3(signature = (model, horizon, lower, upper, *, reference, state_weight, action_weight, final_weight, state_lower=None, state_upper=None, linear=None, linear_bound=None, final_lower=None, final_upper=None, increment=false, smoothing=None, iterations=50, kkt_tol=1e-6, stage_cost=None, final_cost=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &Model,
        horizon: usize,
        lower: Vec<f64>,
        upper: Vec<f64>,
        reference: Vec<f64>,
        state_weight: Vec<f64>,
        action_weight: Vec<f64>,
        final_weight: Vec<f64>,
        state_lower: Option<Vec<f64>>,
        state_upper: Option<Vec<f64>>,
        linear: Option<Vec<Vec<f64>>>,
        linear_bound: Option<Vec<f64>>,
        final_lower: Option<Vec<f64>>,
        final_upper: Option<Vec<f64>>,
        increment: bool,
        smoothing: Option<f64>,
        iterations: usize,
        kkt_tol: f64,
        stage_cost: Option<Bound<'_, PyAny>>,
        final_cost: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let cost = cost(
            reference,
            state_weight,
            action_weight,
            final_weight,
            state_lower,
            state_upper,
            linear,
            linear_bound,
            final_lower,
            final_upper,
        );
        let costs = (
            callable("stage_cost", stage_cost)?,
            callable("final_cost", final_cost)?,
        );
        let (problem, state_dim) = tracking(model, &lower, cost, costs, increment, smoothing)?;
        let config = SqpConfig {
            iterations,
            kkt_tol,
            lower,
            upper,
            ..SqpConfig::default()
        };
        let policy = suffice::control::SqpPolicy::new(config, horizon).map_err(error)?;
        Ok(SqpPolicy(Controller {
            policy,
            problem,
            state_dim,
        }))
    }

    /// One decision from `state` (a sequence of floats): `{"action", "plan", "lambda",
    /// "cost", "constraints", "iterations", "status"}`, the status with `outcome`
    /// (`converged`, `iteration_cap`, `stalled`, `oscillating`, `infeasible`), `kkt` (its
    /// four parts) and `unreachable`. The next decision starts from this plan shifted.
    #[pyo3(signature = (state, guess=None))]
    fn decide<'py>(
        &mut self,
        py: Python<'py>,
        state: Vec<f64>,
        guess: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.0.decide(py, state, guess)
    }

    /// For the overhead benchmark (`benches/baseline/python_overhead.py`).
    fn _time_decide(&mut self, state: Vec<f64>, calls: usize) -> PyResult<f64> {
        self.0.time_decide(state, calls)
    }

    /// Forgets the warm start (a new episode).
    fn reset(&mut self) {
        self.0.policy.reset();
    }

    /// `T`, the horizon in steps.
    #[getter]
    fn horizon(&self) -> usize {
        self.0.policy.horizon()
    }
}

/// `HorizonPolicy(model, horizon, lower, upper, reference, …)`: Algorithm 2 over the
/// plan through `model` (projected primal steps on the actions, dual ascent on the
/// constraints' multipliers), the paper's controller; its problem as `SqpPolicy`'s.
#[pyclass(module = "suffice._native")]
pub struct HorizonPolicy(Controller<suffice::control::HorizonPolicy>);

#[pymethods]
impl HorizonPolicy {
    #[new]
    #[pyo3(signature = (model, horizon, lower, upper, *, reference, state_weight, action_weight, final_weight, state_lower=None, state_upper=None, linear=None, linear_bound=None, final_lower=None, final_upper=None, increment=false, smoothing=None, step="adam", lr=0.05, dual_lr=0.5, iterations=100, kkt_tol=1e-6, stop_when_solved=false, stage_cost=None, final_cost=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &Model,
        horizon: usize,
        lower: Vec<f64>,
        upper: Vec<f64>,
        reference: Vec<f64>,
        state_weight: Vec<f64>,
        action_weight: Vec<f64>,
        final_weight: Vec<f64>,
        state_lower: Option<Vec<f64>>,
        state_upper: Option<Vec<f64>>,
        linear: Option<Vec<Vec<f64>>>,
        linear_bound: Option<Vec<f64>>,
        final_lower: Option<Vec<f64>>,
        final_upper: Option<Vec<f64>>,
        increment: bool,
        smoothing: Option<f64>,
        step: &str,
        lr: f64,
        dual_lr: f64,
        iterations: usize,
        kkt_tol: f64,
        stop_when_solved: bool,
        stage_cost: Option<Bound<'_, PyAny>>,
        final_cost: Option<Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let step = match step {
            "adam" => ActionStep::Adam { lr },
            "gradient" => ActionStep::Gradient { lr },
            other => {
                return Err(SufficeError::new_err(format!(
                    "step: `{other}` is neither \"adam\" nor \"gradient\""
                )));
            }
        };
        let cost = cost(
            reference,
            state_weight,
            action_weight,
            final_weight,
            state_lower,
            state_upper,
            linear,
            linear_bound,
            final_lower,
            final_upper,
        );
        let costs = (
            callable("stage_cost", stage_cost)?,
            callable("final_cost", final_cost)?,
        );
        let (problem, state_dim) = tracking(model, &lower, cost, costs, increment, smoothing)?;
        let config = ControlConfig {
            step,
            dual_lr,
            iterations,
            kkt_tol,
            stop_when_solved,
            lower,
            upper,
            ..ControlConfig::default()
        };
        let policy = suffice::control::HorizonPolicy::new(config, horizon).map_err(error)?;
        Ok(HorizonPolicy(Controller {
            policy,
            problem,
            state_dim,
        }))
    }

    /// One decision from `state`, as `SqpPolicy.decide` gives it.
    #[pyo3(signature = (state, guess=None))]
    fn decide<'py>(
        &mut self,
        py: Python<'py>,
        state: Vec<f64>,
        guess: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.0.decide(py, state, guess)
    }

    /// Forgets the warm start (a new episode).
    fn reset(&mut self) {
        self.0.policy.reset();
    }

    /// `T`, the horizon in steps.
    #[getter]
    fn horizon(&self) -> usize {
        self.0.policy.horizon()
    }
}

/// `ActionSolver(model, lower, upper, reference, weight, action_weight, …)`: the paper's
/// one-step controller, Algorithm 2 on `min_a Σ weight (φ(s, a) − reference)² +
/// Σ action_weight a²` subject to `lower ≤ a ≤ upper` and, when given, `state_lower ≤
/// φ(s, a) ≤ state_upper` on the predicted next state: `HorizonPolicy`'s iterations at a
/// horizon of one step, the next state its final state.
#[pyclass(module = "suffice._native")]
pub struct ActionSolver(Controller<suffice::control::HorizonPolicy>);

#[pymethods]
impl ActionSolver {
    #[new]
    #[pyo3(signature = (model, lower, upper, *, reference, weight, action_weight, state_lower=None, state_upper=None, increment=false, smoothing=None, step="adam", lr=0.05, dual_lr=0.5, iterations=100, kkt_tol=1e-6, stop_when_solved=false))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        model: &Model,
        lower: Vec<f64>,
        upper: Vec<f64>,
        reference: Vec<f64>,
        weight: Vec<f64>,
        action_weight: Vec<f64>,
        state_lower: Option<Vec<f64>>,
        state_upper: Option<Vec<f64>>,
        increment: bool,
        smoothing: Option<f64>,
        step: &str,
        lr: f64,
        dual_lr: f64,
        iterations: usize,
        kkt_tol: f64,
        stop_when_solved: bool,
    ) -> PyResult<Self> {
        // One side given: the other unbounded.
        let open = |v: &Option<Vec<f64>>, inf: f64| v.as_ref().map(|v| vec![inf; v.len()]);
        let (state_lower, state_upper) = match (state_lower, state_upper) {
            (None, Some(u)) => (open(&Some(u.clone()), f64::NEG_INFINITY), Some(u)),
            (Some(l), None) => (Some(l.clone()), open(&Some(l), f64::INFINITY)),
            both => both,
        };
        let policy = HorizonPolicy::new(
            model,
            1,
            lower,
            upper,
            reference,
            vec![0.0; weight.len()],
            action_weight,
            weight,
            None,
            None,
            None,
            None,
            state_lower,
            state_upper,
            increment,
            smoothing,
            step,
            lr,
            dual_lr,
            iterations,
            kkt_tol,
            stop_when_solved,
            None,
            None,
        )?;
        Ok(ActionSolver(policy.0))
    }

    /// One decision from `state`, as `HorizonPolicy.decide` gives it (its `plan` one
    /// action long, `constraints` those on the predicted next state).
    #[pyo3(signature = (state, guess=None))]
    fn decide<'py>(
        &mut self,
        py: Python<'py>,
        state: Vec<f64>,
        guess: Option<Vec<f64>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        self.0.decide(py, state, guess)
    }

    /// Forgets the warm start (a new episode).
    fn reset(&mut self) {
        self.0.policy.reset();
    }
}
