//! Tests of the reference example: physics, models, controller, and the quick pipeline.

use crate::experiments::Settings;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::controller::{PaddleProblem, Situation, control_config};
use lab::ball_paddle::sim::{self, Physics};
use lab::ball_paddle::tasks::Task;
use nalgebra::{Vector2, Vector3};
use suffice::control::{ActionProblem, ActionSolver, input_gradient};
use suffice::prelude::*;

fn f64_mlp(seed: u64) -> (suffice::model::Mlp, MlpConfig) {
    let cfg = MlpConfig::paper(8, 3);
    let vm = VarMap::new();
    Mlp::seeded(&cfg, &vm, "net", seed, &Device::Cpu).unwrap();
    let data = vm.data().lock().unwrap();
    let tensors = data
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().to_dtype(DType::F64).unwrap()))
        .collect();
    let vb = VarBuilder::from_tensors(tensors, DType::F64, &Device::Cpu);
    (Mlp::new(&cfg, vb.pp("net")).unwrap(), cfg)
}

#[test]
fn action_gradients_through_a_network_agree_with_finite_differences() {
    let (net, _) = f64_mlp(4);
    let x: Vec<f64> = vec![
        0.3, -0.4, -3.5, 0.1, 0.2, 1.0, 0.15, -0.2, -0.1, 0.5, -4.0, 0.0, -0.3, 0.4, -0.1, 0.3,
    ];
    let input = Tensor::from_vec(x.clone(), (2, 8), &Device::Cpu).unwrap();
    let f = |t: &Tensor| -> Result<Tensor> { Ok(net.forward(t)?.sqr()?.sum(1)?) };
    let grad = input_gradient(f, &input).unwrap().to_vec2::<f64>().unwrap();
    let h = 1e-5;
    for row in 0..2 {
        for j in 0..8 {
            let at = |d: f64| {
                let mut y = x.clone();
                y[row * 8 + j] += d;
                let t = Tensor::from_vec(y, (2, 8), &Device::Cpu).unwrap();
                f(&t)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f64>()
                    .unwrap()
            };
            let fd = (at(h) - at(-h)) / (2.0 * h);
            assert!(
                (grad[row][j] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                "∂/∂x[{row}][{j}]: {} vs {fd}",
                grad[row][j]
            );
        }
    }
}

#[test]
fn controller_gradient_of_the_landing_cost_agrees_with_finite_differences() {
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(8, 3), &vm, "net", 9, &Device::Cpu).unwrap();
    let model = suffice::model::Residual::new(
        Analytic {
            alpha: 0.85,
            roll_error: 0.1,
        },
        net,
    );
    let task = Task {
        goal: Vector2::new(0.5, -0.3),
        v_min: 3.0,
        v_max: 5.0,
        obstacles: vec![(Vector2::new(0.4, -0.2), 0.2)],
    };
    let s = [Situation {
        v_in: Vector3::new(0.2, -0.1, -4.0),
        at: Vector2::new(0.1, 0.2),
        task: &task,
    }];
    let problem = PaddleProblem::new(&model, &s, &Device::Cpu).unwrap();
    let a0 = [0.1f32, -0.2, 0.8, 0.05, -0.1];
    let action = |a: &[f32]| Tensor::from_vec(a.to_vec(), (1, 5), &Device::Cpu).unwrap();
    // Cost and every constraint: each is a function of the action through the network.
    let m = problem.num_constraints();
    for k in 0..=m {
        let f = |t: &Tensor| -> Result<Tensor> {
            let (c, g) = problem.evaluate(t)?;
            Ok(if k == 0 {
                c
            } else {
                g.narrow(1, k - 1, 1)?.squeeze(1)?
            })
        };
        let grad = input_gradient(f, &action(&a0))
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        let h = 1e-2f32;
        for j in 0..5 {
            let (mut up, mut down) = (a0, a0);
            up[j] += h;
            down[j] -= h;
            let v = |a: &[f32]| {
                f(&action(a))
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
            };
            let fd = (v(&up) - v(&down)) / (2.0 * h);
            assert!(
                (grad[0][j] - fd).abs() < 5e-3 * (1.0 + fd.abs()),
                "term {k}, ∂/∂a[{j}]: {} vs {fd}",
                grad[0][j]
            );
        }
    }
}

