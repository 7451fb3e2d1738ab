//! One-step checks of every dual rule and update order, against values worked by hand.
//!
//! The problem: `min (x − 1)²  s.t.  x ≤ 0`, from `x_0 = 2`, SGD with lr 0.1, `λ_0 = 0.5`.
//! At `x_0`: objective 1, slack g = 2, ∂(x−1)²/∂x = 2.

#![allow(clippy::unwrap_used)]

use crate::common;

use common::Qp;
use suffice::prelude::*;
use suffice::solver::UpdateOrder;

fn one_d(x0: f64) -> Qp {
    Qp::new(vec![1.0], vec![vec![1.0]], vec![0.0], &[x0])
}

fn run(dual: DualConfig, order: UpdateOrder, steps: u64) -> (Qp, PrimalDual, Vec<StepRecord>) {
    let mut qp = one_d(2.0);
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.1),
        dual,
        lambda0: 0.5,
        order,
        ..Default::default()
    }
    .build()
    .unwrap();
    let mut records = Vec::new();
    for _ in 0..steps {
        records.push(pd.step(&mut qp).unwrap());
    }
    (qp, pd, records)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn gradient_ascent_simultaneous() {
    let (qp, pd, r) = run(
        DualConfig::GradientAscent { lr: 0.2 },
        UpdateOrder::Simultaneous,
        1,
    );
    // x_1 = 2 − 0.1 (2 + 0.5) = 1.75; λ_1 = 0.5 + 0.2 · 2 = 0.9; L = 1 + 0.5 · 2 = 2.
    assert!(close(qp.x()[0], 1.75), "{:?}", qp.x());
    assert!(close(pd.lambda()[0], 0.9));
    assert!(
        close(r[0].objective, 1.0)
            && close(r[0].lagrangian, 2.0)
            && close(r[0].constraints[0], 2.0)
    );
    assert_eq!(r[0].lambda, vec![pd.lambda()[0]]);
}

#[test]
fn gradient_ascent_alternating() {
    let (qp, pd, _) = run(
        DualConfig::GradientAscent { lr: 0.2 },
        UpdateOrder::Alternating,
        1,
    );
    // Same primal step; the dual step sees g(x_1) = 1.75: λ_1 = 0.5 + 0.2 · 1.75 = 0.85.
    assert!(close(qp.x()[0], 1.75));
    assert!(close(pd.lambda()[0], 0.85), "{:?}", pd.lambda());
}

#[test]
fn augmented_lagrangian_both_orders() {
    // ψ = ([λ + ρ g]_+² − λ²) / 2ρ, ∂ψ/∂x = [λ + ρ g]_+ = 0.5 + 0.2 · 2 = 0.9.
    // x_1 = 2 − 0.1 (2 + 0.9) = 1.71.
    let (qp, pd, _) = run(
        DualConfig::AugmentedLagrangian { rho: 0.2 },
        UpdateOrder::Simultaneous,
        1,
    );
    assert!(close(qp.x()[0], 1.71), "{:?}", qp.x());
    assert!(close(pd.lambda()[0], 0.9));
    let (qp, pd, _) = run(
        DualConfig::AugmentedLagrangian { rho: 0.2 },
        UpdateOrder::Alternating,
        1,
    );
    assert!(close(qp.x()[0], 1.71));
    assert!(close(pd.lambda()[0], 0.5 + 0.2 * 1.71), "{:?}", pd.lambda());
}

