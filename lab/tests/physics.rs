//! The ball-paddle physics against rapier and the closed forms: free flight, impacts,
//! and Eq. 7 in `f64` and as a candle module.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Module, Tensor};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::controller;
use lab::ball_paddle::sim::{self, G, Physics};
use nalgebra::Vector3;
use rapier3d::prelude::*;
use suffice::rng::Rng;

/// A ball in free flight in rapier, stepped at `dt`: `(time, position)` per step.
fn rapier_flight(
    p0: Vector3<f64>,
    v0: Vector3<f64>,
    dt: f64,
    steps: usize,
) -> Vec<(f64, Vector3<f64>)> {
    let mut bodies = RigidBodySet::new();
    let mut colliders = ColliderSet::new();
    let v = |x: Vector3<f64>| Vector::new(x.x as f32, x.y as f32, x.z as f32);
    let ball = bodies.insert(RigidBodyBuilder::dynamic().translation(v(p0)).linvel(v(v0)));
    colliders.insert_with_parent(ColliderBuilder::ball(0.02), ball, &mut bodies);
    let mut pipeline = PhysicsPipeline::new();
    let (mut islands, mut bp, mut np) = (
        IslandManager::new(),
        DefaultBroadPhase::new(),
        NarrowPhase::new(),
    );
    let (mut ij, mut mj, mut sb, mut ccd) = (
        ImpulseJointSet::new(),
        MultibodyJointSet::new(),
        SoftBodySet::new(),
        CCDSolver::new(),
    );
    let params = IntegrationParameters {
        dt: dt as f32,
        ..IntegrationParameters::default()
    };
    let mut out = Vec::new();
    for k in 1..=steps {
        pipeline.step(
            Vector::new(0.0, 0.0, -G as f32),
            &params,
            &mut islands,
            &mut bp,
            &mut np,
            &mut bodies,
            &mut colliders,
            &mut ij,
            &mut mj,
            &mut sb,
            &mut ccd,
            &(),
            &(),
        );
        let t = bodies[ball].translation();
        out.push((
            k as f64 * dt,
            Vector3::new(t.x as f64, t.y as f64, t.z as f64),
        ));
    }
    out
}

#[test]
fn ballistic_flight_agrees_with_the_closed_form() {
    let (p0, v0, dt) = (
        Vector3::new(0.3, -0.2, 0.0),
        Vector3::new(0.8, -0.5, 4.0),
        1e-3,
    );
    let flight = rapier_flight(p0, v0, dt, 1000);
    for &(t, p) in &flight {
        // Symplectic Euler lags the parabola by at most g·dt·t/2 in height; the rest is f32.
        let bound = 0.5 * G * dt * t + 1e-4;
        assert!(
            (p - sim::position(p0, v0, t)).norm() <= bound,
            "t = {t}: {p:?}"
        );
    }
    // The fall point: where the simulated flight comes back down through z = 0.
    let (landing, t_land, v_land) = sim::landing(p0.xy(), v0).expect("rises");
    let k = flight
        .iter()
        .position(|(_, p)| p.z < 0.0)
        .expect("comes down");
    let (t0, a) = flight[k - 1];
    let (t1, b) = flight[k];
    let crossing = a + (b - a) * (a.z / (a.z - b.z));
    assert!(
        (crossing.xy() - landing).norm() < 0.5 * G * dt * t_land * 0.3 + 2e-3,
        "{crossing:?} vs {landing:?}"
    );
    assert!(t0 <= t_land + dt && t_land <= t1 + dt);
    assert!((v_land - Vector3::new(v0.x, v0.y, -v0.z)).norm() < 1e-12);
    // The controller's differentiable p(·) is the same function.
    let v = Tensor::new(&[[v0.x as f32, v0.y as f32, v0.z as f32]], &Device::Cpu).unwrap();
    let at = Tensor::new(&[[p0.x as f32, p0.y as f32]], &Device::Cpu).unwrap();
    let p = controller::landing_point(&v, &at)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    assert!((p[0][0] as f64 - landing.x).abs() < 1e-5 && (p[0][1] as f64 - landing.y).abs() < 1e-5);
}

#[test]
fn frictionless_impacts_match_eq7_up_to_its_tangential_scaling() {
    let physics = Physics {
        friction: 0.0,
        ..Physics::default()
    };
    let model = Analytic {
        alpha: physics.restitution,
        roll_error: 0.0,
    };
    let mut rng = Rng::seed_from(11);
    let mut worst: f64 = 0.0;
    for _ in 0..100 {
        let v_in = Vector3::new(
            rng.uniform(-1.5, 1.5),
            rng.uniform(-1.5, 1.5),
            -rng.uniform(2.5, 5.0),
        );
        let v_p = Vector3::new(
            rng.uniform(-1.0, 1.0),
            rng.uniform(-1.0, 1.0),
            rng.uniform(-0.5, 2.0),
        );
        let (roll, pitch) = (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3));
        let n = sim::normal(roll, pitch);
        let v_rel = v_in - v_p;
        if n.dot(&v_rel) > -0.5 {
            continue; // the paddle would not meet the ball
        }
        let truth = physics
            .impact(v_in, Vector3::zeros(), v_p, roll, pitch)
            .velocity;
        let eq7 = model.predict(v_in, v_p, roll, pitch);
        // Eq. 15 scales the whole reflected velocity by α; a frictionless engine keeps the
        // tangential part. So they differ by (1 − α)·|v_rel,t|, plus the contact solver's error.
        let tangential = (v_rel - n * n.dot(&v_rel)).norm();
        let excess = (truth - eq7).norm() - (1.0 - model.alpha) * tangential;
        worst = worst.max(excess);
    }
    eprintln!("worst excess over (1 − α)|v_t|: {worst:.4} m/s");
    assert!(worst < 0.02, "{worst}");
}

#[test]
fn candle_eq7_matches_the_f64_formula() {
    let model = Analytic {
        alpha: 0.85,
        roll_error: 0.1,
    };
    let x = [0.3, -0.4, -3.5, 0.1, 0.2, 1.0, 0.15, -0.2];
    let t = Tensor::new(&[x.map(|v| v as f32)], &Device::Cpu).unwrap();
    let got = model.forward(&t).unwrap().to_vec2::<f32>().unwrap();
    let want = model.predict(
        Vector3::new(x[0], x[1], x[2]),
        Vector3::new(x[3], x[4], x[5]),
        x[6],
        x[7],
    );
    for j in 0..3 {
        assert!((got[0][j] as f64 - want[j]).abs() < 1e-5);
    }
}

#[test]
fn frictionless_straight_impact_reverses_with_restitution() {
    let p = Physics {
        friction: 0.0,
        ..Physics::default()
    };
    let r = p.impact(
        Vector3::new(0.0, 0.0, -4.0),
        Vector3::zeros(),
        Vector3::zeros(),
        0.0,
        0.0,
    );
    assert!(
        (r.velocity.z - 4.0 * p.restitution).abs() < 0.02,
        "{:?}",
        r.velocity
    );
    assert!(r.velocity.xy().norm() < 1e-4);
}
