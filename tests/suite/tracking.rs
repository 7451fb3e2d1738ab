//! `control::Tracking`, the declared horizon problem, against answers computed another
//! way: the exact optimum of a linear-quadratic problem, and its constraints held.

#![allow(clippy::unwrap_used)]

use nalgebra::{DMatrix, DVector};
use suffice::control::{JetDynamics, Policy, SqpConfig, SqpPolicy, Tracking, TrackingCost};
use suffice::model::{Activation, HostLayer, HostMlp, JetMlp};

/// `s' = A s + B a` as a one-layer network (no hidden layer: the map is linear).
fn linear(a: &[[f32; 2]; 2], b: &[f32; 2]) -> JetDynamics {
    let weight = vec![a[0][0], a[0][1], b[0], a[1][0], a[1][1], b[1]];
    let layer = HostLayer {
        weight,
        bias: vec![0.0, 0.0],
        n_in: 3,
        n_out: 2,
    };
    let net = HostMlp::from_weights(&[layer], &[], Activation::Tanh).unwrap();
    JetDynamics::next_state(JetMlp::from_host(&net))
}

const A: [[f32; 2]; 2] = [[1.0, 0.1], [0.0, 1.0]];
const B: [f32; 2] = [0.005, 0.1];

fn cost() -> TrackingCost {
    TrackingCost {
        reference: vec![1.0, 0.0],
        state_weight: vec![1.0, 0.1],
        action_weight: vec![0.01],
        final_weight: vec![10.0, 1.0],
        ..TrackingCost::default()
    }
}

/// The plan minimising the cost without constraints, by the normal equations of the
/// single-shooting least squares: `s_t = A^t s_0 + Σ_k A^(t−1−k) B a_k`.
fn exact_plan(s0: [f64; 2], horizon: usize, c: &TrackingCost) -> Vec<f64> {
    let a = DMatrix::from_fn(2, 2, |i, j| f64::from(A[i][j]));
    let b = DMatrix::from_fn(2, 1, |i, _| f64::from(B[i]));
    // Rows: the weighted state errors of steps 1..T (step 0 is given), then √ρ a_t.
    let rows = 2 * horizon + horizon;
    let mut m = DMatrix::zeros(rows, horizon);
    let mut y = DVector::zeros(rows);
    let mut free = DVector::from_vec(s0.to_vec());
    for t in 1..=horizon {
        free = &a * free;
        let w: &[f64] = if t == horizon {
            &c.final_weight
        } else {
            &c.state_weight
        };
        for i in 0..2 {
            let sw = w[i].sqrt();
            y[2 * (t - 1) + i] = sw * (c.reference[i] - free[i]);
            for k in 0..t {
                let gain = a.pow((t - 1 - k) as u32) * &b;
                m[(2 * (t - 1) + i, k)] = sw * gain[(i, 0)];
            }
        }
    }
    for k in 0..horizon {
        m[(2 * horizon + k, k)] = c.action_weight[0].sqrt();
    }
    let solved = (m.transpose() * &m)
        .lu()
        .solve(&(m.transpose() * y))
        .unwrap();
    solved.iter().copied().collect()
}

fn policy(horizon: usize, bound: f64) -> SqpPolicy {
    let config = SqpConfig {
        lower: vec![-bound],
        upper: vec![bound],
        kkt_tol: 1e-9,
        ..SqpConfig::default()
    };
    SqpPolicy::new(config, horizon).unwrap()
}

#[test]
fn an_unconstrained_tracking_problem_is_solved_to_its_exact_optimum() {
    let horizon = 15;
    let mut problem = Tracking::new(cost(), linear(&A, &B), 1).unwrap();
    let d = policy(horizon, 1e3)
        .decide(&mut problem, &[0.2, -0.3], None)
        .unwrap();
    assert!(d.status.converged(), "{:?}", d.status);
    let exact = exact_plan([0.2, -0.3], horizon, &cost());
    let worst = d
        .plan
        .iter()
        .zip(&exact)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    // f32 weights through f64 arithmetic: the optimum itself to 1e-6.
    assert!(
        worst < 1e-6,
        "plan off the exact optimum by {worst}: {:?} vs {exact:?}",
        d.plan
    );
}

