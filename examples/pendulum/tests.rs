//! The pendulum's physics, the analytic model's gradients and the quick pipeline.

use lab::pendulum::mpc::{Balance, Model};
use lab::pendulum::system::{DT, Pendulum};
use suffice::control::{HostHorizonProblem, Policy, host_lagrangian};

#[test]
fn the_real_pendulum_falls_from_upright_and_friction_slows_it() {
    let p = Pendulum::real();
    let x = p.step([0.1, 0.0], 0.0);
    // Falls away from upright (θ grows), by about g sin θ t²/2 minus friction.
    assert!(x[0] > 0.1 && x[0] < 0.1 + 0.5 * 9.81 * 0.1f64.sin() * DT * DT + 1e-9);
    let frictionless = Pendulum {
        viscous: 0.0,
        coulomb: 0.0,
        ..p
    }
    .step([0.1, 0.0], 0.0);
    assert!(frictionless[0] > x[0]);
    // The torque limit: more than U_MAX acts as U_MAX.
    assert_eq!(
        p.step([0.0, 0.0], 100.0),
        p.step([0.0, 0.0], lab::pendulum::system::U_MAX)
    );
}

#[test]
fn the_analytic_models_horizon_gradient_matches_finite_differences() {
    let mut b = Balance {
        model: Model::analytic(Pendulum::faulty()),
    };
    let (t, s0) = (8, [0.2, -0.3]);
    let plan: Vec<f64> = (0..t).map(|i| 0.3 * (i as f64).sin()).collect();
    let lambda: Vec<f64> = (0..=t).map(|i| 0.1 * i as f64).collect();
    let (_, _, grad) = host_lagrangian(&mut b, &s0, t, &plan, &lambda).unwrap();
    let l = |b: &mut Balance, p: &[f64]| {
        let (c, g, _) = host_lagrangian(b, &s0, t, p, &lambda).unwrap();
        c + g.iter().zip(&lambda).map(|(g, l)| g * l).sum::<f64>()
    };
    for k in 0..t {
        let (mut up, mut down) = (plan.clone(), plan.clone());
        up[k] += 1e-6;
        down[k] -= 1e-6;
        let fd = (l(&mut b, &up) - l(&mut b, &down)) / 2e-6;
        assert!(
            (fd - grad[k]).abs() < 1e-5 * (1.0 + fd.abs()),
            "{k}: {fd} vs {}",
            grad[k]
        );
    }
    assert_eq!(b.state_dim(), 2);
}

/// What SQP reads of `Balance` (Jacobians, Hessians) and what Algorithm 2 reads (the
/// Jacobian's products by default) state one problem: the SQP's solution through the
/// analytic model is a KKT point by the first-order path's gradient.
#[test]
fn the_second_order_controller_solves_the_problem_the_first_order_path_states() {
    use suffice::control::Kkt;
    let mut b = Balance {
        model: Model::analytic(Pendulum::faulty()),
    };
    let mut sqp = lab::pendulum::mpc::sqp_policy().unwrap();
    let s0 = [0.2, -0.3];
    let d = sqp.decide(&mut b, &s0, None).unwrap();
    assert!(d.status.converged(), "{:?}", d.status);
    let (cost, g, grad) = host_lagrangian(&mut b, &s0, 20, &d.plan, &d.lambda).unwrap();
    assert!((cost - d.cost).abs() <= 1e-9 * cost.abs().max(1.0));
    let u = lab::pendulum::system::U_MAX;
    let kkt = Kkt::at(&d.plan, (&[-u; 20], &[u; 20]), &grad, &g, &d.lambda);
    assert!(kkt.max() <= 1e-6, "{kkt:?}");
}

#[test]
fn quick_pipeline_runs_and_writes_its_table_and_figure() {
    let spec = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("constraints/pendulum.toml");
    let (mut s, _) = crate::settings(&spec).unwrap();
    s.quick();
    let out = std::env::temp_dir().join(format!("suffice-pendulum-{}", std::process::id()));
    let folder = suffice::io::RunFolder::lock(&out).unwrap();
    let table = crate::experiment::run(&s, folder.path()).unwrap();
    for kind in crate::experiment::Kind::ALL {
        assert!(table.contains(kind.name()), "{table}");
    }
    assert!(
        table.contains("every sample near upright ≤ 0.01, success:"),
        "{table}"
    );
    assert!(
        table.contains("mean error near upright ≤ 0.004, cost:"),
        "{table}"
    );
    assert!(!table.contains("NaN"));
    for f in [
        "table.md",
        "trajectory.png",
        "trajectory.svg",
        "dataset.safetensors",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    drop(folder);
    std::fs::remove_dir_all(&out).unwrap();
}
