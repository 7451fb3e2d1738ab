//! Held-out certificates: each bound against its formula computed by hand (Student's t,
//! Clopper–Pearson from published tables), the verdicts, and the coverage of the bound
//! over many seeded draws.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use suffice::prelude::*;
use suffice::problem::{BoundMethod, Confidence, Scores};

/// A model that predicts 0: `ErrorNorm` is then `|f|`, so the targets are the values.
fn zero(x: &Tensor) -> candle_core::Result<Tensor> {
    Tensor::zeros((x.dim(0)?, 1), x.dtype(), x.device())
}

fn data(values: &[f64]) -> Dataset {
    let rows: Vec<[f32; 1]> = values.iter().map(|v| [*v as f32]).collect();
    Dataset::from_rows(&rows, &rows, &rows).unwrap()
}

fn scored(problem: &ConstrainedProblem, values: &[f64], level: f64) -> Scores {
    let rule = MetRule::new(Feasibility::default(), vec![]);
    let mut s = evaluate(problem, &zero, &data(values), &Device::Cpu, &rule).unwrap();
    s.certify(level, &rule).unwrap();
    s
}

/// The targets as the f32 data holds them, in f64.
fn held(values: &[f64]) -> Vec<f64> {
    values.iter().map(|v| f64::from(*v as f32)).collect()
}

#[test]
fn an_expectation_bound_is_the_mean_plus_t_times_the_standard_error() {
    let values: Vec<f64> = (1..=10).map(|i| f64::from(i) / 10.0).collect();
    let problem = ConstrainedProblem::builder()
        .objective(ErrorNorm, everywhere())
        .constraint("c", ErrorNorm, everywhere(), 0.7)
        .build()
        .unwrap();
    let s = scored(&problem, &values, 0.95);
    let c = s.get("c").unwrap().certificate.clone().unwrap();
    let x = held(&values);
    let n = x.len() as f64;
    let mean = x.iter().sum::<f64>() / n;
    let sd = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    // t_{0.95} with 9 degrees of freedom, from the tables.
    let expected = mean + 1.833_113 * sd / n.sqrt();
    assert_eq!(c.method, Some(BoundMethod::StudentT));
    assert!(
        (c.upper.unwrap() - expected).abs() < 1e-5,
        "{c:?} vs {expected}"
    );
    // 0.55 ≤ 0.7 here, and 0.55 + 0.176 > 0.7: met on these rows only.
    assert_eq!(c.confidence, Confidence::MetOnTheseRowsOnly);
    assert!(!s.all_met_with_confidence());
    // At ε = 1 the bound meets it; at ε = 0.5 the value does not.
    for (eps, want) in [
        (1.0, Confidence::MetWithConfidence),
        (0.5, Confidence::NotMet),
    ] {
        let p = ConstrainedProblem::builder()
            .objective(ErrorNorm, everywhere())
            .constraint("c", ErrorNorm, everywhere(), eps)
            .build()
            .unwrap();
        let c = scored(&p, &values, 0.95)
            .get("c")
            .unwrap()
            .certificate
            .clone();
        assert_eq!(c.unwrap().confidence, want, "ε = {eps}");
    }
}

