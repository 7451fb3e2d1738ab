//! A user's own code, first class: models from TOML through the registry, masks checked,
//! empty regions never "met", per-constraint tolerances (the training controls are in
//! `training_controls.rs`).

#![allow(clippy::unwrap_used)]

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarMap;
use suffice::prelude::*;
use suffice::problem::Verdict;
use suffice::spec::{Experiment, ModelContext, Registry};

fn data(n: usize, seed: u64) -> Dataset {
    suffice::data::synthetic::multiscale(n, seed).unwrap()
}

/// A user's network from `suffice::nn`: linear → tanh → layer norm → linear, plus a skip.
struct Net(
    suffice::nn::Linear,
    suffice::nn::LayerNorm,
    suffice::nn::Linear,
    suffice::nn::Linear,
);

impl Module for Net {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.1.forward(&self.0.forward(x)?.tanh()?)?;
        self.2.forward(&h)? + self.3.forward(x)?
    }
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Width {
    width: usize,
}

fn build(ctx: &ModelContext) -> Result<Net> {
    let Width { width } = ctx.options()?;
    let vb = &ctx.vb;
    Ok(Net(
        suffice::nn::linear(ctx.input, width, vb.pp("a"))?,
        suffice::nn::layer_norm(width, 1e-5, vb.pp("n"))?,
        suffice::nn::linear(width, ctx.output, vb.pp("b"))?,
        suffice::nn::linear(ctx.input, ctx.output, vb.pp("skip"))?,
    ))
}

const SPEC: &str = r#"name = "user"
[data]
kind = "generated"
generator = "multiscale"
samples = 512
held_out = 0.25
[model]
kind = "custom"
name = "net"
options = { width = 16 }
[problem.objective]
function = { kind = "custom", name = "double_sq" }
[[problem.constraints]]
name = "small"
function = { kind = "error_norm" }
region = { kind = "custom", name = "small_labels" }
epsilon = 0.5
[solver]
primal = { kind = "adam", lr = 1e-2 }
batch_size = 64
steps = 40
seed = 3
"#;

fn registry() -> Registry {
    let mut r = Registry::default();
    r.register_model("net", build)
        .register_model("wide", |ctx: &ModelContext| {
            Ok(suffice::nn::linear(
                ctx.input,
                ctx.output + 2,
                ctx.vb.pp("l"),
            )?)
        })
        .register_function("double_sq", |p: &Tensor, b: &Batch| {
            Ok(((p - b.target())?.sqr()?.sum(1)? * 2.0)?)
        })
        .register_region("small_labels", |b: &Batch| {
            let n = b.target().sqr()?.sum(1)?.sqrt()?;
            Ok(n.lt(0.1)?.to_dtype(b.target().dtype())?)
        });
    r
}