#[test]
fn controller_respects_bounds_band_and_obstacles_with_the_true_model() {
    let model = Analytic {
        alpha: 0.85,
        roll_error: 0.0,
    };
    let solver = ActionSolver::new(control_config(100)).unwrap();
    let tasks = Task::list(64, 3);
    let mut rng = Rng::seed_from(5);
    let situations: Vec<Situation> = tasks
        .iter()
        .map(|t| Situation {
            v_in: Vector3::new(
                rng.uniform(-0.8, 0.8),
                rng.uniform(-0.8, 0.8),
                -rng.uniform(3.0, 4.5),
            ),
            at: Vector2::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)),
            task: t,
        })
        .collect();
    let problem = PaddleProblem::new(&model, &situations, &Device::Cpu).unwrap();
    let start = Tensor::from_vec(
        [0.0f32, 0.0, 0.5, 0.0, 0.0].repeat(64),
        (64, 5),
        &Device::Cpu,
    )
    .unwrap();
    let d = solver.solve(&problem, &start, None).unwrap();
    let cfg = solver.config();
    let m = problem.num_constraints();
    let mut worst: f64 = 0.0;
    for (row, a) in d.action.to_vec2::<f32>().unwrap().iter().enumerate() {
        for j in 0..5 {
            assert!(
                a[j] as f64 >= cfg.lower[j] && a[j] as f64 <= cfg.upper[j],
                "row {row}: {a:?}"
            );
        }
        let g = &d.constraints[row * m..(row + 1) * m];
        worst = worst.max(g.iter().copied().fold(f64::MIN, f64::max));
        // Check the band and the obstacles independently of the problem's own bookkeeping.
        let v_p = Vector3::new(a[0] as f64, a[1] as f64, a[2] as f64);
        let speed = (situations[row].v_in - v_p).norm();
        assert!(
            speed >= tasks[row].v_min - 0.05 && speed <= tasks[row].v_max + 0.05,
            "row {row}: |v_rel| = {speed}"
        );
        let v_out = model.predict(situations[row].v_in, v_p, a[3] as f64, a[4] as f64);
        let (p, _, _) = sim::landing(situations[row].at, v_out).expect("rises");
        for (c, r) in &tasks[row].obstacles {
            assert!(
                (p - c).norm() >= r - 0.05,
                "row {row}: lands in an obstacle"
            );
        }
    }
    eprintln!("worst constraint value: {worst:.4}");
    assert!(worst < 0.05);
}

