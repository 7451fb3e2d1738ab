//! The normalized-error example (the paper's Eq. 5), run small: the constrained models
//! meet their constraints on held-out data.

use crate as example;

#[test]
fn constrained_models_meet_their_constraints_on_held_out_data() {
    let s = example::Settings::quick();
    let o = example::run(&s).expect("example runs");
    let (paper_eps, tight_eps) = (o.constrained.epsilon.unwrap(), o.tight.epsilon.unwrap());
    assert_eq!(
        (paper_eps, tight_eps),
        (0.1, 0.01),
        "the specs in constraints/ set ε"
    );
    for (t, eps) in [(&o.constrained, paper_eps), (&o.tight, tight_eps)] {
        let c = &t.report.constraints[0];
        eprintln!(
            "ε = {eps}: train {:.5}, held-out {:.5}, λ = {:.4}",
            c.value, t.held_out_constraint, c.lambda
        );
        // Feasible on the training data at the end of the run, and on held-out data from
        // the same distribution (a fifth of the samples).
        assert!(c.satisfied, "train {} > ε = {eps}", c.value);
        assert!(
            t.held_out_constraint <= eps,
            "held-out {} > ε = {eps}",
            t.held_out_constraint
        );
    }
    // At the paper's ε the constraint is slack and the small-label error sits far above
    // the tight ε; so the tight constraint must bind, which shows in its multiplier.
    assert!(o.tight.report.constraints[0].lambda > 0.0);
    assert!(o.constrained.held_out_constraint > tight_eps);
    // The pointwise version bounds every small label's error, not only their mean: far
    // fewer held-out small labels exceed ε than under the expectation constraint.
    let (n, pointwise) = example::small_label_violations(&o.pointwise.errors, 0.1, 0.1);
    let (_, expectation) = example::small_label_violations(&o.constrained.errors, 0.1, 0.1);
    eprintln!("small labels above ε: pointwise {pointwise}, expectation {expectation} of {n}");
    assert!(
        n > 0 && pointwise * 2 < expectation,
        "{pointwise} vs {expectation}"
    );
    assert_eq!(o.pointwise.report.pointwise.len(), 1);
    // The rate form: its report judges the true share of small training labels above τ.
    let r = &o.rate.report.constraints[0];
    eprintln!(
        "rate: share {:.4} (≤ 0.05?), λ = {:.4}, held-out share {:.4}",
        r.value,
        r.lambda,
        example::share_above(&o.rate)
    );
    assert!(r.value <= 0.05 + r.allowance + 0.02, "{r:?}");
    assert!(example::share_above(&o.rate) < example::share_above(&o.constrained));
    // The unconstrained run has no constraint and its history records every step.
    assert!(o.unconstrained.report.constraints.is_empty());
    assert_eq!(Some(o.unconstrained.history.records.len() as u64), s.steps);
}

#[test]
fn same_seed_same_history() {
    let s = example::Settings {
        samples: Some(1000),
        steps: Some(60),
        ..example::Settings::quick()
    };
    let a = example::run(&s).expect("runs");
    let b = example::run(&s).expect("runs");
    assert_eq!(a.constrained.history.records, b.constrained.history.records);
    assert_eq!(a.tight.errors, b.tight.errors);
}
