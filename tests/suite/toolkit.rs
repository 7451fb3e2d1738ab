//! The constrained-learning toolkit (issue #12): equality constraints, feasibility with a
//! tolerance, the duality-gap estimate, extragradient, per-constraint dual rules, stacked
//! constraints and rate constraints, each against a solution worked out by hand.

#![allow(clippy::unwrap_used)]

use crate::common;

use candle_core::{DType, Device, Tensor, Var};
use common::Qp;
use std::collections::BTreeMap;
use suffice::prelude::*;
use suffice::problem::Sense;
use suffice::solver::{Feasibility, UpdateOrder};

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

fn sgd(lr: f64, dual: DualConfig, order: UpdateOrder) -> PrimalDual {
    PrimalDualConfig {
        primal: PrimalConfig::sgd(lr),
        dual,
        order,
        ..Default::default()
    }
    .build()
    .unwrap()
}

/// `min (x − 2)²  s.t.  x ≤ 1`: x* = 1, λ* = 2, P* = D* = 1.
fn scalar_qp() -> Qp {
    Qp::new(vec![2.0], vec![vec![1.0]], vec![1.0], &[0.0])
}

#[test]
fn binding_constraints_at_the_optimum_are_met_in_f32_and_f64() {
    // The issue's case: a binding ε that is not a round number, and a negative one.
    let b = vec![-0.7252981934759707, 0.3];
    for dtype in [DType::F32, DType::F64] {
        let mut qp = Qp::in_dtype(
            vec![1.0, 1.0],
            vec![vec![1.0, 0.0], vec![0.0, 1.0]],
            b.clone(),
            &[0.0, 0.0],
            dtype,
        );
        let mut pd = sgd(
            0.1,
            DualConfig::GradientAscent { lr: 0.2 },
            UpdateOrder::Simultaneous,
        );
        let report = Trainer::new(&mut qp, &mut pd)
            .max_steps(4000)
            .run()
            .unwrap();
        assert!(report.feasible(), "{dtype:?}: {report}");
        assert!(report.infeasible.is_empty(), "{dtype:?}: {report}");
        let text = report.to_string();
        // Value and tolerance are printed alike (six significant digits).
        assert!(text.contains("ε = -0.725298"), "{text}");
        // Judged to the last bit instead, rounding decides (as the issue measured).
        let c = &report.constraints[0];
        assert!(c.allowance > 0.0 && (c.value - c.epsilon).abs() <= c.allowance);
        let exact = report
            .constraints
            .iter()
            .all(|c| Feasibility::EXACT.met(c.sense, c.value, c.epsilon));
        // Here both precisions land a few ulps above ε: without the tolerance the run
        // would be reported infeasible (and the CLI would exit 3).
        assert!(
            !exact,
            "{dtype:?}: rounding no longer lands above ε; pick another case"
        );
    }
}

#[test]
fn an_equality_problem_converges_stops_and_is_reported_met() {
    // min ‖x − c‖² s.t. x0 + x1 = 1, x0 − x1 ≤ 0.2.
    let mut qp = Qp::new(
        vec![2.0, 0.0],
        vec![vec![1.0, 1.0], vec![1.0, -1.0]],
        vec![1.0, 0.2],
        &[0.0, 0.0],
    )
    .with_equalities(&[0]);
    let (x_star, l_star) = common::kkt_mixed(&qp.c, &qp.a, &qp.b, &[true, false]).unwrap();
    let mut pd = sgd(
        0.1,
        DualConfig::GradientAscent { lr: 0.2 },
        UpdateOrder::Simultaneous,
    );
    let report = Trainer::new(&mut qp, &mut pd)
        .max_steps(20_000)
        .until_converged(200, 1e-9)
        .run()
        .unwrap();
    assert!(report.steps < 20_000, "never converged: {report}");
    assert!(report.feasible(), "{report}");
    assert_eq!(report.constraints[0].sense, Sense::Equal);
    assert!(report.to_string().contains(" = ε = 1.00000"), "{report}");
    for (x, s) in qp.x().iter().zip(&x_star) {
        assert!((x - s).abs() < 1e-5, "{x} vs {s}");
    }
    for (l, s) in pd.lambda().iter().zip(&l_star) {
        assert!((l - s).abs() < 1e-4, "{l} vs {s}");
    }
    // Both bind: the equality's multiplier is not zero.
    assert!(l_star[0].abs() > 0.1 && l_star[1] > 0.1, "{l_star:?}");
}