#[test]
fn quick_pipeline_runs_end_to_end_and_is_deterministic() {
    let dir = std::env::temp_dir().join(format!("suffice-ball-paddle-{}", std::process::id()));
    let s = Settings::quick().unwrap();
    let summary = crate::pipeline::run(&s, &dir, false).expect("pipeline runs");
    // The analytic controller and the eight models, each from `seeds` seeds; each of the
    // six constrained ones compared with its family's unconstrained one.
    assert_eq!(summary.table.len(), 1 + crate::variants::VARIANTS.len());
    assert!(summary.table[1..].iter().all(|r| r.seeds == s.seeds));
    assert_eq!(summary.comparisons.len(), 6);
    assert_eq!(
        summary.comparisons[5].name,
        "residual, K on f − f̂, Eq. 5 components vs residual, unconstrained"
    );
    assert!(
        summary
            .comparisons
            .iter()
            .all(|c| c.mcnemar.len() == s.seeds)
    );
    assert_eq!(summary.sweep.len(), s.sweep_errors.len());
    assert!(
        summary
            .sweep
            .iter()
            .all(|p| p.residual_per_seed.len() == s.sweep_seeds)
    );
    assert_eq!(
        summary.roughness.len(),
        7,
        "simulator, analytic, five models"
    );
    // The models are probed on every training seed, the references once.
    assert!(
        summary.roughness[2..]
            .iter()
            .all(|r| r.roughness.len() == s.seeds)
    );
    assert_eq!(summary.roughness[0].roughness.len(), 1);
    assert_eq!(summary.spin.rows.len(), 4);
    // The row reading's K^C is empty on these data: its λ never leaves 0, its value is
    // not measured, and the penalty has no share of the gradient.
    let rows = &summary.acting[0];
    assert!(rows.final_lambda.iter().all(|&l| l == 0.0));
    assert!(rows.in_region.iter().all(|&k| k == 0.0));
    assert!(rows.value.iter().all(|v| v.is_nan()));
    assert!(rows.peak_share.iter().all(|&p| p == 0.0));
    // The per-component reading's acts: λ above the threshold in some steps of every
    // seed, its region holds some pairs, and a penalty share is a share.
    let comps = &summary.acting[1];
    assert!(comps.active_share.iter().all(|&a| a > 0.0));
    assert!(comps.in_region.iter().all(|&k| k > 0.0 && k < 1.0));
    assert!(
        comps
            .penalty_share
            .iter()
            .all(|&p| (0.0..=1.0).contains(&p))
    );
    assert_eq!(comps.lambdas[0].len() as u64, s.train_steps);
    // The share is probed along training, and while λ > 0 the penalty has a share.
    assert!(comps.peak_share.iter().all(|&p| p > 0.0 && p <= 1.0));
    let probes = s.train_steps.div_ceil(crate::experiments::PROBE_EVERY) as usize;
    assert!(comps.shares.iter().all(|v| v.len() == probes));
    // On the residual label the small components are other ones: another share of K.
    let on_residual = &summary.acting[5];
    assert_ne!(on_residual.in_region[0], summary.acting[4].in_region[0]);
    assert!(summary.samples > 50);
    for f in [
        "dataset.safetensors",
        "table1.csv",
        "table1.md",
        "episodes.csv",
        "failures.md",
        "roughness.md",
        "spin.md",
        "sweep.csv",
        "fig2_training.png",
        "fig2_training_rows.svg",
        "fig3_trajectory.svg",
        "fig4_errors.png",
        "fig5_sweep.svg",
        "fig_lambda.png",
        "lambda.md",
        "model_residual_components.safetensors",
        "model_residual_label_components.safetensors",
    ] {
        assert!(
            dir.join(f).metadata().map(|m| m.len() > 0).unwrap_or(false),
            "{f} missing"
        );
    }
    let (data, meta) = Dataset::from_safetensors(dir.join("dataset.safetensors")).unwrap();
    assert_eq!(data.len(), summary.samples);
    assert_eq!(meta["roll_error"], "0.1");
    let first = std::fs::read(dir.join("table1.csv")).unwrap();
    let again = dir.join("again");
    crate::pipeline::run(&s, &again, false).expect("pipeline runs");
    assert_eq!(
        first,
        std::fs::read(again.join("table1.csv")).unwrap(),
        "same seed, same table"
    );
    assert_eq!(
        std::fs::read(dir.join("episodes.csv")).unwrap(),
        std::fs::read(again.join("episodes.csv")).unwrap(),
        "same seed, same episodes"
    );
    // The episodes read back as CSV (model names hold commas), and a run compared with
    // itself differs by nothing.
    let cmp = crate::compare::run(&dir, &again).expect("episodes.csv parses");
    assert_eq!(cmp.matches("| full, unconstrained |").count(), 1, "{cmp}");
    assert!(cmp.contains("+0.0000 (+0.0000 to +0.0000)"), "{cmp}");
    let same = std::fs::read(dir.join("dataset.safetensors")).unwrap()
        == std::fs::read(again.join("dataset.safetensors")).unwrap();
    assert!(same, "same seed, same data set bytes");
    let _ = std::fs::remove_dir_all(&dir);
}