#[test]
fn the_joint_estimator_counts_every_row_and_the_conditional_one_the_region() {
    // h = |f| on the rows with |f| ≥ 0.5: 0.5 … 1.0 (six of ten).
    let values: Vec<f64> = (1..=10).map(|i| f64::from(i) / 10.0).collect();
    let k = norm_at_least(Block::Target, 0.5).unwrap();
    let x = held(&values);
    for estimator in [Estimator::Joint, Estimator::Conditional] {
        let problem = ConstrainedProblem::builder()
            .estimator(estimator)
            .objective(ErrorNorm, everywhere())
            .constraint("c", ErrorNorm, k, 10.0)
            .build()
            .unwrap();
        let units: Vec<f64> = match estimator {
            Estimator::Joint => x.iter().map(|v| if *v >= 0.5 { *v } else { 0.0 }).collect(),
            Estimator::Conditional => x.iter().copied().filter(|v| *v >= 0.5).collect(),
        };
        let n = units.len() as f64;
        let mean = units.iter().sum::<f64>() / n;
        let sd = (units.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let t = match estimator {
            Estimator::Joint => 1.833_113,       // 9 degrees of freedom
            Estimator::Conditional => 2.015_048, // 5
        };
        let s = scored(&problem, &values, 0.95);
        let c = s.get("c").unwrap().certificate.clone().unwrap();
        let expected = mean + t * sd / n.sqrt();
        assert!(
            (c.upper.unwrap() - expected).abs() < 1e-5,
            "{estimator:?}: {c:?} vs {expected}"
        );
    }
}

#[test]
fn a_rate_and_a_pointwise_constraint_are_bounded_by_clopper_pearson() {
    let values: Vec<f64> = (1..=10).map(|i| f64::from(i) / 10.0).collect();
    // Three of ten above 0.75: the one-sided 95 % upper bound is 0.6066 (tables).
    let problem = ConstrainedProblem::builder()
        .objective(ErrorNorm, everywhere())
        .rate("r", ErrorNorm, everywhere(), 0.75, 0.01, 0.5)
        .pointwise("p", ErrorNorm, everywhere(), 2.0)
        .build()
        .unwrap();
    let s = scored(&problem, &values, 0.95);
    let r = s.get("r").unwrap().certificate.clone().unwrap();
    assert_eq!(r.method, Some(BoundMethod::ClopperPearson));
    assert!((r.upper.unwrap() - 0.606_58).abs() < 1e-4, "{r:?}");
    assert_eq!(r.confidence, Confidence::MetOnTheseRowsOnly);
    // None of ten above 2: the share above ε is at most 1 − 0.05^(1/10).
    let p = s.get("p").unwrap().certificate.clone().unwrap();
    let expected = 1.0 - 0.05f64.powf(0.1);
    assert!((p.upper.unwrap() - expected).abs() < 1e-9, "{p:?}");
    assert_eq!(p.confidence, Confidence::MetOnTheseRowsOnly);
    // A bad level is an error naming it.
    let rule = MetRule::new(Feasibility::default(), vec![]);
    let mut again = s.clone();
    let e = again.certify(1.0, &rule).unwrap_err().to_string();
    assert!(e.contains("confidence"), "{e}");
}

/// Over many seeded draws of 40 rows, the 90 % bound covers the true mean about 90 %
/// of the time (normal values: the t bound is exact there), and the Clopper–Pearson
/// bound at least 90 % (it is conservative).
#[test]
fn the_bounds_cover_the_true_value_at_their_level() {
    let problem = ConstrainedProblem::builder()
        .objective(ErrorNorm, everywhere())
        .constraint("c", ErrorNorm, everywhere(), 10.0)
        .rate("r", ErrorNorm, everywhere(), 1.2, 0.01, 1.0)
        .build()
        .unwrap();
    let (mut covered_t, mut covered_cp, draws) = (0, 0, 400);
    // P(N(1, 0.25²) > 1.2) = 1 − Φ(0.8).
    let p_above = 0.211_855;
    for seed in 0..draws {
        let mut rng = Rng::seed_from(seed);
        // 1 + 0.25 N(0, 1): positive for all practical purposes, so |f| = f.
        let values: Vec<f64> = (0..40).map(|_| 1.0 + 0.25 * rng.normal()).collect();
        let s = scored(&problem, &values, 0.9);
        let upper = |name: &str| s.get(name).unwrap().certificate.clone().unwrap().upper;
        covered_t += usize::from(upper("c").unwrap() >= 1.0);
        covered_cp += usize::from(upper("r").unwrap() >= p_above);
    }
    let share = |k: usize| k as f64 / draws as f64;
    assert!(
        (0.86..=0.94).contains(&share(covered_t)),
        "t: {}",
        share(covered_t)
    );
    assert!(
        share(covered_cp) >= 0.88,
        "Clopper–Pearson: {}",
        share(covered_cp)
    );
}

#[test]
fn an_equality_is_met_with_confidence_only_when_its_whole_interval_is() {
    let eq = |eps: f64| {
        ConstrainedProblem::builder()
            .objective(ErrorNorm, everywhere())
            .equality("e", ErrorNorm, everywhere(), eps)
            .build()
            .unwrap()
    };
    // No spread: the interval is the point.
    let same = scored(&eq(0.5), &[0.5; 8], 0.95);
    let c = same.get("e").unwrap().certificate.clone().unwrap();
    assert_eq!((c.lower, c.upper), (Some(0.5), Some(0.5)));
    assert_eq!(c.confidence, Confidence::MetWithConfidence);
    // 0.1 … 1.0 around ε = 0.55: the mean is ε, the interval ±0.16 is not within 0.1 %.
    let values: Vec<f64> = (1..=10).map(|i| f64::from(i) / 10.0).collect();
    let mean = held(&values).iter().sum::<f64>() / 10.0;
    let c = scored(&eq(mean), &values, 0.95)
        .get("e")
        .unwrap()
        .certificate
        .clone()
        .unwrap();
    let (lo, hi) = (c.lower.unwrap(), c.upper.unwrap());
    assert!(((hi + lo) / 2.0 - mean).abs() < 1e-6, "centred: {lo} {hi}");
    // t_{0.975} with 9 degrees of freedom is 2.262157.
    let x = held(&values);
    let sd = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 9.0).sqrt();
    assert!(((hi - lo) / 2.0 - 2.262_157 * sd / 10f64.sqrt()).abs() < 1e-5);
    assert_eq!(c.confidence, Confidence::MetOnTheseRowsOnly);
}