#[test]
fn the_duality_gap_estimate_is_zero_at_a_kkt_point_and_bounds_p_star_below() {
    let mut qp = scalar_qp();
    let mut pd = sgd(
        0.1,
        DualConfig::GradientAscent { lr: 0.5 },
        UpdateOrder::Simultaneous,
    );
    let report = Trainer::new(&mut qp, &mut pd)
        .max_steps(3000)
        .duality_gap(500)
        .run()
        .unwrap();
    let g = report.duality_gap.clone().unwrap();
    assert!((g.primal.unwrap() - 1.0).abs() < 1e-6, "{g:?}");
    assert!((g.dual - 1.0).abs() < 1e-6, "{g:?}");
    assert!(g.gap.unwrap().abs() < 1e-6, "{g:?}");
    // The descent ran on a copy: the trained x is still x* = 1.
    assert!((qp.x()[0] - 1.0).abs() < 1e-6);
    // λ held at 1: d(1) = min (x − 2)² + (x − 1) = 0.75 at x = 1.5, below P* = 1; the
    // final iterate x = 1.5 is infeasible, so there is no primal value to compare.
    let mut qp = scalar_qp();
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.1),
        dual: DualConfig::GradientAscent { lr: 0.0 },
        lambda0: 1.0,
        ..Default::default()
    }
    .build()
    .unwrap();
    let report = Trainer::new(&mut qp, &mut pd)
        .max_steps(500)
        .duality_gap(500)
        .run()
        .unwrap();
    let g = report.duality_gap.clone().unwrap();
    assert!((g.dual - 0.75).abs() < 1e-9 && g.dual <= 1.0, "{g:?}");
    assert_eq!((g.primal, g.gap), (None, None));
    assert!(g.descent_still_moving.abs() < 1e-9);
    assert!(
        report.to_string().contains("no feasible iterate"),
        "{report}"
    );
}

#[test]
fn extragradient_step_by_hand() {
    // x0 = 0, λ0 = 1, SGD 0.1, ascent 0.5. Trial: ∇x = 2(0 − 2) + 1 = −3 → x' = 0.3,
    // λ' = [1 + 0.5 (0 − 1)]_+ = 0.5. At (x', λ'): ∇x = 2(0.3 − 2) + 0.5 = −2.9 → x1 = 0.29;
    // slack 0.3 − 1 = −0.7 → λ1 = 1 + 0.5 (−0.7) = 0.65.
    let mut qp = scalar_qp();
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.1),
        dual: DualConfig::GradientAscent { lr: 0.5 },
        lambda0: 1.0,
        order: UpdateOrder::Extragradient,
        ..Default::default()
    }
    .build()
    .unwrap();
    let r = pd.step(&mut qp).unwrap();
    assert!(close(qp.x()[0], 0.29), "{:?}", qp.x());
    assert!(close(r.lambda[0], 0.65), "{:?}", r.lambda);
    assert!(close(r.objective, 4.0) && close(r.constraints[0], 0.0));
}

