//! Regions, per-sample functions and the estimators of a constrained problem, on batches
//! small enough to check by hand.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use suffice::prelude::*;

fn batch() -> Batch {
    // Targets with norms 0, 0.05, 0.5, 5; states on a line; one action column.
    let states = [[-1.0f32, 0.0], [0.0, 0.0], [1.0, 0.5], [2.0, 2.0]];
    let actions = [[0.0f32], [1.0], [2.0], [3.0]];
    let targets = [[0.0f32, 0.0], [0.03, 0.04], [0.3, 0.4], [3.0, 4.0]];
    Dataset::from_rows(&states, &actions, &targets)
        .unwrap()
        .batch(&[0, 1, 2, 3], &Device::Cpu)
        .unwrap()
}

fn mask(r: &dyn Region) -> Vec<f32> {
    r.mask(&batch()).unwrap().to_vec1::<f32>().unwrap()
}

#[test]
fn built_in_regions() {
    let big = norm_at_least(Block::Target, 0.1).unwrap();
    assert_eq!(mask(&big), [0.0, 0.0, 1.0, 1.0]);
    assert_eq!(
        mask(&norm_below(Block::Target, 0.1).unwrap()),
        [1.0, 1.0, 0.0, 0.0]
    );
    assert_eq!(mask(&big.not()), [1.0, 1.0, 0.0, 0.0]);
    assert_eq!(mask(&everywhere()), [1.0; 4]);
    let boxed = in_box(Block::State, vec![0.0, f64::NEG_INFINITY], vec![1.0, 0.5]).unwrap();
    assert_eq!(mask(&boxed), [0.0, 1.0, 1.0, 0.0]);
    // s0 + s1 ≤ 1.5
    assert_eq!(
        mask(&half_space(Block::State, vec![1.0, 1.0], 1.5).unwrap()),
        [1.0, 1.0, 1.0, 0.0]
    );
    // The input block is state then action: a0 is column 2.
    assert_eq!(
        mask(&half_space(Block::Input, vec![0.0, 0.0, 1.0], 1.0).unwrap()),
        [1.0, 1.0, 0.0, 0.0]
    );
    let either =
        norm_at_least(Block::Target, 1.0)
            .unwrap()
            .or(in_box(Block::Action, vec![0.5], vec![1.5]).unwrap());
    assert_eq!(mask(&either), [0.0, 1.0, 0.0, 1.0]);
    let both = norm_at_least(Block::Target, 0.1)
        .unwrap()
        .and(half_space(Block::Action, vec![1.0], 2.5).unwrap());
    assert_eq!(mask(&both), [0.0, 0.0, 1.0, 0.0]);
    let custom = |b: &Batch| -> Result<Tensor> {
        Ok(b.block(Block::Action)
            .squeeze(1)?
            .ge(2.0)?
            .to_dtype(candle_core::DType::F32)?)
    };
    assert_eq!(mask(&custom), [0.0, 0.0, 1.0, 1.0]);
}

#[test]
fn bad_region_parameters_are_refused() {
    assert!(norm_at_least(Block::Target, 0.0).is_err());
    assert!(norm_below(Block::Target, f64::NAN).is_err());
    assert!(in_box(Block::State, vec![1.0], vec![0.0]).is_err());
    assert!(in_box(Block::State, vec![1.0], vec![2.0, 3.0]).is_err());
    assert!(half_space(Block::State, vec![f64::INFINITY], 0.0).is_err());
    // A box of the wrong width is a shape error at evaluation, not a panic.
    let narrow = in_box(Block::State, vec![0.0], vec![1.0]).unwrap();
    assert!(matches!(narrow.mask(&batch()), Err(Error::Shape { .. })));
}

fn values(f: &dyn SampleFn, pred: &[[f32; 2]; 4]) -> Vec<f32> {
    let p: Vec<f32> = pred.iter().flatten().copied().collect();
    let p = Tensor::from_vec(p, (4, 2), &Device::Cpu).unwrap();
    f.eval(&p, &batch()).unwrap().to_vec1::<f32>().unwrap()
}

