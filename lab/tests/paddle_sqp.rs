//! The paddle controller as a one-step horizon for SQP: its derivatives against finite
//! differences, its decisions against Algorithm 2's and an independent check of the
//! constraints, and runs of it in the simulator.

#![allow(clippy::unwrap_used)]

use candle_core::Device;
use candle_nn::VarMap;
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::controller::{HostPaddle, control_config};
use lab::ball_paddle::episodes::{Controller, Runner};
use lab::ball_paddle::model::PaddleModel;
use lab::ball_paddle::second_order::{PaddleHorizon, STATE_DIM, sqp_policy, state};
use lab::ball_paddle::sim::Physics;
use lab::ball_paddle::tasks::{MAX_OBSTACLES, Task};
use nalgebra::{Vector2, Vector3};
use suffice::control::{
    ActionSolver, Expansion, HostActionProblem, HostHorizonProblem, Outcome, Policy,
};
use suffice::model::{HostMlp, Mlp, MlpConfig};
use suffice::rng::Rng;

const Z: usize = 10;
const BASE: Analytic = Analytic {
    alpha: 0.85,
    roll_error: 0.1,
};

fn residual(seed: u64) -> (PaddleModel, HostMlp) {
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(8, 3), &vm, "net", seed, &Device::Cpu).unwrap();
    let host = HostMlp::from_mlp(&net).unwrap();
    (PaddleModel::residual(BASE, net).unwrap(), host)
}

fn situation(rng: &mut Rng) -> ([f64; STATE_DIM], [f64; 5]) {
    let s = state(
        [
            rng.uniform(-0.8, 0.8),
            rng.uniform(-0.8, 0.8),
            -rng.uniform(3.0, 4.5),
        ],
        [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)],
    );
    let a = [
        rng.uniform(-0.5, 0.5),
        rng.uniform(-0.5, 0.5),
        rng.uniform(0.5, 2.0),
        rng.uniform(-0.3, 0.3),
        rng.uniform(-0.3, 0.3),
    ];
    (s, a)
}

fn close(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol * (1.0 + want.abs()),
        "{what}: {got} against {want}"
    );
}

/// Everything the solver reads at `z`: the model's output and Jacobian, the stage's and
/// the final state's expansions.
fn expand(p: &mut PaddleHorizon, z: &[f64], l: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let (mut next, mut jac) = (vec![0.0; STATE_DIM], vec![0.0; STATE_DIM * Z]);
    p.linearize(0, &z[..5], &z[5..], &mut next, &mut jac)
        .unwrap();
    let mut e = Expansion {
        constraints: vec![0.0; 3],
        jacobian: vec![0.0; 3 * Z],
        gradient: vec![0.0; Z],
        hessian: vec![0.0; Z * Z],
        cost: 0.0,
    };
    p.stage(0, &z[..5], &z[5..], l, &mut e).unwrap();
    (next, [jac, e.constraints, e.jacobian, e.hessian].concat())
}

