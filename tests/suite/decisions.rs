//! Every decision says whether it is solved (#21): the KKT residual at what it returns,
//! and what ended it: converged, the iteration cap, stalled, a cycle, or a constraint no
//! action can meet.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use suffice::control::{
    ActionProblem, ActionSolver, ActionStep, ControlConfig, Expansion, HorizonPolicy,
    HostActionProblem, HostHorizonProblem, Outcome,
};
use suffice::prelude::*;

/// `min (a − 2)²  s.t.  a − 1 ≤ 0` on `[−5, 5]` (solution `a = 1`, `λ = 2`), and with
/// `stuck` a second constraint `0.3 ≤ 0` that no action changes.
struct Quad {
    stuck: bool,
}

impl HostActionProblem for Quad {
    fn num_constraints(&self) -> usize {
        1 + self.stuck as usize
    }
    fn evaluate(&mut self, a: &[f64], lambda: &[f64], grad: &mut [f64]) -> Result<(f64, Vec<f64>)> {
        grad[0] += 2.0 * (a[0] - 2.0) + lambda[0];
        let mut g = vec![a[0] - 1.0];
        if self.stuck {
            g.push(0.3);
        }
        Ok(((a[0] - 2.0).powi(2), g))
    }
}

impl ActionProblem for Quad {
    fn num_constraints(&self) -> usize {
        1 + self.stuck as usize
    }
    fn evaluate(&self, a: &Tensor) -> Result<(Tensor, Tensor)> {
        let cost = (a - 2.0)?.sqr()?.sum(1)?;
        let g = (a - 1.0)?;
        if self.stuck {
            let constant = Tensor::full(0.3f64, (a.dim(0)?, 1), a.device())?;
            return Ok((cost, Tensor::cat(&[&g, &constant], 1)?));
        }
        Ok((cost, g))
    }
}

fn config(iterations: usize) -> ControlConfig {
    ControlConfig {
        step: ActionStep::Gradient { lr: 0.1 },
        dual_lr: 0.5,
        iterations,
        lower: vec![-5.0],
        upper: vec![5.0],
        ..ControlConfig::default()
    }
}

#[test]
fn a_solved_decision_says_so_and_an_unsolved_one_does_not() {
    let solver = ActionSolver::new(config(2000)).unwrap();
    let d = solver
        .solve_host(&mut Quad { stuck: false }, &[0.0], None)
        .unwrap();
    assert!((d.action[0] - 1.0).abs() < 1e-6 && (d.lambda[0] - 2.0).abs() < 1e-5);
    assert_eq!(d.status.outcome, Outcome::Converged, "{:?}", d.status);
    assert!(d.status.kkt.max() <= 1e-6);
    let few = ActionSolver::new(config(5)).unwrap();
    let d = few
        .solve_host(&mut Quad { stuck: false }, &[0.0], None)
        .unwrap();
    assert_eq!(d.status.outcome, Outcome::IterationCap);
    assert!(d.status.kkt.max() > 1e-3, "{:?}", d.status.kkt);
    // Stopped by `tol` before the KKT tolerance: stalled, not converged.
    let early = ActionSolver::new(ControlConfig {
        tol: 0.5,
        ..config(2000)
    })
    .unwrap();
    let d = early
        .solve_host(&mut Quad { stuck: false }, &[0.0], None)
        .unwrap();
    assert_eq!(d.status.outcome, Outcome::Stalled, "{:?}", d.status);
}

#[test]
fn the_tensor_path_reports_each_rows_status() {
    let solver = ActionSolver::new(config(2000)).unwrap();
    let start = Tensor::new(&[[0.0f64], [4.0]], &Device::Cpu).unwrap();
    let d = solver.solve(&Quad { stuck: false }, &start, None).unwrap();
    assert_eq!(d.status.len(), 2);
    for s in &d.status {
        assert_eq!(s.outcome, Outcome::Converged, "{s:?}");
    }
    let few = ActionSolver::new(config(5)).unwrap();
    let d = few.solve(&Quad { stuck: false }, &start, None).unwrap();
    assert!(d.status.iter().all(|s| s.outcome == Outcome::IterationCap));
}