#[test]
fn a_custom_model_function_and_region_from_toml_train_through_the_registry() {
    let exp = Experiment::parse(SPEC, "user.toml".as_ref(), &registry()).unwrap();
    let (train, held) = exp.load_data().unwrap();
    let train_and_score = || {
        let vm = VarMap::new();
        let model = exp.build_model(&train, &vm, &Device::Cpu).unwrap();
        let mut learning =
            ModelLearning::from_varmap(exp.problem().clone(), model, &vm, train.clone())
                .unwrap()
                .batch_size(64)
                .seed(3)
                .build()
                .unwrap();
        let mut solver = exp.solver().build().unwrap();
        let report = Trainer::new(&mut learning, &mut solver)
            .max_steps(40)
            .run()
            .unwrap();
        let scores = exp.evaluate(learning.model(), &held, &Device::Cpu).unwrap();
        (report, scores, vm.all_vars().len())
    };
    let (report, scores, vars) = train_and_score();
    // Four layers' weights and biases, and the layer norm's scale and shift.
    assert_eq!(vars, 8);
    assert!(report.objective.is_finite() && report.objective < 1e3);
    assert_eq!(scores.terms[0].function, "`double_sq`");
    assert_eq!(scores.terms[1].region, "`small_labels`");
    let share = scores.terms[1].share;
    assert!(share > 0.1 && share < 0.6, "{share}");
    // Seeded by name: the same spec trains to the same bits.
    let (again, scores_again, _) = train_and_score();
    assert_eq!(report.objective.to_bits(), again.objective.to_bits());
    assert_eq!(scores, scores_again);

    // A model of the wrong output width is refused in the data's terms, at `model`.
    let exp = Experiment::parse(
        &SPEC.replace("name = \"net\"", "name = \"wide\""),
        "user.toml".as_ref(),
        &registry(),
    )
    .unwrap();
    let e = exp.preflight().unwrap_err().to_string();
    assert!(
        e.contains("`model`") && e.contains("the target has 3 columns") && e.contains("[64, 5]"),
        "{e}"
    );

    // Names that are not registered, and options the builder does not know, are errors
    // at their key.
    let e = Experiment::parse(
        &SPEC.replace("name = \"net\"", "name = \"nett\""),
        "user.toml".as_ref(),
        &registry(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("`model.name`: no model named `nett` (registered: net, wide)"),
        "{e}"
    );
    let exp = Experiment::parse(
        &SPEC.replace("width = 16", "widht = 16"),
        "user.toml".as_ref(),
        &registry(),
    )
    .unwrap();
    let e = exp
        .build_model(&train, &VarMap::new(), &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("model.options") && e.contains("widht"), "{e}");
    let e = Experiment::parse(
        &SPEC.replace("options = { width = 16 }", "hidden = [4]"),
        "user.toml".as_ref(),
        &registry(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`model.hidden`"), "{e}");
}

fn one_batch(d: &Dataset) -> Batch {
    d.chunks(d.len(), &Device::Cpu).next().unwrap().unwrap()
}

#[test]
fn region_masks_are_checked_with_the_terms_name_and_shape() {
    let d = data(16, 1);
    let batch = one_batch(&d);
    let pred = batch.target().zeros_like().unwrap();
    let with_region = |r: fn(&Batch) -> Result<Tensor>| {
        ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .constraint("near", AbsError, r, 0.1)
            .build()
            .unwrap()
            .evaluate(&pred, &batch)
            .err()
            .unwrap()
            .to_string()
    };
    // A column mask (rows, 1) on a 3-wide target.
    let e = with_region(|b| Ok(Tensor::ones((b.len(), 1), DType::F32, &Device::Cpu)?));
    assert!(
        e.contains("`near`") && e.contains("[16, 1]") && e.contains("(16, 3)"),
        "{e}"
    );
    // A soft mask.
    let e = with_region(|b| Ok(Tensor::full(0.5f32, b.len(), &Device::Cpu)?));
    assert!(
        e.contains("`near`") && e.contains("other than 0 and 1"),
        "{e}"
    );
    // NaN.
    let e = with_region(|b| Ok(Tensor::full(f32::NAN, b.len(), &Device::Cpu)?));
    assert!(e.contains("other than 0 and 1"), "{e}");
}

#[test]
fn an_empty_region_is_reported_as_such_and_never_met() {
    let d = data(64, 2);
    let never = |b: &Batch| Ok(Tensor::zeros(b.len(), DType::F32, &Device::Cpu)?);
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("nowhere", ErrorNorm, never, 0.1)
        .build()
        .unwrap();
    let model = |x: &Tensor| x.narrow(1, 0, 3);
    let scores =
        suffice::evaluate(&problem, &model, &d, &Device::Cpu, &MetRule::default()).unwrap();
    let t = &scores.terms[1];
    assert_eq!(
        (t.verdict, t.value, t.share),
        (Some(Verdict::EmptyRegion), None, 0.0)
    );
    assert!(!scores.all_met());
    assert_eq!(scores.unmeasured(), ["nowhere"]);
    let shown = scores.to_string();
    assert!(
        shown.contains("not measured: empty region") && shown.contains('—'),
        "{shown}"
    );

    // Training: the report says so and does not call it met.
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 0, &Device::Cpu).unwrap();
    let mut learning = ModelLearning::builder(problem, net, vm.all_vars(), d)
        .build()
        .unwrap();
    let mut solver = PrimalDualConfig::default().build().unwrap();
    let report = Trainer::new(&mut learning, &mut solver)
        .max_steps(3)
        .run()
        .unwrap();
    assert!(report.constraints[0].empty_region && !report.constraints[0].satisfied);
    assert!(!report.feasible());
    assert!(
        report.to_string().contains("no row in its region"),
        "{report}"
    );
}

#[test]
fn an_equality_takes_its_own_tolerance() {
    let d = data(64, 3);
    let model = |x: &Tensor| x.narrow(1, 0, 3);
    let rule = MetRule::new(Feasibility::default(), vec![]);
    let value = suffice::evaluate(
        &ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .equality("mean_error", ErrorNorm, everywhere(), 0.0)
            .build()
            .unwrap(),
        &model,
        &d,
        &Device::Cpu,
        &rule,
    )
    .unwrap()
    .terms[1]
        .value
        .unwrap();
    let target = value * 1.01;
    let problem = |own: Option<Feasibility>| {
        let b = ConstrainedProblem::builder()
            .objective(SquaredError, everywhere())
            .equality("mean_error", ErrorNorm, everywhere(), target);
        match own {
            Some(f) => b.met_within(f),
            None => b,
        }
        .build()
        .unwrap()
    };
    let verdict = |p: &ConstrainedProblem| {
        let own = p.constraints().iter().map(|c| c.feasibility).collect();
        suffice::evaluate(
            p,
            &model,
            &d,
            &Device::Cpu,
            &MetRule::new(Feasibility::default(), own),
        )
        .unwrap()
        .terms[1]
            .verdict
    };
    assert_eq!(verdict(&problem(None)), Some(Verdict::NotMet));
    let wide = Feasibility {
        atol: 0.0,
        rtol: 0.02,
    };
    assert_eq!(verdict(&problem(Some(wide))), Some(Verdict::Met));
    // A bad tolerance is refused when the problem is built.
    let bad = Feasibility {
        atol: -1.0,
        rtol: 0.0,
    };
    let e = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .equality("e", ErrorNorm, everywhere(), 0.0)
        .met_within(bad)
        .build()
        .unwrap_err();
    assert!(e.to_string().contains("constraints[0].feasibility"), "{e}");
}
