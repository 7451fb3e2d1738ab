//! A user's own code, first class: models from TOML through the registry, masks checked,
//! empty regions never "met", per-constraint tolerances, the training controls
//! (schedules, AdamW, clipping, groups) and validation (early stopping, best feasible).

#![allow(clippy::unwrap_used)]

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarMap;
use suffice::prelude::*;
use suffice::problem::Verdict;
use suffice::solver::StopReason;
use suffice::spec::{Experiment, ModelContext, Registry};

fn data(n: usize, seed: u64) -> Dataset {
    suffice::data::synthetic::multiscale(n, seed).unwrap()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("suffice-user-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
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
        e.contains("`model.name`: no model named `nett` (registered: net)"),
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

/// Trains `steps` steps of `config` on a fixed set-up; the variables by name.
fn trained(config: PrimalDualConfig, steps: u64) -> Vec<(String, Vec<f32>)> {
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 0, &Device::Cpu).unwrap();
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .build()
        .unwrap();
    let mut learning = ModelLearning::from_varmap(problem, net, &vm, data(256, 4))
        .build()
        .unwrap();
    let mut solver = config.build().unwrap();
    Trainer::new(&mut learning, &mut solver)
        .max_steps(steps)
        .run()
        .unwrap();
    suffice::model::vars_by_name_with_names(&vm)
        .into_iter()
        .map(|(n, v)| (n, v.flatten_all().unwrap().to_vec1().unwrap()))
        .collect()
}

fn initial() -> Vec<(String, Vec<f32>)> {
    let vm = VarMap::new();
    Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 0, &Device::Cpu).unwrap();
    suffice::model::vars_by_name_with_names(&vm)
        .into_iter()
        .map(|(n, v)| (n, v.flatten_all().unwrap().to_vec1().unwrap()))
        .collect()
}

fn moved(a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)], prefix: &str) -> f32 {
    a.iter()
        .zip(b)
        .filter(|(x, _)| x.0.starts_with(prefix))
        .flat_map(|(x, y)| x.1.iter().zip(&y.1).map(|(p, q)| (p - q).abs()))
        .fold(0.0, f32::max)
}

#[test]
fn schedules_groups_clipping_and_weight_decay_shape_the_steps() {
    let base = PrimalDualConfig {
        primal: PrimalConfig::adam(1e-2),
        ..Default::default()
    };
    let start = initial();
    let plain = trained(base.clone(), 5);
    // A warm-up of 1000 steps: the first five take 0.1–0.5 % of the rate.
    let warm = trained(
        PrimalDualConfig {
            schedule: Schedule::Constant { warmup: 1000 },
            ..base.clone()
        },
        5,
    );
    assert!(moved(&warm, &start, "") < 0.05 * moved(&plain, &start, ""));
    // A group with a thousandth of the rate barely moves; the rest moves as before.
    let grouped = trained(
        PrimalDualConfig {
            groups: vec![ParamGroup {
                prefix: "net.l0".into(),
                lr_scale: 1e-3,
                weight_decay: None,
            }],
            ..base.clone()
        },
        5,
    );
    assert!(moved(&grouped, &start, "net.l0") < 0.01 * moved(&plain, &start, "net.l0"));
    assert!(moved(&grouped, &start, "net.l2") > 0.5 * moved(&plain, &start, "net.l2"));
    // A misspelt group is an error naming the parameters there are.
    let e = PrimalDualConfig {
        groups: vec![ParamGroup {
            prefix: "net.x".into(),
            lr_scale: 1.0,
            weight_decay: None,
        }],
        ..base.clone()
    };
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 0, &Device::Cpu).unwrap();
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .build()
        .unwrap();
    let mut learning = ModelLearning::from_varmap(problem, net, &vm, data(64, 4))
        .build()
        .unwrap();
    let mut solver = e.build().unwrap();
    let err = Trainer::new(&mut learning, &mut solver)
        .max_steps(1)
        .run()
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("groups[0].prefix") && err.contains("net.l0.weight"),
        "{err}"
    );
    // Clipping: a gradient (3, 4) of norm 5 clipped to 1 gives the SGD step (0.6, 0.8).
    let theta =
        candle_core::Var::from_tensor(&Tensor::new(&[0.0f64, 0.0], &Device::Cpu).unwrap()).unwrap();
    let mut opt =
        suffice::solver::PrimalOptimizer::new(PrimalConfig::sgd(1.0), vec![theta.clone()])
            .unwrap()
            .with_controls(suffice::solver::Controls {
                clip_grad_norm: Some(1.0),
                ..Default::default()
            })
            .unwrap();
    let c = Tensor::new(&[3.0f64, 4.0], &Device::Cpu).unwrap();
    let loss = (theta.as_tensor() * &c).unwrap().sum_all().unwrap();
    opt.step(&loss.backward().unwrap()).unwrap();
    let step = theta.as_tensor().to_vec1::<f64>().unwrap();
    assert!(
        (step[0] + 0.6).abs() < 1e-15 && (step[1] + 0.8).abs() < 1e-15,
        "{step:?}"
    );
    assert_eq!(opt.last_grad_norm(), Some(5.0));
    let one = trained(base.clone(), 1);
    // Decoupled weight decay shrinks every weight by (1 − lr·wd) on top of Adam's step.
    let decayed = trained(
        PrimalDualConfig {
            primal: PrimalConfig::adam_w(1e-2, 10.0),
            ..base.clone()
        },
        1,
    );
    for ((_, d), ((_, o), (_, s))) in decayed.iter().zip(one.iter().zip(&start)) {
        for ((d, o), s) in d.iter().zip(o).zip(s) {
            let want = o - 0.1 * s;
            assert!((d - want).abs() < 1e-5, "{d} vs {want}");
        }
    }
    // Bad values are errors naming the field.
    for (config, field) in [
        (
            PrimalDualConfig {
                schedule: Schedule::Cosine {
                    steps: 0,
                    floor: 0.0,
                    warmup: 0,
                },
                ..base.clone()
            },
            "schedule.steps",
        ),
        (
            PrimalDualConfig {
                clip_grad_norm: Some(0.0),
                ..base.clone()
            },
            "clip_grad_norm",
        ),
        (
            PrimalDualConfig {
                primal: PrimalConfig::adam_w(1e-2, -1.0),
                ..base.clone()
            },
            "primal.weight_decay",
        ),
    ] {
        let e = config.build().err().unwrap().to_string();
        assert!(e.contains(field), "{e}");
    }
}