fn residual_and_host(
    seed: u64,
) -> (
    suffice::model::Residual<Analytic, Mlp>,
    suffice::model::HostMlp,
) {
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(8, 3), &vm, "net", seed, &Device::Cpu).unwrap();
    let host = suffice::model::HostMlp::from_mlp(&net).unwrap();
    (
        suffice::model::Residual::new(
            Analytic {
                alpha: 0.85,
                roll_error: 0.1,
            },
            net,
        ),
        host,
    )
}

#[test]
fn the_host_fast_path_has_autograds_lagrangian_gradient() {
    use lab::ball_paddle::controller::HostPaddle;
    use suffice::control::HostActionProblem;
    let (model, mut host) = residual_and_host(21);
    let tasks = Task::list(8, 9);
    let mut rng = Rng::seed_from(4);
    for task in &tasks {
        let s = Situation {
            v_in: Vector3::new(
                rng.uniform(-0.8, 0.8),
                rng.uniform(-0.8, 0.8),
                -rng.uniform(3.0, 4.5),
            ),
            at: Vector2::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)),
            task,
        };
        let a: Vec<f64> = vec![
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.5, 0.5),
            rng.uniform(0.0, 2.0),
            rng.uniform(-0.3, 0.3),
            rng.uniform(-0.3, 0.3),
        ];
        let lambda: Vec<f64> = (0..6).map(|_| rng.uniform(0.0, 2.0)).collect();
        // Autograd through candle.
        let problem = PaddleProblem::new(&model, std::slice::from_ref(&s), &Device::Cpu).unwrap();
        let lt = Tensor::from_vec(
            lambda.iter().map(|v| *v as f32).collect::<Vec<_>>(),
            (1, 6),
            &Device::Cpu,
        )
        .unwrap();
        let at = Tensor::from_vec(
            a.iter().map(|v| *v as f32).collect::<Vec<_>>(),
            (1, 5),
            &Device::Cpu,
        )
        .unwrap();
        let want = input_gradient(
            |t: &Tensor| {
                let (c, g) = problem.evaluate(t)?;
                Ok((c.sum_all()? + g.mul(&lt)?.sum_all()?)?)
            },
            &at,
        )
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
        let (cost_ref, g_ref) = problem.evaluate(&at).unwrap();
        // The host path.
        let mut hp = HostPaddle {
            base: Analytic {
                alpha: 0.85,
                roll_error: 0.1,
            },
            net: &mut host,
            v_in: s.v_in,
            at: s.at,
            task,
        };
        let mut grad = vec![0.0; 5];
        let (cost, g) = hp.evaluate(&a, &lambda, &mut grad).unwrap();
        assert!((cost - cost_ref.to_vec1::<f32>().unwrap()[0] as f64).abs() < 1e-4);
        for (x, y) in g
            .iter()
            .zip(g_ref.flatten_all().unwrap().to_vec1::<f32>().unwrap())
        {
            assert!(
                (x - y as f64).abs() < 1e-4 * (1.0 + x.abs()),
                "constraint {x} vs {y}"
            );
        }
        for k in 0..5 {
            assert!(
                (grad[k] - want[k] as f64).abs() < 1e-3 * (1.0 + grad[k].abs()),
                "∂L/∂a[{k}]: host {} vs autograd {}",
                grad[k],
                want[k]
            );
        }
    }
}

