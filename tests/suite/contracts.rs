//! Library contracts that used to fail silently or panic (issue #13, item 4): each is now
//! an error that says what is wrong.

#![allow(clippy::unwrap_used)]

use crate::common;

use candle_core::Var;
use suffice::control::{ActionSolver, ActionStep, ControlConfig, HostActionProblem};
use suffice::prelude::*;

/// The QP of `tests/suite/common`, with its tolerances or constraint names cut or padded.
struct Mismatched {
    qp: common::Qp,
    tolerances: Vec<f64>,
}

impl StochasticProblem for Mismatched {
    fn constraint_names(&self) -> Vec<String> {
        self.qp.constraint_names()
    }
    fn tolerances(&self) -> Vec<f64> {
        self.tolerances.clone()
    }
    fn params(&self) -> Vec<Var> {
        self.qp.params()
    }
    fn draw(&mut self) -> Result<()> {
        Ok(())
    }
    fn evaluate(&self) -> Result<Evaluation> {
        self.qp.evaluate()
    }
}

fn qp() -> common::Qp {
    common::Qp::new(
        vec![1.0, 1.0],
        vec![vec![1.0, 0.0], vec![0.0, 1.0]],
        vec![0.5, 0.5],
        &[0.0, 0.0],
    )
}

#[test]
fn more_or_fewer_tolerances_than_constraint_values_is_an_error_not_a_panic() {
    for tolerances in [vec![0.5], vec![0.5, 0.5, 0.5]] {
        let mut p = Mismatched {
            qp: qp(),
            tolerances: tolerances.clone(),
        };
        let mut solver = PrimalDualConfig::default().build().unwrap();
        let err = solver.step(&mut p).unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains(&format!("{} tolerances", tolerances.len()))
                && text.contains("2 constraint values"),
            "{text}"
        );
    }
}

/// `min (a − 1)²` whose gradient turns NaN: the model behind it is broken.
struct Broken;

impl HostActionProblem for Broken {
    fn num_constraints(&self) -> usize {
        0
    }
    fn evaluate(&mut self, a: &[f64], _: &[f64], grad: &mut [f64]) -> Result<(f64, Vec<f64>)> {
        grad[0] = f64::NAN;
        Ok(((a[0] - 1.0).powi(2), Vec::new()))
    }
}

#[test]
fn a_nan_action_on_the_host_path_is_non_finite_not_converged() {
    let solver = ActionSolver::new(ControlConfig {
        step: ActionStep::Gradient { lr: 0.1 },
        dual_lr: 1.0,
        iterations: 50,
        tol: 1e-6,
        kkt_tol: 1e-6,
        stop_when_solved: false,
        lower: vec![-2.0],
        upper: vec![2.0],
    })
    .unwrap();
    let err = solver.solve_host(&mut Broken, &[0.0], None).unwrap_err();
    assert!(matches!(err, Error::NonFinite { step: 1, .. }), "{err}");
}

#[test]
fn an_empty_block_of_rows_is_refused_not_dropped() {
    let actions = [[0.5f32], [0.25]];
    let targets = [[1.0f32], [2.0]];
    let none: [[f32; 1]; 0] = [];
    let err = Dataset::from_rows(&none, &actions, &targets).unwrap_err();
    assert!(
        err.to_string().contains("0 rows of states for 2 targets"),
        "{err}"
    );
    // No state columns is rows of width 0, and stays allowed.
    let no_state = [[0f32; 0]; 2];
    let data = Dataset::from_rows(&no_state, &actions, &targets).unwrap();
    assert_eq!((data.len(), data.dim(Block::Input)), (2, 1));
}
