//! Resilient constrained learning: tolerances that relax at a price.

#![allow(clippy::unwrap_used)]

use crate::common;

use common::Qp;
use suffice::prelude::*;
use suffice::solver::{RelaxationCost, UpdateOrder};

fn resilient(alpha: f64, lr_u: f64) -> PrimalDual {
    PrimalDualConfig {
        primal: PrimalConfig::sgd(0.05),
        dual: DualConfig::Resilient {
            lr: 0.05,
            lr_u,
            cost: RelaxationCost::Quadratic { alpha },
        },
        lambda0: 0.0,
        order: UpdateOrder::Simultaneous,
        ..Default::default()
    }
    .build()
    .unwrap()
}

/// `min (x − 1)²  s.t.  x ≤ u` with cost `(α/2) u²`: stationarity gives `2(x − 1) + λ = 0`,
/// `α u = λ`, `x = u`, so `u* = 2/(2 + α)` and `λ* = α u*`.
#[test]
fn the_slack_reaches_lambda_over_alpha() {
    for alpha in [0.5, 2.0, 8.0] {
        let mut qp = Qp::new(vec![1.0], vec![vec![1.0]], vec![0.0], &[0.0]);
        let mut pd = resilient(alpha, 0.05);
        let report = Trainer::new(&mut qp, &mut pd)
            .max_steps(20_000)
            .run()
            .unwrap();
        let u = report.constraints[0].relaxation.unwrap();
        let lambda = pd.lambda()[0];
        let u_star = 2.0 / (2.0 + alpha);
        assert!(
            (u - u_star).abs() < 1e-4,
            "α = {alpha}: u = {u}, u* = {u_star}"
        );
        assert!(
            (lambda - alpha * u_star).abs() < 1e-4,
            "α = {alpha}: λ = {lambda}"
        );
        assert!((u - lambda / alpha).abs() < 1e-4);
        assert!((qp.x()[0] - u_star).abs() < 1e-4);
    }
}

#[test]
fn an_infinite_price_gives_the_plain_solution() {
    let alpha = 1e6;
    let mut a = Qp::new(vec![1.0], vec![vec![1.0]], vec![0.0], &[0.0]);
    let mut pd = resilient(alpha, 0.5 / alpha);
    Trainer::new(&mut a, &mut pd)
        .max_steps(20_000)
        .run()
        .unwrap();
    let mut b = Qp::new(vec![1.0], vec![vec![1.0]], vec![0.0], &[0.0]);
    let mut plain = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.05),
        dual: DualConfig::GradientAscent { lr: 0.05 },
        ..Default::default()
    }
    .build()
    .unwrap();
    Trainer::new(&mut b, &mut plain)
        .max_steps(20_000)
        .run()
        .unwrap();
    assert!(
        (a.x()[0] - b.x()[0]).abs() < 1e-5,
        "{} vs {}",
        a.x()[0],
        b.x()[0]
    );
    assert!((pd.lambda()[0] - plain.lambda()[0]).abs() < 1e-4);
    assert!(pd.relaxations()[0].unwrap() < 1e-5);
}

#[test]
fn a_tolerance_too_tight_to_meet_relaxes_instead_of_diverging() {
    // Labels that are pure noise: E‖φ − f‖ cannot get near 0.001.
    let data = common::noise_labels(200, 3);
    let run = |dual: DualConfig| {
        let problem = ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .constraint("tight", ErrorNorm, everywhere(), 0.001)
            .build()
            .unwrap();
        let vm = candle_nn::VarMap::new();
        let cfg = MlpConfig {
            input: 2,
            hidden: vec![8],
            output: 3,
            activation: Activation::Relu,
        };
        let net = Mlp::seeded(&cfg, &vm, "", 1, &candle_core::Device::Cpu).unwrap();
        let mut l = ModelLearning::new(
            problem,
            net,
            vm.all_vars(),
            data.clone(),
            50,
            1,
            &candle_core::Device::Cpu,
        )
        .unwrap();
        let mut pd = PrimalDualConfig {
            dual,
            ..Default::default()
        }
        .build()
        .unwrap();
        let mut h = History::default();
        let report = Trainer::new(&mut l, &mut pd)
            .max_steps(1500)
            .observe(&mut h)
            .run()
            .unwrap();
        (report, h)
    };
    let (plain, plain_h) = run(DualConfig::GradientAscent { lr: 0.1 });
    let (res, res_h) = run(DualConfig::Resilient {
        lr: 0.1,
        lr_u: 0.1,
        cost: RelaxationCost::Quadratic { alpha: 1.0 },
    });
    let last = |h: &History, at: usize| h.records[at].lambda[0];
    // Plain ascent: λ grows without bound (about 0.1 × 1.6 per step here).
    assert!(last(&plain_h, 1499) > 100.0 && last(&plain_h, 1499) > last(&plain_h, 750) * 1.5);
    assert_eq!(plain.infeasible.len(), 1);
    // Resilient: λ and u settle; the relaxation is about what the data allow above ε.
    let (l_mid, l_end) = (last(&res_h, 750), last(&res_h, 1499));
    assert!(
        l_end.is_finite() && l_end < 10.0 && (l_end - l_mid).abs() < 0.1 * l_end.max(0.1),
        "λ {l_mid} → {l_end}"
    );
    let u = res.constraints[0].relaxation.unwrap();
    let c = &res.constraints[0];
    assert!(
        u > 0.5 && (c.value - (c.epsilon + u)).abs() < 0.1 * u,
        "u = {u}, value {}",
        c.value
    );
    assert!(
        (u - l_end).abs() < 0.05 * u,
        "h′(u) = u should equal λ: {u} vs {l_end}"
    );
    assert!(res.infeasible.is_empty());
    assert!(res.to_string().contains("relaxed by u ="));
}