#[test]
fn validation_stops_early_and_keeps_the_best_feasible_model() {
    let dir = tmp("validation");
    let (train, held) = data(600, 5).split(0.3, 5).unwrap();
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("loose", ErrorNorm, everywhere(), 1e3)
        .build()
        .unwrap();
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 0, &Device::Cpu).unwrap();
    let mut learning = ModelLearning::from_varmap(problem.clone(), net, &vm, train)
        .validation(held.clone())
        .batch_size(32)
        .build()
        .unwrap();
    // Adam at a rate that ends in noise: the validation objective stops improving.
    let mut solver = PrimalDualConfig {
        primal: PrimalConfig::adam(0.05),
        ..Default::default()
    }
    .build()
    .unwrap();
    let best = dir.join("best.safetensors");
    let mut history = History::default();
    let report = Trainer::new(&mut learning, &mut solver)
        .max_steps(20_000)
        .validate(Validation::every(10).patience(5).keep_best(&best, &vm))
        .observe(&mut history)
        .run()
        .unwrap();
    // Observers see every scoring.
    assert_eq!(history.validation.len() as u64, report.steps / 10);
    assert_eq!(history.validation[0].0, 10);
    assert_eq!(report.stop, StopReason::EarlyStopped);
    assert!(report.steps < 20_000);
    let v = report.validation.clone().unwrap();
    assert!(v.stopped_early && v.scorings == report.steps / 10);
    let b = v.best.clone().unwrap();
    assert!(b.feasible && b.step <= report.steps - 50);
    assert_eq!(v.kept.as_deref(), Some(best.as_path()));
    assert!(
        report.to_string().contains("best feasible at step"),
        "{report}"
    );
    // The kept file holds the best model: it scores what validation recorded.
    let vm2 = VarMap::new();
    let net2 = Mlp::seeded(&MlpConfig::paper(3, 3), &vm2, "net", 9, &Device::Cpu).unwrap();
    suffice::solver::checkpoint::load_weights(&best, &vm2, &Default::default()).unwrap();
    let rescored =
        suffice::evaluate(&problem, &net2, &held, &Device::Cpu, &MetRule::default()).unwrap();
    assert_eq!(
        rescored.objective().unwrap().to_bits(),
        b.objective.unwrap().to_bits()
    );
    // Without validation rows the plan is an error, not a silent no-op.
    let mut plain = ModelLearning::from_varmap(
        problem,
        Mlp::seeded(
            &MlpConfig::paper(3, 3),
            &VarMap::new(),
            "n",
            0,
            &Device::Cpu,
        )
        .unwrap(),
        &vm,
        data(64, 1),
    )
    .build()
    .unwrap();
    let mut solver = PrimalDualConfig::default().build().unwrap();
    let e = Trainer::new(&mut plain, &mut solver)
        .max_steps(20)
        .validate(Validation::every(10))
        .run()
        .unwrap_err();
    assert!(e.to_string().contains("no validation rows"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A run that validates and checkpoints every 10 steps, to `steps`; an observer that
/// fails at step `fail` stops it as a crash would (the last checkpoint kept).
fn validated_run(
    dir: &std::path::Path,
    steps: u64,
    fail: Option<u64>,
    resume: bool,
) -> Result<Report> {
    let (train, held) = data(400, 6).split(0.25, 6)?;
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("tight", ErrorNorm, everywhere(), 0.05)
        .build()?;
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 0, &Device::Cpu)?;
    let mut learning = ModelLearning::from_varmap(problem, net, &vm, train)
        .validation(held)
        .batch_size(32)
        .build()?;
    let mut solver = PrimalDualConfig {
        primal: PrimalConfig::adam(0.02),
        ..Default::default()
    }
    .build()?;
    let ck = dir.join("checkpoint.safetensors");
    let mut plan = Validation::every(10)
        .patience(1000)
        .keep_best(dir.join("best.safetensors"), &vm);
    if resume {
        suffice::solver::checkpoint::resume(
            &ck,
            &vm,
            &mut solver,
            &mut learning,
            &Default::default(),
        )?;
        if let Some(state) =
            suffice::solver::checkpoint::stored_validation(&ck, &Default::default())?
        {
            plan = plan.resume(state);
        }
    }
    let mut crash = |r: &StepRecord| match fail {
        Some(f) if r.step == f => Err(Error::invalid("crash", "on purpose")),
        _ => Ok(()),
    };
    Trainer::new(&mut learning, &mut solver)
        .max_steps(steps)
        .checkpoint_every(10, &ck, &vm)
        .validate(plan)
        .observe(&mut crash)
        .run()
}

#[test]
fn a_validated_run_killed_after_a_checkpoint_resumes_as_if_uninterrupted() {
    let (whole, cut) = (tmp("whole"), tmp("cut"));
    let a = validated_run(&whole, 60, None, false).unwrap();
    // Killed at step 31: the checkpoint of step 30 (a scoring step too) is the last.
    assert!(validated_run(&cut, 60, Some(31), false).is_err());
    let b = validated_run(&cut, 60, None, true).unwrap();
    let (va, vb) = (a.validation.unwrap(), b.validation.unwrap());
    assert_eq!((va.scorings, &va.best), (vb.scorings, &vb.best));
    assert_eq!(va.scorings, 6);
    assert_eq!(
        std::fs::read(whole.join("best.safetensors")).ok(),
        std::fs::read(cut.join("best.safetensors")).ok()
    );
    assert_eq!(a.objective.to_bits(), b.objective.to_bits());
    for d in [whole, cut] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn no_rows_and_nan_are_errors_not_scores() {
    // The objective does not read the prediction: only the pointwise term sees the NaN.
    let labels = |_: &Tensor, b: &Batch| Ok(b.target().sqr()?.sum(1)?);
    let problem = ConstrainedProblem::builder()
        .objective(labels, everywhere())
        .pointwise("every", ErrorNorm, everywhere(), 1.0)
        .build()
        .unwrap();
    let d = data(32, 7);
    let (_, none) = d.split(0.0, 1).unwrap();
    let model = |x: &Tensor| x.narrow(1, 0, 3);
    let e =
        suffice::evaluate(&problem, &model, &none, &Device::Cpu, &MetRule::default()).unwrap_err();
    assert!(e.to_string().contains("no rows"), "{e}");
    // One NaN prediction: the pointwise maximum is NaN, an error naming the term.
    let nan = |x: &Tensor| -> candle_core::Result<Tensor> {
        let y = x.narrow(1, 0, 3)?;
        let mask = Tensor::from_vec(
            (0..y.elem_count())
                .map(|i| if i == 4 { f32::NAN } else { 0.0 })
                .collect::<Vec<f32>>(),
            y.shape(),
            y.device(),
        )?;
        y + mask
    };
    let e = suffice::evaluate(&problem, &nan, &d, &Device::Cpu, &MetRule::default()).unwrap_err();
    assert!(
        e.to_string().contains("every") && e.to_string().contains("non-finite"),
        "{e}"
    );
}

#[test]
fn the_schedule_reads_the_step_it_is_told() {
    // SGD at rate 1 under a step schedule halving every step: at step 3 the rate is 1/4.
    let theta =
        candle_core::Var::from_tensor(&Tensor::new(&[0.0f64], &Device::Cpu).unwrap()).unwrap();
    let mut opt =
        suffice::solver::PrimalOptimizer::new(PrimalConfig::sgd(1.0), vec![theta.clone()])
            .unwrap()
            .with_controls(suffice::solver::Controls {
                schedule: Schedule::Step {
                    every: 1,
                    factor: 0.5,
                    warmup: 0,
                },
                ..Default::default()
            })
            .unwrap();
    opt.schedule_at(3);
    let loss = theta.as_tensor().sum_all().unwrap();
    opt.step(&loss.backward().unwrap()).unwrap();
    assert_eq!(theta.as_tensor().to_vec1::<f64>().unwrap(), [-0.25]);
}
