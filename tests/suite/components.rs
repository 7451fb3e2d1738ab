//! Component terms (the per-component reading of Eq. 5): regions with one indicator per
//! output component, functions with one value per component, their estimates and
//! gradients, checked against values worked by hand.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor, Var};
use suffice::prelude::*;
use suffice::problem::Term;

// Labels f and predictions φ, two output components. With δ = 0.1:
//   |f| ≥ δ  ->  [[0, 1], [1, 0], [1, 0], [1, 1]]
// Row 1's second label is exactly 0: only the floor keeps |φ − f|/|f| finite there.
const F: [[f32; 2]; 4] = [[0.05, 2.0], [-0.3, 0.0], [1.0, 0.02], [0.5, 0.4]];
const P: [[f32; 2]; 4] = [[0.15, 1.0], [0.0, 0.5], [1.5, 0.0], [0.55, 0.6]];

fn batch_of(rows: &[usize]) -> Batch {
    let zeros = [[0.0f32]; 4];
    Dataset::from_rows(&zeros, &zeros, &F)
        .unwrap()
        .batch(rows, &Device::Cpu)
        .unwrap()
}

fn prediction(rows: &[usize]) -> Var {
    let p: Vec<f32> = rows.iter().flat_map(|&i| P[i]).collect();
    Var::from_tensor(&Tensor::from_vec(p, (rows.len(), 2), &Device::Cpu).unwrap()).unwrap()
}

/// `(Σ h·I, count)` of a term and the gradient of the sum with respect to φ.
fn sums_and_grad(term: &Term, rows: &[usize]) -> (f32, f32, Vec<Vec<f32>>) {
    let (p, b) = (prediction(rows), batch_of(rows));
    let (s, c) = term.sums(p.as_tensor(), &b).unwrap();
    let grads = s.backward().unwrap();
    let g = grads
        .get(p.as_tensor())
        .map(|g| g.to_vec2::<f32>().unwrap())
        .unwrap_or_else(|| vec![vec![0.0; 2]; rows.len()]);
    (
        s.to_scalar::<f32>().unwrap(),
        c.to_scalar::<f32>().unwrap(),
        g,
    )
}

fn close(a: f32, b: f32) {
    assert!((a - b).abs() < 1e-5, "{a} vs {b}");
}

fn close_rows(a: &[Vec<f32>], b: &[[f32; 2]]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        close(x[0], y[0]);
        close(x[1], y[1]);
    }
}

const ALL: [usize; 4] = [0, 1, 2, 3];

#[test]
fn component_regions_give_one_indicator_per_component() {
    let b = batch_of(&ALL);
    let m = |r: &dyn Region| r.mask(&b).unwrap().to_vec2::<f32>().unwrap();
    let big = abs_at_least(Block::Target, 0.1).unwrap();
    assert_eq!(m(&big), [[0.0, 1.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]]);
    assert_eq!(
        m(&abs_below(Block::Target, 0.1).unwrap()),
        [[1.0, 0.0], [0.0, 1.0], [0.0, 1.0], [0.0, 0.0]]
    );
    assert_eq!(m(&big.not()), m(&abs_below(Block::Target, 0.1).unwrap()));
    // A row region combines with a component region component by component:
    // ‖f‖ < 0.5 holds in row 1 only.
    let row = norm_below(Block::Target, 0.5).unwrap();
    assert_eq!(
        m(&abs_below(Block::Target, 0.1).unwrap().and(row)),
        [[0.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.0, 0.0]]
    );
    assert_eq!(
        m(&components(Block::Target, [1]).unwrap().or(row)),
        [[0.0, 1.0], [1.0, 1.0], [0.0, 1.0], [0.0, 1.0]]
    );
    // A component past the block's width is a shape error, not a panic.
    let wide = components(Block::Target, [2]).unwrap();
    assert!(matches!(wide.mask(&b), Err(Error::Shape { .. })));
    assert!(components(Block::Target, Vec::<usize>::new()).is_err());
    assert!(components(Block::Target, [0, 0]).is_err());
    assert!(abs_below(Block::Target, 0.0).is_err());
}