#[test]
fn host_and_tensor_solvers_reach_the_same_decision() {
    use lab::ball_paddle::controller::HostPaddle;
    let (model, mut host) = residual_and_host(5);
    let solver = ActionSolver::new(control_config(50)).unwrap();
    let task = Task {
        goal: Vector2::new(0.4, -0.5),
        v_min: 3.2,
        v_max: 4.8,
        obstacles: vec![(Vector2::new(0.0, -0.3), 0.15)],
    };
    let s = Situation {
        v_in: Vector3::new(0.3, -0.2, -4.0),
        at: Vector2::new(-0.2, 0.1),
        task: &task,
    };
    let problem = PaddleProblem::new(&model, std::slice::from_ref(&s), &Device::Cpu).unwrap();
    let start = [0.0, 0.0, 0.5, 0.0, 0.0];
    let d = solver
        .solve(
            &problem,
            &Tensor::new(&[start.map(|v| v as f32)], &Device::Cpu).unwrap(),
            None,
        )
        .unwrap();
    let mut hp = HostPaddle {
        base: Analytic {
            alpha: 0.85,
            roll_error: 0.1,
        },
        net: &mut host,
        v_in: s.v_in,
        at: s.at,
        task: &task,
    };
    let h = solver.solve_host(&mut hp, &start, None).unwrap();
    let a = d.action.to_vec2::<f32>().unwrap();
    for (k, (x, y)) in h.action.iter().zip(&a[0]).enumerate() {
        assert!(
            (x - *y as f64).abs() < 5e-3,
            "a[{k}]: host {x} vs tensor {y}"
        );
    }
    assert!(
        (h.cost - d.cost[0]).abs() < 5e-3,
        "{} vs {}",
        h.cost,
        d.cost[0]
    );
}

#[test]
fn the_papers_mean_error_averages_the_distance_over_time() {
    use lab::ball_paddle::episodes::Episode;
    // From the origin to (2, 0) in 1 s, then a second flight of 3 s landing there again;
    // goal (1, 0). First flight: |2u − 1| averages 0.5; second: 1 throughout.
    let e = Episode {
        landings: vec![Vector2::new(2.0, 0.0), Vector2::new(2.0, 0.0)],
        flights: vec![0.45, 1.0, 3.0],
        ..Episode::default()
    };
    let m = e.mean_error_over_time(Vector2::zeros(), Vector2::new(1.0, 0.0));
    assert!((m - (0.5 * 1.0 + 1.0 * 3.0) / 4.0).abs() < 1e-12, "{m}");
    assert_eq!(
        Episode::default().mean_error_over_time(Vector2::zeros(), Vector2::zeros()),
        0.0
    );
}

#[test]
fn failures_are_classified_by_cause_and_hit() {
    use lab::ball_paddle::episodes::{Controller, Failure, Runner};
    use lab::ball_paddle::model::PaddleModel;
    let physics = Physics::default();
    // The rule itself.
    let at = Vector2::zeros();
    assert_eq!(
        physics.lost(at, Vector3::new(0.0, 0.0, 0.3)),
        Some(Failure::WeakRebound)
    );
    assert_eq!(
        physics.lost(at, Vector3::new(0.0, 0.0, -2.0)),
        Some(Failure::WeakRebound)
    );
    // 4 m/s up stays 0.82 s in the air: 2 m/s sideways lands 1.6 m out.
    assert_eq!(
        physics.lost(at, Vector3::new(2.0, 0.0, 4.0)),
        Some(Failure::OutOfReach)
    );
    assert_eq!(physics.lost(at, Vector3::new(0.5, -0.5, 4.0)), None);
    // Through a whole run: an untrained network as the model loses balls both ways; every
    // lost ball has a cause and the hit it was lost at.
    let solver = ActionSolver::new(control_config(20)).unwrap();
    let runner = Runner::evaluation(&physics, Controller::Algorithm2(&solver), 6);
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(8, 3), &vm, "net", 3, &Device::Cpu).unwrap();
    let net = PaddleModel::full(net).unwrap();
    let eps = runner.run(&net, &Task::list(24, 8)).unwrap();
    assert!(eps.iter().any(|e| e.failed));
    for e in &eps {
        assert_eq!(e.failed, e.failure.is_some());
        if let Some((cause, hit)) = e.failure {
            // An out-of-reach ball landed once more than the hits before it.
            let landed = hit + (cause == Failure::OutOfReach) as usize;
            assert_eq!(e.landings.len(), landed, "{cause:?} at hit {hit}");
        } else {
            assert_eq!(e.landings.len(), 6);
        }
    }
}