#[test]
fn a_constraint_no_action_changes_is_reported_and_its_multiplier_kept_at_zero() {
    let solver = ActionSolver::new(config(2000)).unwrap();
    let d = solver
        .solve_host(&mut Quad { stuck: true }, &[0.0], None)
        .unwrap();
    assert_eq!(d.status.outcome, Outcome::Infeasible);
    assert_eq!(d.status.unreachable, vec![1]);
    assert_eq!(d.lambda[1], 0.0);
    // The other constraint is still solved for.
    assert!((d.action[0] - 1.0).abs() < 1e-6);
}

/// `s' = s + a`, stage cost `s² + a²`, stage constraint `s − 0.5 ≤ 0`: at `t = 0` it is on
/// the given state, which no action changes.
struct Integrator;

impl HostHorizonProblem for Integrator {
    fn state_dim(&self) -> usize {
        1
    }
    fn stage_constraints(&self) -> usize {
        1
    }
    fn final_constraints(&self) -> usize {
        0
    }
    fn linearize(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        next[0] = s[0] + a[0];
        jac.copy_from_slice(&[1.0, 1.0]);
        Ok(())
    }
    fn stage(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        _: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        e.cost = s[0] * s[0] + a[0] * a[0];
        e.gradient.copy_from_slice(&[2.0 * s[0], 2.0 * a[0]]);
        e.hessian.copy_from_slice(&[2.0, 0.0, 0.0, 2.0]);
        e.constraints[0] = s[0] - 0.5;
        e.jacobian.copy_from_slice(&[1.0, 0.0]);
        Ok(())
    }
    fn terminal(&mut self, s: &[f64], _: &[f64], e: &mut Expansion) -> Result<()> {
        e.cost = s[0] * s[0];
        e.gradient[0] = 2.0 * s[0];
        e.hessian[0] = 2.0;
        Ok(())
    }
}

#[test]
fn a_constraint_on_the_given_state_does_not_grow_from_decision_to_decision() {
    let mut policy = HorizonPolicy::new(config(300), 5).unwrap();
    for _ in 0..3 {
        let d = policy.decide(&mut Integrator, &[0.9], None).unwrap();
        assert_eq!(d.status.unreachable, vec![0], "{:?}", d.status);
        assert_eq!(d.status.outcome, Outcome::Infeasible);
        assert_eq!(d.lambda[0], 0.0);
    }
}

#[test]
fn a_non_finite_or_misshapen_state_is_an_error_that_names_it() {
    let mut policy = HorizonPolicy::new(config(10), 5).unwrap();
    let err = policy
        .decide(&mut Integrator, &[f64::NAN], None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("state[0]"), "{err}");
    let err = policy
        .decide(&mut Integrator, &[0.1, 0.2], None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("horizon state"), "{err}");
}

#[test]
fn control_config_has_defaults_that_check() {
    let c = ControlConfig {
        lower: vec![-1.0],
        upper: vec![1.0],
        ..ControlConfig::default()
    };
    assert!(ActionSolver::new(c).is_ok());
    assert!(
        ActionSolver::new(ControlConfig {
            kkt_tol: -1.0,
            ..ControlConfig::default()
        })
        .is_err()
    );
}