/// `min 0 s.t. x = 0`: the Lagrangian `λ x` is bilinear. Simultaneous gradient steps
/// spiral out of the saddle (each multiplies `x² + λ²` by `1 + η²`); extragradient
/// spirals in.
#[test]
fn extragradient_converges_on_a_bilinear_saddle_where_simultaneous_does_not() {
    struct Bilinear(Var);
    impl StochasticProblem for Bilinear {
        fn constraint_names(&self) -> Vec<String> {
            vec!["x_is_0".into()]
        }
        fn tolerances(&self) -> Vec<f64> {
            vec![0.0]
        }
        fn senses(&self) -> Vec<Sense> {
            vec![Sense::Equal]
        }
        fn params(&self) -> Vec<Var> {
            vec![self.0.clone()]
        }
        fn draw(&mut self) -> Result<()> {
            Ok(())
        }
        fn evaluate(&self) -> Result<Evaluation> {
            let x = self.0.as_tensor();
            Ok(Evaluation::new(
                x.affine(0.0, 0.0)?.sum_all()?,
                vec![x.sum_all()?],
            ))
        }
    }
    let radius = |order| {
        let mut p =
            Bilinear(Var::from_tensor(&Tensor::new(&[1.0f64], &Device::Cpu).unwrap()).unwrap());
        let mut pd = PrimalDualConfig {
            primal: PrimalConfig::sgd(0.1),
            dual: DualConfig::GradientAscent { lr: 0.1 },
            order,
            ..Default::default()
        }
        .build()
        .unwrap();
        Trainer::new(&mut p, &mut pd).max_steps(500).run().unwrap();
        let x = p.0.as_tensor().to_vec1::<f64>().unwrap()[0];
        (x * x + pd.lambda()[0].powi(2)).sqrt()
    };
    let (sim, extra) = (
        radius(UpdateOrder::Simultaneous),
        radius(UpdateOrder::Extragradient),
    );
    assert!(sim > 2.0, "simultaneous: {sim}");
    assert!(extra < 0.2, "extragradient: {extra}");
}

#[test]
fn per_constraint_dual_rules_step_by_hand() {
    // Slacks at x = 0 are A·0 − b = (1, 2): λ = (0.1 · 1, 1.0 · 2) after one step.
    let mut qp = Qp::new(
        vec![0.0, 0.0],
        vec![vec![1.0, 0.0], vec![0.0, 1.0]],
        vec![-1.0, -2.0],
        &[0.0, 0.0],
    );
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.01),
        dual: DualConfig::GradientAscent { lr: 0.1 },
        per_constraint: BTreeMap::from([(
            "row1".to_string(),
            DualConfig::AugmentedLagrangian { rho: 1.0 },
        )]),
        ..Default::default()
    }
    .build()
    .unwrap();
    let r = pd.step(&mut qp).unwrap();
    assert!(
        close(r.lambda[0], 0.1) && close(r.lambda[1], 2.0),
        "{:?}",
        r.lambda
    );
    assert_eq!(
        pd.rules(),
        vec![
            ("gradient_ascent", vec![0]),
            ("augmented_lagrangian", vec![1])
        ]
    );
    // A rule for a constraint that does not exist is an error at the first step.
    let mut bad = PrimalDualConfig {
        per_constraint: BTreeMap::from([("nope".to_string(), DualConfig::default())]),
        ..Default::default()
    }
    .build()
    .unwrap();
    let err = bad.step(&mut qp).unwrap_err().to_string();
    assert!(err.contains("per_constraint.nope"), "{err}");
    // The resilient rule cannot take an equality.
    let mut eq = Qp::new(vec![0.0], vec![vec![1.0]], vec![0.5], &[0.0]).with_equalities(&[0]);
    let mut res = PrimalDualConfig {
        dual: DualConfig::Resilient {
            lr: 0.1,
            lr_u: 0.1,
            cost: suffice::solver::RelaxationCost::Quadratic { alpha: 1.0 },
        },
        ..Default::default()
    }
    .build()
    .unwrap();
    let err = res.step(&mut eq).unwrap_err().to_string();
    assert!(err.contains("cannot take the equality"), "{err}");
}

#[test]
fn stacked_constraints_give_the_same_steps_as_one_tensor_each() {
    let make = |stacked| {
        let mut qp = Qp::three_rows();
        qp.stacked = stacked;
        qp
    };
    for dual in [
        DualConfig::GradientAscent { lr: 0.3 },
        DualConfig::AugmentedLagrangian { rho: 0.7 },
    ] {
        let (mut a, mut b) = (make(false), make(true));
        let mut pa = sgd(0.05, dual.clone(), UpdateOrder::Simultaneous);
        let mut pb = sgd(0.05, dual.clone(), UpdateOrder::Simultaneous);
        for _ in 0..50 {
            let (ra, rb) = (pa.step(&mut a).unwrap(), pb.step(&mut b).unwrap());
            assert_eq!(ra, rb);
        }
        assert_eq!(a.x(), b.x());
    }
}