#[test]
fn seed_level_verdicts_say_when_seeds_are_too_few() {
    use crate::table::seeds_verdict;
    use lab::stats::over_seeds;
    // Five seeds all shifted the same way: the intervals clear 0, the exact p is 2/32.
    let five: Vec<Vec<f64>> = (1..=5).map(|k| vec![0.01 * k as f64; 20]).collect();
    assert_eq!(seeds_verdict(over_seeds(&five, 1)), "every seed agrees");
    // Ten such seeds reach p = 2/1024.
    let ten: Vec<Vec<f64>> = (1..=10).map(|k| vec![0.01 * k as f64; 20]).collect();
    assert_eq!(seeds_verdict(over_seeds(&ten, 1)), "real");
    // Signs that disagree.
    let mixed: Vec<Vec<f64>> = [0.2, -0.1, 0.3, -0.2, 0.1].map(|v| vec![v; 20]).into();
    assert_eq!(seeds_verdict(over_seeds(&mixed, 1)), "not clear");
}

#[test]
fn the_papers_controller_has_eq_14s_constraints_and_no_action_box() {
    use lab::ball_paddle::controller::{Constraints, TILT_LIMIT, paper_config};
    let model = Analytic {
        alpha: 0.85,
        roll_error: 0.0,
    };
    let task = Task::list(1, 3).remove(0);
    let s = Situation {
        v_in: Vector3::new(0.2, -0.1, -4.0),
        at: Vector2::new(0.1, 0.2),
        task: &task,
    };
    let ours = PaddleProblem::new(&model, std::slice::from_ref(&s), &Device::Cpu).unwrap();
    let paper = PaddleProblem::new(&model, std::slice::from_ref(&s), &Device::Cpu)
        .unwrap()
        .with(Constraints::Paper);
    assert_eq!(ours.num_constraints(), Constraints::Ours.count());
    assert_eq!(paper.num_constraints(), 8);
    // Roll 0.5 and pitch −0.4 break the tilt limits by 0.15 and 0.05: the paper's
    // controller sees it in its constraints (ours keeps them by projection instead).
    let a = Tensor::from_vec(vec![0.1f32, 0.0, 0.5, 0.5, -0.4], (1, 5), &Device::Cpu).unwrap();
    let (_, g) = paper.evaluate(&a).unwrap();
    let g = g.to_vec2::<f32>().unwrap().remove(0);
    let want = [
        0.5 - TILT_LIMIT,
        -0.5 - TILT_LIMIT,
        -0.4 - TILT_LIMIT,
        0.4 - TILT_LIMIT,
    ];
    for (k, w) in want.iter().enumerate() {
        assert!(
            (g[2 + k] as f64 - w).abs() < 1e-6,
            "tilt constraint {k}: {}",
            g[2 + k]
        );
    }
    // The speed band and obstacles are the same constraints in both.
    let (_, g_ours) = ours.evaluate(&a).unwrap();
    let g_ours = g_ours.to_vec2::<f32>().unwrap().remove(0);
    assert_eq!(g[..2], g_ours[..2]);
    assert_eq!(g[6..], g_ours[4..]);
    // No box: the solver leaves any action where its steps take it.
    let solver = ActionSolver::new(paper_config(10, 0.002, 0.5)).unwrap();
    let far = Tensor::from_vec(vec![5.0f32, -5.0, 9.0, 1.0, -1.0], (1, 5), &Device::Cpu).unwrap();
    assert_eq!(
        solver.project(&far).unwrap().to_vec2::<f32>().unwrap(),
        far.to_vec2::<f32>().unwrap()
    );
}