#[test]
fn normalized_component_error_on_its_region_by_hand() {
    let term = Term::new(
        NormalizedAbsError::new(),
        abs_at_least(Block::Target, 0.1).unwrap(),
    );
    let (s, c, g) = sums_and_grad(&term, &ALL);
    // 1/2 + 0.3/0.3 + 0.5/1 + (0.05/0.5 + 0.2/0.4) over 5 (sample, component) pairs.
    close(s, 2.6);
    close(c, 5.0);
    // d/dφ_j = sign(φ_j − f_j)/|f_j| inside, exactly 0 outside (the zero label included).
    close_rows(&g, &[[0.0, -0.5], [1.0 / 0.3, 0.0], [1.0, 0.0], [2.0, 2.5]]);
    assert!(g.iter().flatten().all(|v| v.is_finite()));
}

#[test]
fn absolute_component_error_on_the_small_components_by_hand() {
    let term = Term::new(AbsError, abs_below(Block::Target, 0.1).unwrap());
    let (s, c, g) = sums_and_grad(&term, &ALL);
    close(s, 0.1 + 0.5 + 0.02);
    close(c, 3.0);
    close_rows(&g, &[[1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [0.0, 0.0]]);
}

#[test]
fn a_component_outside_its_region_in_every_row_counts_nothing() {
    // Rows 1 and 2: the second component is below δ in both, so it is outside
    // {|f_j| ≥ δ} in every row of the batch; row 1's label there is 0.
    let rows = [1, 2];
    let term = Term::new(
        NormalizedAbsError::new(),
        abs_at_least(Block::Target, 0.1).unwrap(),
    );
    let (s, c, g) = sums_and_grad(&term, &rows);
    close(s, 1.0 + 0.5);
    close(c, 2.0);
    close_rows(&g, &[[1.0 / 0.3, 0.0], [1.0, 0.0]]);
    // The same component selected alone: no pair inside, value 0, gradient 0, count 0.
    let second = abs_at_least(Block::Target, 0.1)
        .unwrap()
        .and(components(Block::Target, [1]).unwrap());
    let (s, c, g) = sums_and_grad(&Term::new(NormalizedAbsError::new(), second), &rows);
    assert_eq!((s, c), (0.0, 0.0));
    close_rows(&g, &[[0.0, 0.0], [0.0, 0.0]]);
}

#[test]
fn one_constraint_per_component_splits_the_sum() {
    let small = |j: usize| {
        abs_below(Block::Target, 0.1)
            .unwrap()
            .and(components(Block::Target, [j]).unwrap())
    };
    let (s0, c0, g0) = sums_and_grad(&Term::new(AbsError, small(0)), &ALL);
    let (s1, c1, g1) = sums_and_grad(&Term::new(AbsError, small(1)), &ALL);
    close(s0, 0.1);
    close(c0, 1.0);
    close(s1, 0.52);
    close(c1, 2.0);
    close_rows(&g0, &[[1.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]);
    close_rows(&g1, &[[0.0, 0.0], [0.0, 1.0], [0.0, -1.0], [0.0, 0.0]]);
}

#[test]
fn a_component_function_on_a_row_region_counts_every_component() {
    // ‖f‖ < 0.5 in row 1 only: |φ − f| = (0.3, 0.5), two values counted.
    let term = Term::new(AbsError, norm_below(Block::Target, 0.5).unwrap());
    let (s, c, g) = sums_and_grad(&term, &ALL);
    close(s, 0.8);
    close(c, 2.0);
    close_rows(&g, &[[0.0, 0.0], [1.0, 1.0], [0.0, 0.0], [0.0, 0.0]]);
}

#[test]
fn a_row_function_on_a_component_region_is_an_error() {
    let term = Term::new(ErrorNorm, abs_below(Block::Target, 0.1).unwrap());
    let p = prediction(&ALL);
    let err = term.sums(p.as_tensor(), &batch_of(&ALL)).unwrap_err();
    assert!(err.to_string().contains("component function"), "{err}");
}

#[test]
fn joint_and_conditional_estimates_of_the_per_component_eq5() {
    let problem = |estimator| {
        ConstrainedProblem::builder()
            .objective(
                NormalizedAbsError::new(),
                abs_at_least(Block::Target, 0.1).unwrap(),
            )
            .constraint(
                "small",
                AbsError,
                abs_below(Block::Target, 0.1).unwrap(),
                0.1,
            )
            .estimator(estimator)
            .build()
            .unwrap()
    };
    let (p, b) = (prediction(&ALL), batch_of(&ALL));
    let joint = problem(Estimator::Joint)
        .evaluate(p.as_tensor(), &b)
        .unwrap();
    // Joint: Σ_j E[h_j · I_Kj], the sum over pairs divided by the 4 rows.
    close(joint.objective.to_scalar::<f32>().unwrap(), 2.6 / 4.0);
    close(joint.constraints[0].to_scalar::<f32>().unwrap(), 0.62 / 4.0);
    let cond = problem(Estimator::Conditional)
        .evaluate(p.as_tensor(), &b)
        .unwrap();
    // Conditional: the mean over the (sample, component) pairs inside.
    close(cond.objective.to_scalar::<f32>().unwrap(), 2.6 / 5.0);
    close(cond.constraints[0].to_scalar::<f32>().unwrap(), 0.62 / 3.0);
    // Whole-data totals agree with the batch estimate.
    let pr = problem(Estimator::Conditional);
    let mut totals = suffice::problem::Totals::default();
    pr.accumulate(p.as_tensor(), &b, &mut totals).unwrap();
    let (obj, cons) = pr.finish(&totals);
    assert!((obj - 0.52).abs() < 1e-6 && (cons[0] - 0.62 / 3.0).abs() < 1e-6);
    // 5 and 3 of the 4 × 2 (sample, component) pairs are in the two regions.
    assert_eq!(totals.fractions_in_region(), [5.0 / 8.0, 3.0 / 8.0]);
}

#[test]
fn a_pointwise_component_constraint_is_refused_with_its_name() {
    let problem = ConstrainedProblem::builder()
        .objective(ErrorNorm, everywhere())
        .pointwise(
            "per_pair",
            AbsError,
            abs_below(Block::Target, 0.1).unwrap(),
            0.1,
        )
        .build()
        .unwrap();
    let (p, b) = (prediction(&ALL), batch_of(&ALL));
    let err = problem.evaluate(p.as_tensor(), &b).unwrap_err();
    assert!(err.to_string().contains("per_pair"), "{err}");
}

#[test]
fn the_toml_component_kinds_build_the_same_terms_as_rust() {
    use std::path::Path;
    use suffice::spec::{Experiment, Registry};
    let text = |region: &str| {
        format!(
            r#"name = "components"
[data]
kind = "generated"
generator = "multiscale"
samples = 16
[model]
hidden = [4]
[problem]
estimator = "conditional"
[problem.objective]
function = {{ kind = "normalized_abs_error" }}
region = {{ kind = "abs_at_least", block = "target", delta = 0.1 }}
[[problem.constraints]]
name = "small"
function = {{ kind = "abs_error" }}
region = {region}
epsilon = 0.1
[solver]
primal = {{ kind = "adam", lr = 1e-3 }}
dual = {{ kind = "gradient_ascent", lr = 0.05 }}
batch_size = 4
steps = 1
seed = 1
"#
        )
    };
    let parse = |t: &str| Experiment::parse(t, Path::new("spec.toml"), &Registry::default());
    let exp = parse(&text(
        r#"{ kind = "abs_below", block = "target", delta = 0.1 }"#,
    ))
    .unwrap();
    let (p, b) = (prediction(&ALL), batch_of(&ALL));
    let e = exp.problem().evaluate(p.as_tensor(), &b).unwrap();
    close(e.objective.to_scalar::<f32>().unwrap(), 2.6 / 5.0);
    close(e.constraints[0].to_scalar::<f32>().unwrap(), 0.62 / 3.0);
    // One component, declared in TOML.
    let one = parse(&text(
        r#"{ kind = "and", regions = [{ kind = "abs_below", block = "target", delta = 0.1 }, { kind = "components", block = "target", columns = [1] }] }"#,
    ))
    .unwrap();
    let e = one.problem().evaluate(p.as_tensor(), &b).unwrap();
    close(e.constraints[0].to_scalar::<f32>().unwrap(), 0.52 / 2.0);
    // A repeated column is refused with its field.
    let err = parse(&text(
        r#"{ kind = "components", block = "target", columns = [0, 0] }"#,
    ))
    .err()
    .unwrap();
    assert!(err.to_string().contains("columns"), "{err}");
}