#[test]
fn nu_pi_two_steps() {
    let dual = DualConfig::NuPi {
        lr: 0.2,
        ki: 1.0,
        kp: 0.5,
        nu: 0.3,
    };
    let (qp, pd, r) = run(dual.clone(), UpdateOrder::Simultaneous, 2);
    // Step 1: ξ_1 = 0.7 · 2 = 1.4; λ_1 = 0.5 + 0.2 (2 + 0.5 · 1.4) = 1.04; x_1 = 1.75.
    assert!(close(r[0].lambda[0], 1.04), "{:?}", r[0].lambda);
    // Step 2: g = 1.75; x_2 = 1.75 − 0.1 (1.5 + 1.04) = 1.496;
    // ξ_2 = 0.3 · 1.4 + 0.7 · 1.75 = 1.645; λ_2 = 1.04 + 0.2 (1.75 + 0.5 · 0.245) = 1.4145.
    assert!(close(qp.x()[0], 1.496), "{:?}", qp.x());
    assert!(close(pd.lambda()[0], 1.4145), "{:?}", pd.lambda());
    assert_eq!(pd.state().rule[0].len(), 1);
    assert!(close(pd.state().rule[0][0], 1.645));
    // Alternating: the dual step sees g(x_1) = 1.75: ξ_1 = 1.225, λ_1 = 0.5 + 0.2 (1.75 + 0.6125).
    let (_, pd, _) = run(dual, UpdateOrder::Alternating, 1);
    assert!(close(pd.lambda()[0], 0.9725), "{:?}", pd.lambda());
}

#[test]
fn nu_pi_reduces_to_gradient_ascent() {
    let ga = run(
        DualConfig::GradientAscent { lr: 0.2 },
        UpdateOrder::Simultaneous,
        50,
    )
    .2;
    let pi = run(
        DualConfig::NuPi {
            lr: 0.2,
            ki: 1.0,
            kp: 0.0,
            nu: 0.0,
        },
        UpdateOrder::Simultaneous,
        50,
    )
    .2;
    for (a, b) in ga.iter().zip(&pi) {
        assert!(
            close(a.lambda[0], b.lambda[0]),
            "step {}: {} vs {}",
            a.step,
            a.lambda[0],
            b.lambda[0]
        );
    }
}

#[test]
fn projection_clips_at_zero() {
    // From x_0 = −2 the slack is −2: 0.1 + 0.2 · (−2) < 0, projected to 0.
    let mut qp = one_d(-2.0);
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.1),
        dual: DualConfig::GradientAscent { lr: 0.2 },
        lambda0: 0.1,
        order: UpdateOrder::Simultaneous,
        ..Default::default()
    }
    .build()
    .unwrap();
    pd.step(&mut qp).unwrap();
    assert_eq!(pd.lambda(), &[0.0]);
}

#[test]
fn invalid_settings_are_refused_with_their_name() {
    let bad = [
        (
            PrimalDualConfig {
                primal: PrimalConfig::sgd(-1.0),
                ..Default::default()
            },
            "primal.lr",
        ),
        (
            PrimalDualConfig {
                lambda0: f64::NAN,
                ..Default::default()
            },
            "lambda0",
        ),
        (
            PrimalDualConfig {
                dual: DualConfig::AugmentedLagrangian { rho: 0.0 },
                ..Default::default()
            },
            "dual.rho",
        ),
        (
            PrimalDualConfig {
                dual: DualConfig::NuPi {
                    lr: 0.1,
                    ki: 1.0,
                    kp: 0.0,
                    nu: 1.0,
                },
                ..Default::default()
            },
            "dual.nu",
        ),
    ];
    for (cfg, name) in bad {
        match cfg.build() {
            Err(Error::InvalidParameter { name: n, .. }) => assert_eq!(n, name),
            Err(e) => panic!("{name}: wrong error {e}"),
            Ok(_) => panic!("{name}: accepted"),
        }
    }
}

#[test]
fn nan_objective_stops_with_its_step() {
    let mut qp = Qp::new(vec![f64::NAN], vec![vec![1.0]], vec![0.0], &[0.0]);
    let mut pd = PrimalDualConfig::default().build().unwrap();
    match pd.step(&mut qp) {
        Err(Error::NonFinite { step: 1, quantity }) => assert_eq!(quantity, "objective"),
        other => panic!("expected NonFinite, got {:?}", other.map(|r| r.step)),
    }
    // The parameters were not touched.
    assert_eq!(qp.x(), vec![0.0]);
}