#[test]
fn quick_paper_mode_chooses_its_budget_on_validation_tasks_and_writes_both_tables() {
    let dir = std::env::temp_dir().join(format!("suffice-paper-mode-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let s = Settings::quick().unwrap();
    let md = crate::paper::run(&s, &dir, false).expect("paper mode runs");
    // The budget is one of the candidates, and the table says it ran there.
    let budget = std::fs::read_to_string(dir.join("budget.md")).unwrap();
    let chosen: usize = budget
        .split("**")
        .nth(1)
        .and_then(|n| n.parse().ok())
        .expect("budget.md names the chosen budget");
    assert!(s.paper.iterations.contains(&chosen), "{budget}");
    let table = std::fs::read_to_string(dir.join("table1.md")).unwrap();
    assert!(
        table.contains(&format!(
            "Eq. 14 as written (gradient steps), {chosen} iterations"
        )),
        "{table}"
    );
    assert!(md.contains("## Without exploration noise"));
    for f in [
        "dataset.safetensors",
        "dataset_noiseless.safetensors",
        "labels.md",
        "table1.csv",
        "episodes.csv",
        "lambda.md",
        "noiseless/table1.md",
        "noiseless/episodes.csv",
        "summary.md",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    // The two data sets differ only in the exploration noise: not the same bytes.
    let (noisy, meta) = Dataset::from_safetensors(dir.join("dataset.safetensors")).unwrap();
    let (quiet, quiet_meta) =
        Dataset::from_safetensors(dir.join("dataset_noiseless.safetensors")).unwrap();
    assert_eq!(
        (meta["noise"].as_str(), quiet_meta["noise"].as_str()),
        ("true", "false")
    );
    assert_ne!(noisy.len(), 0);
    assert_ne!(quiet.len(), 0);
    // The labels are read on f and on the residual f − f̂.
    let labels = std::fs::read_to_string(dir.join("labels.md")).unwrap();
    assert_eq!(labels.matches("the residual label").count(), 2, "{labels}");
    // SQP does not solve the paper's formulation: refused by name, not run.
    let sqp = Settings {
        sqp: true,
        ..s.clone()
    };
    let solver = sqp.solver().unwrap();
    let refused = Settings {
        constraints: lab::ball_paddle::controller::Constraints::Paper,
        ..sqp
    };
    let err = refused.controller(&solver).expect_err("refused");
    assert!(err.to_string().contains("--controller sqp"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_malformed_paper_table_is_refused_with_its_field() {
    let spec = std::fs::read_to_string(crate::experiments::spec_path()).unwrap();
    let dir = std::env::temp_dir().join(format!("suffice-paper-spec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let components = crate::experiments::components_spec_path();
    for (from, to, field) in [
        (
            "iterations = [10, 25, 50, 100, 200]",
            "iterations = []",
            "paper.iterations",
        ),
        (
            "target_failure = 20.8",
            "target_failure = 120.0",
            "paper.target_failure",
        ),
        ("lr = 0.002", "lr = -0.002", "paper.lr"),
        (
            "validation_seeds = 3",
            "validation_seeds = 0",
            "paper.validation_seeds",
        ),
    ] {
        assert!(spec.contains(from), "{from}");
        let path = dir.join("bad.toml");
        // The data path stays inside the spec's (temporary) folder, as the loader wants.
        let bad = spec.replace(from, to).replace(
            "../target/suffice/ball_paddle/dataset.safetensors",
            "dataset.safetensors",
        );
        std::fs::write(&path, bad).unwrap();
        let err = match Settings::from_spec(&path, &components) {
            Ok(_) => panic!("{to} accepted"),
            Err(e) => e.to_string(),
        };
        assert!(
            err.contains(field) && err.contains("bad.toml"),
            "{to}: {err}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
