//! Properties of the primal–dual solver on problems whose solution is known exactly.

#![allow(clippy::unwrap_used)]

use crate::common;

use common::{Qp, active_conditioning, kkt_by_active_sets};
use proptest::prelude::*;
use suffice::prelude::*;
use suffice::solver::UpdateOrder;

fn unit_rows(raw: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
    raw.into_iter()
        .map(|r| {
            let n = r.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-9);
            r.into_iter().map(|v| v / n).collect()
        })
        .collect()
}

/// Random `(c, A, b)` with `x = 0` strictly feasible (`b > 0`), `m ≤ n`.
fn qp_data() -> impl Strategy<Value = (Vec<f64>, Vec<Vec<f64>>, Vec<f64>)> {
    (2usize..=4)
        .prop_flat_map(|n| (Just(n), 1usize..=n))
        .prop_flat_map(|(n, m)| {
            (
                prop::collection::vec(-3.0f64..3.0, n),
                prop::collection::vec(prop::collection::vec(-1.0f64..1.0, n), m),
                prop::collection::vec(0.1f64..2.0, m),
            )
        })
        .prop_map(|(c, a, b)| (c, unit_rows(a), b))
}

fn solver(primal_lr: f64, dual: DualConfig, lambda0: f64, order: UpdateOrder) -> PrimalDual {
    PrimalDualConfig {
        primal: PrimalConfig::sgd(primal_lr),
        dual,
        lambda0,
        order,
        ..Default::default()
    }
    .build()
    .expect("valid config")
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    /// The solver reaches the KKT point computed by active-set enumeration, with
    /// complementary slackness, for gradient ascent and the augmented Lagrangian.
    #[test]
    fn reaches_the_kkt_point((c, a, b) in qp_data(), augmented in any::<bool>()) {
        // None only for degenerate rows (which shrinking can produce).
        let kkt = kkt_by_active_sets(&c, &a, &b);
        prop_assume!(kkt.is_some());
        let (x_star, l_star) = kkt.expect("checked");
        // Nearly parallel active rows leave λ* ill-determined and convergence slow.
        prop_assume!(active_conditioning(&a, &l_star) > 0.05);
        let dual = if augmented {
            DualConfig::AugmentedLagrangian { rho: 0.5 }
        } else {
            DualConfig::GradientAscent { lr: 0.2 }
        };
        let mut qp = Qp::new(c.clone(), a.clone(), b.clone(), &vec![0.0; c.len()]);
        let mut pd = solver(0.1, dual, 0.0, UpdateOrder::Simultaneous);
        let report = Trainer::new(&mut qp, &mut pd).max_steps(6000).duality_gap(300).run().unwrap();
        let x = qp.x();
        for j in 0..x.len() {
            prop_assert!((x[j] - x_star[j]).abs() < 1e-4, "x {:?} vs x* {:?}", x, x_star);
        }
        // The gap estimate: P̂ and D̂ both at P*, the gap near 0.
        let p_star = qp.objective_at(&x_star);
        let g = report.duality_gap.clone().expect("asked for");
        prop_assert!((g.dual - p_star).abs() < 1e-3, "D̂ {} vs P* {}", g.dual, p_star);
        if let (Some(p), Some(gap)) = (g.primal, g.gap) {
            prop_assert!((p - p_star).abs() < 1e-3 && gap.abs() < 1e-3, "{g:?} vs P* {p_star}");
        }
        for i in 0..b.len() {
            prop_assert!((pd.lambda()[i] - l_star[i]).abs() < 1e-3, "λ {:?} vs λ* {:?}", pd.lambda(), l_star);
            let g = report.constraints[i].value - b[i];
            prop_assert!((pd.lambda()[i] * g).abs() < 1e-4, "λ·g = {}", pd.lambda()[i] * g);
            prop_assert!(g < 1e-4);
        }
        prop_assert!(report.complementary_slackness.abs() < 1e-4);
    }

    /// λ stays non-negative after every step, whatever the step sizes and rule.
    #[test]
    fn multipliers_stay_non_negative(
        (c, a, b) in qp_data(),
        primal_lr in 1e-3f64..0.4,
        dual_lr in 1e-3f64..20.0,
        lambda0 in 0.0f64..5.0,
        rule in 0usize..3,
        alternating in any::<bool>(),
    ) {
        let dual = match rule {
            0 => DualConfig::GradientAscent { lr: dual_lr },
            1 => DualConfig::AugmentedLagrangian { rho: dual_lr },
            _ => DualConfig::NuPi { lr: dual_lr, ki: 1.0, kp: 2.0, nu: 0.5 },
        };
        let order = if alternating { UpdateOrder::Alternating } else { UpdateOrder::Simultaneous };
        let mut qp = Qp::new(c.clone(), a, b, &c);
        let mut pd = solver(primal_lr, dual, lambda0, order);
        let mut steps = 0;
        let mut check = |r: &StepRecord| {
            steps += 1;
            assert!(r.lambda.iter().all(|&l| l >= 0.0), "λ = {:?} at step {}", r.lambda, r.step);
            Ok(())
        };
        match Trainer::new(&mut qp, &mut pd).max_steps(6000).observe(&mut check).run() {
            Ok(_) | Err(Error::NonFinite { .. }) => {}
            Err(e) => return Err(TestCaseError::fail(e.to_string())),
        }
        prop_assert!(steps > 0);
    }

    /// Weak duality: the dual function d(λ) = min_x L(x, λ), computed by the solver with λ
    /// held fixed, is never above the primal optimum.
    #[test]
    fn dual_function_is_below_the_primal_optimum(
        (c, a, b) in qp_data(),
        lambda_raw in prop::collection::vec(0.0f64..4.0, 4),
    ) {
        let kkt = kkt_by_active_sets(&c, &a, &b);
        prop_assume!(kkt.is_some());
        let (x_star, _) = kkt.expect("checked");
        let p_star: f64 = x_star.iter().zip(&c).map(|(x, c)| (x - c).powi(2)).sum();
        let lambda: Vec<f64> = lambda_raw[..b.len()].to_vec();
        let mut qp = Qp::new(c.clone(), a.clone(), b.clone(), &vec![0.0; c.len()]);
        let mut pd = solver(0.1, DualConfig::GradientAscent { lr: 0.0 }, 0.0, UpdateOrder::Simultaneous);
        pd.init(&qp).unwrap();
        pd.set_lambda(lambda.clone()).unwrap();
        let report = Trainer::new(&mut qp, &mut pd).max_steps(400).run().unwrap();
        prop_assert_eq!(pd.lambda(), &lambda[..]);
        // The closed form of d(λ): x(λ) = c − Aᵀλ/2.
        let x_l: Vec<f64> = (0..c.len())
            .map(|j| c[j] - (0..b.len()).map(|i| a[i][j] * lambda[i]).sum::<f64>() / 2.0)
            .collect();
        let d_closed = qp.objective_at(&x_l)
            + (0..b.len())
                .map(|i| lambda[i] * ((0..c.len()).map(|j| a[i][j] * x_l[j]).sum::<f64>() - b[i]))
                .sum::<f64>();
        prop_assert!((report.lagrangian - d_closed).abs() < 1e-6, "{} vs {}", report.lagrangian, d_closed);
        prop_assert!(report.lagrangian <= p_star + 1e-9, "d(λ) = {} > P* = {}", report.lagrangian, p_star);
    }

    /// A constraint with a loose ε never becomes active: λ stays 0 and the solution is
    /// the unconstrained one.
    #[test]
    fn loose_tolerance_keeps_lambda_zero((c, a, _) in qp_data()) {
        let loose = vec![1e6; a.len()];
        let mut qp = Qp::new(c.clone(), a, loose, &vec![0.0; c.len()]);
        let mut pd = solver(0.1, DualConfig::GradientAscent { lr: 0.5 }, 0.0, UpdateOrder::Simultaneous);
        let mut zero = |r: &StepRecord| {
            assert!(r.lambda.iter().all(|&l| l == 0.0), "λ = {:?}", r.lambda);
            Ok(())
        };
        let report = Trainer::new(&mut qp, &mut pd).max_steps(300).observe(&mut zero).run().unwrap();
        for (x, c) in qp.x().iter().zip(&c) {
            prop_assert!((x - c).abs() < 1e-8);
        }
        prop_assert!(report.feasible());
        prop_assert_eq!(report.complementary_slackness, 0.0);
    }
}