fn assert_close(a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-5 * (1.0 + y.abs()), "{a:?} vs {b:?}");
    }
}

#[test]
fn built_in_functions() {
    // Predictions off by (0.3, 0.4) everywhere: error norm 0.5.
    let pred = [[0.3, 0.4], [0.33, 0.44], [0.6, 0.8], [3.3, 4.4]];
    assert_close(&values(&ErrorNorm, &pred), &[0.5; 4]);
    assert_close(&values(&SquaredError, &pred), &[0.25; 4]);
    // ‖f‖ = 0 (floored at 1e-6), 0.05, 0.5, 5.
    assert_close(
        &values(&NormalizedError::new(), &pred),
        &[0.5e6, 10.0, 1.0, 0.1],
    );
    // Huber δ = 0.35: component 0.3 → ½·0.09 = 0.045; 0.4 → 0.35·(0.4 − 0.175) = 0.07875.
    assert_close(&values(&Huber::new(0.35).unwrap(), &pred), &[0.12375; 4]);
    let wrong = Tensor::zeros((4, 3), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(matches!(
        ErrorNorm.eval(&wrong, &batch()),
        Err(Error::Shape { .. })
    ));
}

#[test]
fn joint_and_conditional_estimators() {
    let make = |estimator| {
        ConstrainedProblem::builder()
            .objective(ErrorNorm, norm_at_least(Block::Target, 0.1).unwrap())
            .constraint(
                "small",
                SquaredError,
                norm_below(Block::Target, 0.1).unwrap(),
                0.1,
            )
            .estimator(estimator)
            .build()
            .unwrap()
    };
    // Errors: rows 0..4 have error norms 1, 2, 3, 4.
    let target = batch().target().to_vec2::<f32>().unwrap();
    let pred: Vec<f32> = target
        .iter()
        .enumerate()
        .flat_map(|(i, r)| [r[0] + (i + 1) as f32, r[1]])
        .collect();
    let pred = Tensor::from_vec(pred, (4, 2), &Device::Cpu).unwrap();
    let scalar = |t: &Tensor| t.to_scalar::<f32>().unwrap();
    let joint = make(Estimator::Joint).evaluate(&pred, &batch()).unwrap();
    assert!((scalar(&joint.objective) - (3.0 + 4.0) / 4.0).abs() < 1e-5);
    assert!((scalar(&joint.constraints[0]) - (1.0 + 4.0) / 4.0).abs() < 1e-5);
    let cond = make(Estimator::Conditional)
        .evaluate(&pred, &batch())
        .unwrap();
    assert!((scalar(&cond.objective) - 3.5).abs() < 1e-5);
    assert!((scalar(&cond.constraints[0]) - 2.5).abs() < 1e-5);
}

#[test]
fn empty_region_gives_a_finite_zero() {
    // No target has norm ≥ 100, and the normalized error is infinite-prone outside it.
    for estimator in [Estimator::Joint, Estimator::Conditional] {
        let p = ConstrainedProblem::builder()
            .objective(
                NormalizedError::new(),
                norm_at_least(Block::Target, 100.0).unwrap(),
            )
            .estimator(estimator)
            .build()
            .unwrap();
        let pred = Tensor::full(1e30f32, (4, 2), &Device::Cpu).unwrap();
        let e = p.evaluate(&pred, &batch()).unwrap();
        assert_eq!(
            e.objective.to_scalar::<f32>().unwrap(),
            0.0,
            "{estimator:?}"
        );
    }
}

#[test]
fn masked_out_infinities_do_not_poison_the_gradient() {
    let p = ConstrainedProblem::builder()
        .objective(
            |pred: &Tensor, b: &Batch| -> Result<Tensor> {
                // 1/‖f‖ is infinite for the zero label in row 0, which the region excludes.
                let inv = b.target().sqr()?.sum(1)?.sqrt()?.recip()?;
                Ok(pred.sum(1)?.mul(&inv)?)
            },
            norm_at_least(Block::Target, 0.01).unwrap(),
        )
        .build()
        .unwrap();
    let pred = candle_core::Var::zeros((4, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
    let e = p.evaluate(pred.as_tensor(), &batch()).unwrap();
    assert!(e.objective.to_scalar::<f32>().unwrap().is_finite());
    let g = e.objective.backward().unwrap();
    let grad = g.get(pred.as_tensor()).unwrap().to_vec2::<f32>().unwrap();
    assert!(grad.iter().flatten().all(|v| v.is_finite()), "{grad:?}");
    assert_eq!(grad[0], [0.0, 0.0]);
}

#[test]
fn builder_validates_constraints() {
    let base = || ConstrainedProblem::builder().objective(ErrorNorm, everywhere());
    let cases: Vec<(ProblemResult, &str)> = vec![
        (ConstrainedProblem::builder().build(), "objective"),
        (
            base()
                .constraint("a", ErrorNorm, everywhere(), -0.1)
                .build(),
            "constraints[0].epsilon",
        ),
        (
            base()
                .constraint("a", ErrorNorm, everywhere(), f64::INFINITY)
                .build(),
            "constraints[0].epsilon",
        ),
        (
            base().constraint(" ", ErrorNorm, everywhere(), 0.1).build(),
            "constraints[0].name",
        ),
        (
            base()
                .constraint("a", ErrorNorm, everywhere(), 0.1)
                .constraint("a", ErrorNorm, everywhere(), 0.2)
                .build(),
            "constraints[1].name",
        ),
    ];
    for (r, want) in cases {
        match r {
            Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, want),
            Err(e) => panic!("{want}: {e}"),
            Ok(_) => panic!("{want}: accepted"),
        }
    }
}

type ProblemResult = Result<ConstrainedProblem>;

/// Declares itself everywhere but has no mask: a term must not ask for one.
struct NoMask;

impl Region for NoMask {
    fn mask(&self, _: &Batch) -> Result<Tensor> {
        Err(Error::invalid("mask", "read"))
    }
    fn is_everywhere(&self) -> bool {
        true
    }
}

#[test]
fn a_region_holding_every_row_skips_its_mask_and_counts_as_the_mask_would() {
    let pred = Tensor::new(&[[1f32, 0.], [0., 1.], [2., 2.], [0., 0.]], &Device::Cpu).unwrap();
    for estimator in [Estimator::Joint, Estimator::Conditional] {
        let with = |region: &dyn Fn() -> suffice::region::SharedRegion| {
            ConstrainedProblem::builder()
                .objective(ErrorNorm, region())
                .constraint("c", AbsError, region(), 0.1)
                .estimator(estimator)
                .build()
                .unwrap()
                .evaluate(&pred, &batch())
                .unwrap()
        };
        let skipped = with(&|| NoMask.shared());
        // Every row by its mask (a closure does not declare itself everywhere).
        let ones = |b: &Batch| -> Result<Tensor> {
            Ok(Tensor::ones(
                b.len(),
                candle_core::DType::F32,
                &Device::Cpu,
            )?)
        };
        let masked = with(&|| ones.shared());
        let v = |t: &Tensor| t.to_scalar::<f32>().unwrap();
        assert_eq!(v(&skipped.objective), v(&masked.objective));
        assert_eq!(v(&skipped.constraints[0]), v(&masked.constraints[0]));
    }
    // The mask path itself still runs for a region that is not everywhere.
    let p = ConstrainedProblem::builder()
        .objective(ErrorNorm, |_: &Batch| -> Result<Tensor> {
            Err(Error::invalid("mask", "read"))
        })
        .build()
        .unwrap();
    assert!(p.evaluate(&pred, &batch()).is_err());
}

/// `‖φ − f‖`, counting its evaluations.
struct Counted(std::sync::atomic::AtomicUsize);

impl SampleFn for Counted {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> suffice::Result<Tensor> {
        self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        ErrorNorm.eval(prediction, batch)
    }
}

#[test]
fn constraints_on_one_shared_function_and_region_are_evaluated_once_per_batch() {
    let b = batch();
    let prediction = candle_core::Var::from_tensor(&(b.target() * 0.5).unwrap()).unwrap();
    let shared = std::sync::Arc::new(Counted(Default::default()));
    let big: std::sync::Arc<dyn Region> =
        std::sync::Arc::new(norm_at_least(Block::Target, 0.1).unwrap());
    let problem = |h: &dyn Fn() -> std::sync::Arc<Counted>| {
        ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .constraint("a", h(), everywhere(), 0.1)
            .constraint("b", h(), everywhere(), 0.2)
            .constraint("c", h(), big.clone(), 0.3)
            .constraint("d", h(), big.clone(), 0.4)
            .build()
            .unwrap()
    };
    let one = problem(&|| shared.clone());
    let eval = one.evaluate(prediction.as_tensor(), &b).unwrap();
    // Once everywhere, once on `big`: two evaluations for four constraints.
    assert_eq!(shared.0.load(std::sync::atomic::Ordering::Relaxed), 2);
    let own = problem(&|| std::sync::Arc::new(Counted(Default::default())));
    let apart = own.evaluate(prediction.as_tensor(), &b).unwrap();
    let values = |e: &suffice::problem::Evaluation| -> Vec<f32> {
        e.constraints
            .iter()
            .map(|t| t.to_scalar::<f32>().unwrap())
            .collect()
    };
    assert_eq!(values(&eval), values(&apart));
    assert_ne!(values(&eval)[0], values(&eval)[2]);
    // The same gradient, up to the order its parts are added in.
    let grad = |e: &suffice::problem::Evaluation| -> Vec<f32> {
        let sum = e
            .constraints
            .iter()
            .fold(e.objective.clone(), |a, t| (a + t).unwrap());
        let g = sum.backward().unwrap();
        g.get(prediction.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
    };
    for (x, y) in grad(&eval).iter().zip(grad(&apart)) {
        assert!((x - y).abs() <= 1e-6 * y.abs().max(1.0), "{x} vs {y}");
    }
}

/// Closures given names print as those names in scores and reports, not as "custom".
#[test]
fn named_closures_describe_themselves_in_scores() {
    use suffice::data::Batch;
    let speed = |p: &candle_core::Tensor, b: &Batch| -> Result<candle_core::Tensor> {
        Ok(p.sub(b.target())?.abs()?.sum(1)?)
    };
    let slow = |b: &Batch| -> Result<candle_core::Tensor> {
        let s = b.block(Block::State).narrow(1, 0, 1)?.squeeze(1)?;
        Ok(s.abs()?.lt(0.5)?.to_dtype(b.target().dtype())?)
    };
    let problem = ConstrainedProblem::builder()
        .objective(ErrorNorm, everywhere())
        .constraint(
            "slow",
            speed.named("velocity error"),
            slow.named("|s₀| < 0.5"),
            1.0,
        )
        .build()
        .unwrap();
    let rows: Vec<[f32; 1]> = (0..8).map(|i| [i as f32 / 8.0]).collect();
    let data = Dataset::from_rows(&rows, &rows, &rows).unwrap();
    let model = |x: &candle_core::Tensor| x.narrow(1, 0, 1);
    let rule = MetRule::new(Feasibility::default(), vec![]);
    let s = evaluate(&problem, &model, &data, &candle_core::Device::Cpu, &rule).unwrap();
    let t = s.get("slow").unwrap();
    assert_eq!(
        (t.function.as_str(), t.region.as_str()),
        ("velocity error", "|s₀| < 0.5")
    );
    assert_eq!(t.in_region, 4.0);
    assert!(s.to_string().contains("velocity error"));
}