#[test]
fn convergence_rule_stops_early_and_epochs_count_batches() {
    use suffice::solver::StopReason;
    let mut qp = one_d(2.0);
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.1),
        dual: DualConfig::GradientAscent { lr: 0.2 },
        ..Default::default()
    }
    .build()
    .unwrap();
    let report = Trainer::new(&mut qp, &mut pd)
        .max_steps(100_000)
        .until_converged(50, 1e-9)
        .run()
        .unwrap();
    assert_eq!(report.stop, StopReason::Converged);
    assert!(report.steps < 100_000 && report.steps % 50 == 0);
    assert!(qp.x()[0].abs() < 1e-6 && (pd.lambda()[0] - 2.0).abs() < 1e-5);
    // Epochs need a problem with data; the QP has none.
    let err = Trainer::new(&mut qp, &mut pd)
        .max_epochs(1)
        .run()
        .unwrap_err();
    assert!(matches!(err, Error::InvalidParameter { .. }));

    let rows: Vec<[f32; 1]> = (0..10).map(|i| [i as f32]).collect();
    let data = Dataset::from_rows(&rows, &rows, &rows).unwrap();
    let vm = candle_nn::VarMap::new();
    let cfg = MlpConfig {
        input: 2,
        hidden: vec![4],
        output: 1,
        activation: Activation::Relu,
    };
    let net = Mlp::seeded(&cfg, &vm, "", 0, &candle_core::Device::Cpu).unwrap();
    let problem = ConstrainedProblem::unconstrained(SquaredError, everywhere());
    let mut learning = ModelLearning::new(
        problem,
        net,
        vm.all_vars(),
        data,
        4,
        0,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let mut pd = PrimalDualConfig::default().build().unwrap();
    let report = Trainer::new(&mut learning, &mut pd)
        .max_epochs(3)
        .run()
        .unwrap();
    assert_eq!(report.steps, 9); // 3 batches of ≤ 4 rows per epoch of 10
    assert_eq!(learning.sampler().map(|s| s.epoch()), Some(2));
}

/// `x ≤ 0.5` from `x_0`: the relative rule's one step, SGD lr 0.1, `λ_0 = 0.5`.
fn relative_step(x0: f64, b: f64) -> Result<PrimalDual, suffice::Error> {
    let mut qp = Qp::new(vec![1.0], vec![vec![1.0]], vec![b], &[x0]);
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.1),
        dual: DualConfig::Relative { lr: 0.2 },
        lambda0: 0.5,
        ..Default::default()
    }
    .build()
    .unwrap();
    pd.step(&mut qp)?;
    Ok(pd)
}

#[test]
fn the_relative_rule_steps_by_the_violation_over_epsilon_clipped_to_one() {
    // g = 2 − 0.5 = 1.5, g/ε = 3, clipped to 1: λ_1 = 0.5 + 0.2 · 1 = 0.7.
    assert!(close(relative_step(2.0, 0.5).unwrap().lambda()[0], 0.7));
    // g = 0.6 − 0.5 = 0.1, g/ε = 0.2: λ_1 = 0.5 + 0.2 · 0.2 = 0.54.
    assert!(close(relative_step(0.6, 0.5).unwrap().lambda()[0], 0.54));
    // Met with room: g/ε = (0 − 0.5)/0.5 = −1: λ_1 = 0.3, whatever the scale of h.
    assert!(close(relative_step(0.0, 0.5).unwrap().lambda()[0], 0.3));
    assert!(close(relative_step(0.0, 5e-4).unwrap().lambda()[0], 0.3));
    // ε = 0 has no units to measure in: refused at the first step, naming the constraint.
    let Err(e) = relative_step(2.0, 0.0) else {
        panic!("ε = 0 was taken");
    };
    let e = e.to_string();
    assert!(
        e.contains("constraints[0]") && e.contains("units of ε"),
        "{e}"
    );
}