#[test]
fn the_paddle_problems_derivatives_match_finite_differences() {
    let (model, _) = residual(7);
    let tasks = Task::list(6, 3);
    let mut rng = Rng::seed_from(11);
    let h = 1e-6;
    for task in &tasks {
        let (s, a) = situation(&mut rng);
        let z: Vec<f64> = s.iter().chain(&a).copied().collect();
        let lambda: Vec<f64> = (0..3).map(|_| rng.uniform(0.0, 2.0)).collect();
        let costate: Vec<f64> = (0..STATE_DIM).map(|_| rng.uniform(-1.0, 1.0)).collect();
        let mut p = PaddleHorizon::new(model.jet(), task);
        let (_, at) = expand(&mut p, &z, &lambda);
        let jac = &at[..STATE_DIM * Z];
        let stage_jac = &at[STATE_DIM * Z + 3..STATE_DIM * Z + 3 + 3 * Z];
        let stage_hess = &at[STATE_DIM * Z + 3 + 3 * Z..];
        let mut curv = vec![0.0; Z * Z];
        p.linearize(
            0,
            &s,
            &a,
            &mut [0.0; STATE_DIM],
            &mut vec![0.0; STATE_DIM * Z],
        )
        .unwrap();
        p.curvature(0, &costate, &mut curv).unwrap();
        for k in 0..Z {
            let shifted = |d: f64| {
                let mut y = z.clone();
                y[k] += d;
                expand(&mut PaddleHorizon::new(model.jet(), task), &y, &lambda)
            };
            let ((np, ap), (nm, am)) = (shifted(h), shifted(-h));
            for j in 0..STATE_DIM {
                close(
                    &format!("∂φ_{j}/∂z_{k}"),
                    jac[j * Z + k],
                    (np[j] - nm[j]) / (2.0 * h),
                    1e-5,
                );
            }
            for r in 0..Z {
                // Σ_j p_j ∂²φ_j/∂z_r∂z_k by differences of the Jacobian.
                let fd: f64 = (0..STATE_DIM)
                    .map(|j| costate[j] * (ap[j * Z + r] - am[j * Z + r]) / (2.0 * h))
                    .sum();
                close(&format!("curvature[{r}][{k}]"), curv[r * Z + k], fd, 1e-4);
                let g_off = STATE_DIM * Z;
                let fd: f64 = (0..3)
                    .map(|i| {
                        lambda[i] * (ap[g_off + 3 + i * Z + r] - am[g_off + 3 + i * Z + r])
                            / (2.0 * h)
                    })
                    .sum();
                close(
                    &format!("stage Hessian[{r}][{k}]"),
                    stage_hess[r * Z + k],
                    fd,
                    1e-4,
                );
            }
            for i in 0..3 {
                let g_off = STATE_DIM * Z;
                close(
                    &format!("∂g_{i}/∂z_{k}"),
                    stage_jac[i * Z + k],
                    (ap[g_off + i] - am[g_off + i]) / (2.0 * h),
                    1e-5,
                );
            }
        }
        // The final state: cost and constraints, first and second order.
        let sf: Vec<f64> = (0..STATE_DIM)
            .map(|k| {
                if k == 2 {
                    rng.uniform(2.0, 4.0)
                } else {
                    rng.uniform(-1.0, 1.0)
                }
            })
            .collect();
        let mu: Vec<f64> = (0..1 + MAX_OBSTACLES)
            .map(|_| rng.uniform(0.0, 2.0))
            .collect();
        let fin = |y: &[f64]| {
            let mut e = Expansion {
                constraints: vec![0.0; 1 + MAX_OBSTACLES],
                jacobian: vec![0.0; (1 + MAX_OBSTACLES) * STATE_DIM],
                gradient: vec![0.0; STATE_DIM],
                hessian: vec![0.0; STATE_DIM * STATE_DIM],
                cost: 0.0,
            };
            PaddleHorizon::new(model.jet(), task)
                .terminal(y, &mu, &mut e)
                .unwrap();
            e
        };
        let e = fin(&sf);
        for k in 0..STATE_DIM {
            let shifted = |d: f64| {
                let mut y = sf.clone();
                y[k] += d;
                fin(&y)
            };
            let (ep, em) = (shifted(h), shifted(-h));
            close(
                "∂cost",
                e.gradient[k],
                (ep.cost - em.cost) / (2.0 * h),
                1e-5,
            );
            for r in 0..STATE_DIM {
                let lagrangian_grad = |x: &Expansion| {
                    x.gradient[r]
                        + (0..mu.len())
                            .map(|i| mu[i] * x.jacobian[i * STATE_DIM + r])
                            .sum::<f64>()
                };
                close(
                    &format!("final Hessian[{r}][{k}]"),
                    e.hessian[r * STATE_DIM + k],
                    (lagrangian_grad(&ep) - lagrangian_grad(&em)) / (2.0 * h),
                    1e-4,
                );
            }
            for i in 0..mu.len() {
                close(
                    &format!("∂g_f{i}/∂s_{k}"),
                    e.jacobian[i * STATE_DIM + k],
                    (ep.constraints[i] - em.constraints[i]) / (2.0 * h),
                    1e-5,
                );
            }
        }
    }
}

#[test]
fn sqp_decisions_are_solved_feasible_and_at_least_as_close_as_algorithm_2s() {
    let (model, mut host) = residual(5);
    let tasks = Task::list(8, 21);
    let mut rng = Rng::seed_from(2);
    let long = ActionSolver::new(control_config(400)).unwrap();
    let mut solved = 0;
    for task in &tasks {
        let (s, _) = situation(&mut rng);
        let start = [0.0, 0.0, 0.5, 0.0, 0.0];
        let mut policy = sqp_policy().unwrap();
        let d = policy
            .decide(&mut PaddleHorizon::new(model.jet(), task), &s, Some(&start))
            .unwrap();
        if d.status.outcome != Outcome::Converged {
            continue;
        }
        solved += 1;
        assert!(d.status.kkt.max() <= 1e-6, "{:?}", d.status);
        // The constraints again, by the Algorithm-2 host path's own code (the exact
        // network, not the rounded one).
        let mut hp = HostPaddle {
            base: BASE,
            net: &mut host,
            v_in: Vector3::new(s[0], s[1], s[2]),
            at: Vector2::new(s[3], s[4]),
            task,
        };
        let mut grad = [0.0; 5];
        let (dist, g) = hp.evaluate(&d.action, &[0.0; 6], &mut grad).unwrap();
        for (k, v) in g.iter().enumerate() {
            assert!(*v <= 1e-3, "constraint {k} at {v} for {task:?}");
        }
        let a2 = long.solve_host(&mut hp, &start, None).unwrap();
        let a2_feasible = a2.constraints.iter().all(|v| *v <= 1e-6);
        if a2_feasible {
            assert!(
                dist <= a2.cost + 1e-3,
                "SQP lands {dist} from the goal, 400 Algorithm-2 iterations {}",
                a2.cost
            );
        }
    }
    assert!(solved >= 6, "{solved} of 8 decisions solved");
}

#[test]
fn episodes_under_sqp_are_deterministic_and_count_their_solved_decisions() {
    let physics = Physics::default();
    let runner = Runner::evaluation(&physics, Controller::Sqp, 3);
    let model = PaddleModel::analytic(BASE);
    let tasks = Task::list(6, 4);
    let first = runner.run(&model, &tasks).unwrap();
    let again = runner.run(&model, &tasks).unwrap();
    let mut solved = 0;
    for (a, b) in first.iter().zip(&again) {
        assert_eq!(a.landings, b.landings);
        assert_eq!(a.solved, b.solved);
        assert_eq!(a.solved.len(), a.samples.len());
        solved += a.solved.iter().filter(|x| **x).count();
    }
    assert!(solved > 0, "no decision solved");
}