#[test]
fn state_boxes_linear_rows_and_the_final_box_are_held() {
    let horizon = 40;
    let mut c = cost();
    // The speed on the way at most 0.5 (from both bound and a linear row), the position
    // never past 1.02, and the final state within 0.05 of the reference.
    c.state_lower = vec![f64::NEG_INFINITY, -0.5];
    c.state_upper = vec![1.02, f64::INFINITY];
    c.linear = vec![vec![0.0, 1.0]];
    c.linear_bound = vec![0.5];
    c.final_lower = vec![0.95, -0.05];
    c.final_upper = vec![1.05, 0.05];
    let mut problem = Tracking::new(c.clone(), linear(&A, &B), 1).unwrap();
    let d = policy(horizon, 2.0)
        .decide(&mut problem, &[0.0, 0.0], None)
        .unwrap();
    assert!(d.status.converged(), "{:?}", d.status);
    assert!(d.max_violation() <= 1e-7, "{}", d.max_violation());
    // Roll the plan out by hand: the speed limit binds somewhere (unconstrained, the
    // optimum goes faster), and the final state is inside its box.
    let (mut s, mut top) = ([0.0f64, 0.0], 0.0f64);
    for a in &d.plan {
        let a0 = f64::from(A[0][0]) * s[0] + f64::from(A[0][1]) * s[1] + f64::from(B[0]) * a;
        let a1 = f64::from(A[1][0]) * s[0] + f64::from(A[1][1]) * s[1] + f64::from(B[1]) * a;
        s = [a0, a1];
        top = top.max(s[1]);
    }
    assert!(
        (0.95 - 1e-7..=1.05 + 1e-7).contains(&s[0]) && s[1].abs() <= 0.05 + 1e-7,
        "{s:?}"
    );
    assert!(
        (top - 0.5).abs() < 1e-6,
        "the speed limit binds: top speed {top}"
    );
    let free = exact_plan([0.0, 0.0], horizon, &cost());
    let mut s = [0.0f64, 0.0];
    let mut fastest = 0.0f64;
    for a in &free {
        s = [s[0] + 0.1 * s[1] + 0.005 * a, s[1] + 0.1 * a];
        fastest = fastest.max(s[1]);
    }
    assert!(
        fastest > 0.55,
        "without constraints the plan is faster ({fastest})"
    );
}

#[test]
fn declared_costs_are_checked_field_by_field() {
    let bad = |edit: fn(&mut TrackingCost)| {
        let mut c = cost();
        edit(&mut c);
        Tracking::new(c, linear(&A, &B), 1).unwrap_err().to_string()
    };
    assert!(bad(|c| c.state_weight = vec![1.0]).contains("state_weight"));
    assert!(bad(|c| c.action_weight = vec![-1.0]).contains("action_weight[0]"));
    assert!(bad(|c| c.reference[1] = f64::NAN).contains("reference[1]"));
    assert!(
        bad(|c| {
            c.state_lower = vec![0.0, 2.0];
            c.state_upper = vec![1.0, 1.0];
        })
        .contains("state_lower[1]")
    );
    assert!(bad(|c| c.final_lower = vec![0.0, 0.0]).contains("final_lower"));
    assert!(
        bad(|c| {
            c.linear = vec![vec![1.0, 0.0]];
        })
        .contains("linear_bound")
    );
    assert!(
        bad(|c| {
            c.linear = vec![vec![1.0]];
            c.linear_bound = vec![0.0];
        })
        .contains("linear[0]")
    );
    // A network of another width is refused at the first decision, naming the shapes.
    let two = TrackingCost {
        action_weight: vec![0.01, 0.01],
        ..cost()
    };
    let mut problem = Tracking::new(two, linear(&A, &B), 2).unwrap();
    let config = SqpConfig {
        lower: vec![-1.0; 2],
        upper: vec![1.0; 2],
        ..SqpConfig::default()
    };
    let err = SqpPolicy::new(config, 5)
        .unwrap()
        .decide(&mut problem, &[0.0, 0.0], None);
    assert!(err.unwrap_err().to_string().contains("network"));
}