#[test]
fn a_host_network_from_raw_weights_is_the_one_from_the_mlp() {
    use suffice::model::{HostLayer, HostMlp};
    for activation in [Activation::Prelu, Activation::Tanh] {
        let vm = candle_nn::VarMap::new();
        let cfg = MlpConfig {
            input: 3,
            hidden: vec![8, 8],
            output: 2,
            activation,
        };
        let net = Mlp::seeded(&cfg, &vm, "net", 4, &Device::Cpu).unwrap();
        let f64s = |t: &Tensor| -> Vec<f64> {
            t.to_dtype(candle_core::DType::F64)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let layers: Vec<HostLayer<f64>> = net
            .layers()
            .iter()
            .map(|l| {
                let (n_out, n_in) = l.weight().dims2().unwrap();
                HostLayer {
                    weight: f64s(l.weight()),
                    bias: f64s(l.bias().unwrap()),
                    n_in,
                    n_out,
                }
            })
            .collect();
        let slopes: Vec<Vec<f64>> = net.slopes().iter().map(f64s).collect();
        let mut raw = HostMlp::from_weights(&layers, &slopes, activation).unwrap();
        let mut from = HostMlp::from_mlp(&net).unwrap();
        let x = [0.3f32, -0.2, 0.7];
        assert_eq!(raw.forward(&x).unwrap(), from.forward(&x).unwrap());
        // Widths that do not chain, and a NaN, are named.
        let mut broken = layers.clone();
        broken[1].n_in = 7;
        let err = HostMlp::from_weights(&broken, &slopes, activation).unwrap_err();
        assert!(err.to_string().contains("layers[1]"), "{err}");
        let mut nan = layers.clone();
        nan[0].bias[0] = f64::NAN;
        let err = HostMlp::from_weights(&nan, &slopes, activation).unwrap_err();
        assert!(err.to_string().contains("layers[0]"), "{err}");
    }
}

#[test]
fn a_decision_can_stop_as_soon_as_it_is_solved() {
    let full = ActionSolver::new(config(2000)).unwrap();
    let all = full
        .solve_host(&mut Quad { stuck: false }, &[0.0], None)
        .unwrap();
    let early = ActionSolver::new(ControlConfig {
        stop_when_solved: true,
        ..config(2000)
    })
    .unwrap();
    let d = early
        .solve_host(&mut Quad { stuck: false }, &[0.0], None)
        .unwrap();
    assert_eq!(d.status.outcome, Outcome::Converged, "{:?}", d.status);
    assert!(
        d.iterations < all.iterations,
        "{} vs {}",
        d.iterations,
        all.iterations
    );
    assert!((d.action[0] - 1.0).abs() < 1e-5 && (d.lambda[0] - 2.0).abs() < 1e-4);
}

#[test]
fn a_dual_step_too_large_to_settle_is_reported_as_a_cycle() {
    // At this dual step the iterates cycle through five (a, λ) pairs for good.
    let s = ActionSolver::new(ControlConfig {
        dual_lr: 5.0,
        step: ActionStep::Gradient { lr: 0.5 },
        ..config(400)
    })
    .unwrap();
    let d = s
        .solve_host(&mut Quad { stuck: false }, &[0.0], None)
        .unwrap();
    assert_eq!(d.status.outcome, Outcome::Oscillating, "{:?}", d.status);
    let start = Tensor::new(&[[0.0f64]], &Device::Cpu).unwrap();
    let d = s.solve(&Quad { stuck: false }, &start, None).unwrap();
    assert_eq!(d.status[0].outcome, Outcome::Oscillating, "{:?}", d.status);
}

#[test]
fn the_tensor_path_finds_unreachable_constraints_and_stops_when_solved() {
    let solver = ActionSolver::new(config(2000)).unwrap();
    let start = Tensor::new(&[[0.0f64], [4.0]], &Device::Cpu).unwrap();
    let d = solver.solve(&Quad { stuck: true }, &start, None).unwrap();
    for s in &d.status {
        assert_eq!(s.outcome, Outcome::Infeasible, "{s:?}");
        assert_eq!(s.unreachable, vec![1]);
    }
    let lambda = d.lambda.to_vec2::<f64>().unwrap();
    assert!(lambda.iter().all(|row| row[1] == 0.0), "{lambda:?}");
    let early = ActionSolver::new(ControlConfig {
        stop_when_solved: true,
        ..config(2000)
    })
    .unwrap();
    let d = early.solve(&Quad { stuck: false }, &start, None).unwrap();
    assert!(
        d.iterations < 2000 && d.status.iter().all(|s| s.converged()),
        "{:?}",
        d.status
    );
}