// Equality constraints: rows of the same random QPs, one of them `= b`.
proptest! {
    #![proptest_config(ProptestConfig { cases: 16, ..ProptestConfig::default() })]

    /// With one row an equality the solver reaches the mixed KKT point: the equality
    /// met, its multiplier of whatever sign the KKT point has, the rest as before.
    #[test]
    fn reaches_the_kkt_point_with_an_equality(
        (c, a, b) in qp_data(),
        row in 0usize..4,
        augmented in any::<bool>(),
    ) {
        let m = b.len();
        let eq = row % m;
        let equal: Vec<bool> = (0..m).map(|i| i == eq).collect();
        let kkt = common::kkt_mixed(&c, &a, &b, &equal);
        prop_assume!(kkt.is_some());
        let (x_star, l_star) = kkt.expect("checked");
        prop_assume!(active_conditioning(&a, &l_star) > 0.05);
        let dual = if augmented {
            DualConfig::AugmentedLagrangian { rho: 0.5 }
        } else {
            DualConfig::GradientAscent { lr: 0.2 }
        };
        let mut qp = Qp::new(c.clone(), a.clone(), b.clone(), &vec![0.0; c.len()]).with_equalities(&[eq]);
        let mut pd = solver(0.1, dual, 0.0, UpdateOrder::Simultaneous);
        let report = Trainer::new(&mut qp, &mut pd).max_steps(6000).run().unwrap();
        let x = qp.x();
        for j in 0..x.len() {
            prop_assert!((x[j] - x_star[j]).abs() < 1e-4, "x {:?} vs x* {:?}", x, x_star);
        }
        for i in 0..m {
            prop_assert!((pd.lambda()[i] - l_star[i]).abs() < 1e-3, "λ {:?} vs λ* {:?}", pd.lambda(), l_star);
        }
        prop_assert!((report.constraints[eq].value - b[eq]).abs() < 1e-4);
        prop_assert!(report.feasible(), "{report}");
        prop_assert!(report.infeasible.is_empty());
    }

    /// Inequality multipliers stay ≥ 0 after every step; an equality's is left free (and
    /// goes negative when the equality pushes `A x` up).
    #[test]
    fn only_inequality_multipliers_are_projected(
        (c, a, b) in qp_data(),
        dual_lr in 1e-3f64..5.0,
        rule in 0usize..3,
    ) {
        let dual = match rule {
            0 => DualConfig::GradientAscent { lr: dual_lr },
            1 => DualConfig::AugmentedLagrangian { rho: dual_lr },
            _ => DualConfig::NuPi { lr: dual_lr, ki: 1.0, kp: 2.0, nu: 0.5 },
        };
        // x starts at 0 with b > 0: the equality row 0 is below its target, so its λ
        // must go negative to pull A x up.
        let mut qp = Qp::new(c.clone(), a, b, &vec![0.0; c.len()]).with_equalities(&[0]);
        let mut pd = solver(0.05, dual, 0.0, UpdateOrder::Simultaneous);
        let mut negative = false;
        let mut check = |r: &StepRecord| {
            assert!(r.lambda[1..].iter().all(|&l| l >= 0.0), "λ = {:?} at step {}", r.lambda, r.step);
            negative |= r.lambda[0] < 0.0;
            Ok(())
        };
        match Trainer::new(&mut qp, &mut pd).max_steps(50).observe(&mut check).run() {
            Ok(_) | Err(Error::NonFinite { .. }) => {}
            Err(e) => return Err(TestCaseError::fail(e.to_string())),
        }
        prop_assert!(negative, "the equality's λ never went negative");
    }

    /// Weak duality with an equality: d(λ) ≤ P* for any sign of its multiplier.
    #[test]
    fn dual_function_is_below_the_primal_optimum_with_an_equality(
        (c, a, b) in qp_data(),
        lambda_raw in prop::collection::vec(0.0f64..4.0, 4),
        lambda_eq in -4.0f64..4.0,
    ) {
        let m = b.len();
        let equal: Vec<bool> = (0..m).map(|i| i == 0).collect();
        let kkt = common::kkt_mixed(&c, &a, &b, &equal);
        prop_assume!(kkt.is_some());
        let (x_star, _) = kkt.expect("checked");
        let p_star: f64 = x_star.iter().zip(&c).map(|(x, c)| (x - c).powi(2)).sum();
        let mut lambda: Vec<f64> = lambda_raw[..m].to_vec();
        lambda[0] = lambda_eq;
        let mut qp = Qp::new(c.clone(), a.clone(), b.clone(), &vec![0.0; c.len()]).with_equalities(&[0]);
        let mut pd = solver(0.1, DualConfig::GradientAscent { lr: 0.0 }, 0.0, UpdateOrder::Simultaneous);
        pd.init(&qp).unwrap();
        pd.set_lambda(lambda.clone()).unwrap();
        let report = Trainer::new(&mut qp, &mut pd).max_steps(400).run().unwrap();
        prop_assert_eq!(pd.lambda(), &lambda[..]);
        prop_assert!(report.lagrangian <= p_star + 1e-9, "d(λ) = {} > P* = {}", report.lagrangian, p_star);
    }
}