/// A constant prediction `b` for every row.
struct Constant(Var);

impl candle_nn::Module for Constant {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        self.0
            .as_tensor()
            .reshape((1, 1))?
            .broadcast_as((x.dim(0)?, 1))?
            .contiguous()
    }
}

/// Labels `y` spread evenly over [0, 1) and the signed error `h = b − y`.
fn uniform_labels(n: usize) -> Dataset {
    let y: Vec<[f32; 1]> = (0..n).map(|i| [(i as f32 + 0.5) / n as f32]).collect();
    let s: Vec<[f32; 1]> = vec![[0.0]; n];
    Dataset::from_rows(&s, &s, &y).unwrap()
}

fn signed_error(pred: &Tensor, batch: &Batch) -> Result<Tensor> {
    Ok(pred.sub(batch.target())?.flatten_all()?)
}

/// `min E[(b − y)²]  s.t.  P(b − y > 0) ≤ q` with `y ~ U(0, 1)`: `P(y < b) = b`, so the
/// answer is `b* = min(q, 1/2)`. The dual step sees the true share; the primal step only
/// the hinge, which alone would stop short of the boundary.
#[test]
fn a_rate_constraint_reaches_its_known_answer() {
    let q = 0.2;
    let train = |problem: ConstrainedProblem| {
        let b = Var::from_tensor(&Tensor::new(&[0.5f32], &Device::Cpu).unwrap()).unwrap();
        let mut learning = ModelLearning::new(
            problem,
            Constant(b.clone()),
            vec![b.clone()],
            uniform_labels(1000),
            1000,
            1,
            &Device::Cpu,
        )
        .unwrap();
        let mut pd = sgd(
            0.05,
            DualConfig::GradientAscent { lr: 0.5 },
            UpdateOrder::Simultaneous,
        );
        let report = Trainer::new(&mut learning, &mut pd)
            .max_steps(4000)
            .run()
            .unwrap();
        (b.as_tensor().to_vec1::<f32>().unwrap()[0] as f64, report)
    };
    let (b, report) = train(
        ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .rate("share_above", signed_error, everywhere(), 0.0, 0.05, q)
            .build()
            .unwrap(),
    );
    assert!((b - q).abs() < 0.01, "b = {b}, want {q}: {report}");
    // The report judges the true share, not the surrogate.
    let c = &report.constraints[0];
    assert!(
        (c.value - (b * 1000.0).round() / 1000.0).abs() < 2e-3,
        "{c:?} at b = {b}"
    );
    assert!(c.lambda > 0.0);
    // The hinge as an ordinary constraint: E[hinge] = b + b²/(2w) + w/2 = q at b ≈ 0.091,
    // far inside the boundary the rate asks for.
    let h: suffice::function::SharedFn = std::sync::Arc::new(signed_error);
    let (b_hinge, _) = train(
        ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .constraint(
                "hinge",
                suffice::problem::HingeAbove::new(h, 0.0, 0.05),
                everywhere(),
                q,
            )
            .estimator(Estimator::Conditional)
            .build()
            .unwrap(),
    );
    assert!(
        (b_hinge - 0.0914).abs() < 0.01,
        "hinge alone: b = {b_hinge}"
    );
    // The unconstrained answer would be b = 0.5.
    let tight = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .rate("bad", signed_error, everywhere(), 0.0, 0.0, q)
        .build();
    assert!(tight.unwrap_err().to_string().contains("width > 0"));
}

