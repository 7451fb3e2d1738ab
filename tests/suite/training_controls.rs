//! The training controls: schedules, AdamW, clipping, parameter groups, validation with
//! early stopping and the best feasible model (and its resume), and values that must be
//! errors rather than scores.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use suffice::prelude::*;
use suffice::solver::StopReason;

fn data(n: usize, seed: u64) -> Dataset {
    suffice::data::synthetic::multiscale(n, seed).unwrap()
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("suffice-controls-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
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
        .unwrap()
        .build()
        .unwrap();
    let mut solver = config.build().unwrap();
    Trainer::new(&mut learning, &mut solver)
        .max_steps(steps)
        .run()
        .unwrap();
    suffice::model::vars_by_name(&vm)
        .unwrap()
        .into_iter()
        .map(|(n, v)| (n, v.flatten_all().unwrap().to_vec1().unwrap()))
        .collect()
}

fn initial() -> Vec<(String, Vec<f32>)> {
    let vm = VarMap::new();
    Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 0, &Device::Cpu).unwrap();
    suffice::model::vars_by_name(&vm)
        .unwrap()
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
        .unwrap()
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
        .unwrap()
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
    .unwrap()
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
    let mut learning = ModelLearning::from_varmap(problem, net, &vm, train)?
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