#[test]
fn specs_declare_equalities_rates_per_constraint_rules_and_tolerances() {
    use std::path::Path;
    use suffice::spec::{Experiment, Registry};
    let text = r#"name = "toolkit"
[data]
kind = "generated"
generator = "multiscale"
samples = 64
[model]
hidden = [8]
[problem.objective]
function = { kind = "squared_error" }
[[problem.constraints]]
name = "mean_error"
function = { kind = "error_norm" }
epsilon = -0.5
sense = "equal"
[[problem.constraints]]
name = "share_above"
function = { kind = "error_norm" }
rate = { threshold = 0.1, width = 0.05 }
epsilon = 0.05
dual = { kind = "gradient_ascent", lr = 0.5 }
[solver]
primal = { kind = "adam", lr = 1e-3 }
batch_size = 16
steps = 3
feasibility = { atol = 1e-5, rtol = 0.01 }
gap_steps = 10
"#;
    let reg = Registry::default();
    let exp = Experiment::parse(text, Path::new("t.toml"), &reg).unwrap();
    let cs = exp.problem().constraints();
    assert_eq!((cs[0].sense, cs[1].sense), (Sense::Equal, Sense::AtMost));
    assert!(cs[1].exact.is_some() && cs[0].exact.is_none());
    assert_eq!(exp.solver().per_constraint.len(), 1);
    assert_eq!(exp.spec().solver.feasibility.rtol, 0.01);
    for (from, to, field) in [
        (
            "width = 0.05",
            "width = 0.0",
            "problem.constraints[1].rate.width",
        ),
        (
            "epsilon = 0.05",
            "epsilon = 1.5",
            "problem.constraints[1].epsilon",
        ),
        (
            "lr = 0.5 }",
            "lr = -0.5 }",
            "problem.constraints[1].dual.lr",
        ),
        ("rtol = 0.01", "rtol = -1.0", "solver.feasibility"),
        ("sense = \"equal\"", "sense = \"above\"", "sense"),
    ] {
        let bad = text.replace(from, to);
        let err = Experiment::parse(&bad, Path::new("t.toml"), &reg)
            .unwrap_err()
            .to_string();
        assert!(err.contains(field), "{from} → {to}: {err}");
    }
    // A negative target is an equality's privilege.
    let bad = text.replace("sense = \"equal\"", "");
    assert!(Experiment::parse(&bad, Path::new("t.toml"), &reg).is_err());
}

#[test]
fn an_equality_multiplier_below_zero_survives_a_checkpoint() {
    let data = suffice::data::synthetic::multiscale(200, 3).unwrap();
    let build = |seed| {
        let problem = ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .equality("error_is_5", ErrorNorm, everywhere(), 5.0)
            .build()
            .unwrap();
        let varmap = candle_nn::VarMap::new();
        let cfg = MlpConfig {
            input: data.dim(Block::Input),
            hidden: vec![8],
            output: data.dim(Block::Target),
            activation: Activation::Tanh,
        };
        let net = Mlp::seeded(&cfg, &varmap, "net", seed, &Device::Cpu).unwrap();
        let l = ModelLearning::new(
            problem,
            net,
            varmap.all_vars(),
            data.clone(),
            50,
            1,
            &Device::Cpu,
        )
        .unwrap();
        (l, varmap)
    };
    let (mut l, varmap) = build(1);
    let mut pd = PrimalDualConfig::default().build().unwrap();
    let path = std::env::temp_dir().join(format!("suffice-eq-{}.st", std::process::id()));
    Trainer::new(&mut l, &mut pd)
        .max_steps(20)
        .checkpoint_every(20, &path, &varmap)
        .run()
        .unwrap();
    assert!(
        pd.lambda()[0] < 0.0,
        "the error is below 5: λ < 0, got {:?}",
        pd.lambda()
    );
    let (mut l2, varmap2) = build(2);
    let mut pd2 = PrimalDualConfig::default().build().unwrap();
    suffice::solver::checkpoint::resume(&path, &varmap2, &mut pd2, &mut l2, &Default::default())
        .unwrap();
    assert_eq!(pd2.lambda(), pd.lambda());
    let _ = std::fs::remove_file(&path);
}
