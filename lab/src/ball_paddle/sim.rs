//! The ball-paddle world: ballistic flight in closed form, impacts in rapier3d.
//!
//! The paddle meets the ball at a fixed hit height (z = 0) under wherever it falls. Its
//! orientation is roll about x then pitch about y, so its normal is
//! `n = (sin p cos r, −sin r, cos p cos r)`. The impact is simulated by rapier with
//! restitution and friction, so the ball picks up spin and loses tangential speed the way
//! a real paddle makes it; gravity is off during the few milliseconds of contact (the
//! flight accounts for it exactly).

use nalgebra::{Rotation3, Vector2, Vector3};
use rapier3d::prelude::*;

/// Gravity, m/s².
pub const G: f64 = 9.81;

/// Physical constants of the world.
#[derive(Clone, Debug)]
pub struct Physics {
    /// Ball radius, m.
    pub radius: f64,
    /// Ball density, kg/m³ (a 40 mm, 2.7 g table-tennis ball is about 80).
    pub density: f64,
    /// Restitution of ball and paddle.
    pub restitution: f64,
    /// Friction coefficient of ball and paddle.
    pub friction: f64,
    /// Contact simulation step, s.
    pub dt: f64,
    /// The arm reaches `|x|, |y| ≤ workspace`, m.
    pub workspace: f64,
    /// Below this upward speed after a hit the ball is lost, m/s.
    pub min_rebound: f64,
}

impl Default for Physics {
    fn default() -> Self {
        Physics {
            radius: 0.02,
            density: 80.0,
            restitution: 0.85,
            friction: 0.3,
            dt: 1e-3,
            workspace: 1.5,
            min_rebound: 0.5,
        }
    }
}

/// The paddle's unit normal for a roll and a pitch.
pub fn normal(roll: f64, pitch: f64) -> Vector3<f64> {
    Vector3::new(
        pitch.sin() * roll.cos(),
        -roll.sin(),
        pitch.cos() * roll.cos(),
    )
}

/// The result of one impact.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rebound {
    /// Ball velocity after the impact.
    pub velocity: Vector3<f64>,
    /// Ball spin after the impact, rad/s.
    pub spin: Vector3<f64>,
}

fn v3(v: Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn n3(v: Vector) -> Vector3<f64> {
    Vector3::new(v.x as f64, v.y as f64, v.z as f64)
}

impl Physics {
    /// Simulates the impact of a ball arriving with `v_in` and `spin` on a paddle moving
    /// at `v_paddle` with the given roll and pitch. Deterministic: a fresh world each time.
    pub fn impact(
        &self,
        v_in: Vector3<f64>,
        spin: Vector3<f64>,
        v_paddle: Vector3<f64>,
        roll: f64,
        pitch: f64,
    ) -> Rebound {
        let n = normal(roll, pitch);
        let half = 0.01;
        let v_rel = v_in - v_paddle;
        // Start the ball 2 ms before contact along its relative path.
        let lead = 2e-3;
        let start = n * (half + self.radius) - v_rel * lead;
        let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), pitch)
            * Rotation3::from_axis_angle(&Vector3::x_axis(), roll);
        let axis = rot.scaled_axis();

        let (mut bodies, mut colliders, paddle, ball) =
            self.world(start, v3(axis), v_in, spin, v_paddle, half);
        let mut pipeline = PhysicsPipeline::new();
        let mut islands = IslandManager::new();
        let mut broad_phase = DefaultBroadPhase::new();
        let mut narrow_phase = NarrowPhase::new();
        let mut impulse_joints = ImpulseJointSet::new();
        let mut multibody_joints = MultibodyJointSet::new();
        let mut soft_bodies = SoftBodySet::new();
        let mut ccd = CCDSolver::new();
        let params = IntegrationParameters {
            dt: self.dt as f32,
            ..IntegrationParameters::default()
        };
        let mut touched = false;
        for _ in 0..200 {
            pipeline.step(
                Vector::ZERO,
                &params,
                &mut islands,
                &mut broad_phase,
                &mut narrow_phase,
                &mut bodies,
                &mut colliders,
                &mut impulse_joints,
                &mut multibody_joints,
                &mut soft_bodies,
                &mut ccd,
                &(),
                &(),
            );
            let (b, p) = (&bodies[ball], &bodies[paddle]);
            let rel = n3(b.linvel()) - n3(p.linvel());
            let gap = (n3(b.translation()) - n3(p.translation())).dot(&n) - half - self.radius;
            if rel.dot(&n) > 0.0 {
                touched = true;
            }
            // Done once separating and clear of the paddle.
            if touched && gap > 2e-3 {
                break;
            }
        }
        let b = &bodies[ball];
        Rebound {
            velocity: n3(b.linvel()),
            spin: n3(b.angvel()),
        }
    }

    /// The paddle (kinematic, rotated by `axis`) and the ball at `start`, as rapier bodies.
    fn world(
        &self,
        start: Vector3<f64>,
        axis: Vector,
        v_in: Vector3<f64>,
        spin: Vector3<f64>,
        v_paddle: Vector3<f64>,
        half: f64,
    ) -> (RigidBodySet, ColliderSet, RigidBodyHandle, RigidBodyHandle) {
        let mut bodies = RigidBodySet::new();
        let mut colliders = ColliderSet::new();
        let paddle = bodies.insert(
            RigidBodyBuilder::kinematic_velocity_based()
                .rotation(axis)
                .linvel(v3(v_paddle)),
        );
        colliders.insert_with_parent(
            ColliderBuilder::cuboid(0.2, 0.2, half as f32)
                .restitution(self.restitution as f32)
                .friction(self.friction as f32),
            paddle,
            &mut bodies,
        );
        let ball = bodies.insert(
            RigidBodyBuilder::dynamic()
                .translation(v3(start))
                .linvel(v3(v_in))
                .angvel(v3(spin))
                .ccd_enabled(true)
                .can_sleep(false),
        );
        colliders.insert_with_parent(
            ColliderBuilder::ball(self.radius as f32)
                .density(self.density as f32)
                .restitution(self.restitution as f32)
                .friction(self.friction as f32),
            ball,
            &mut bodies,
        );
        (bodies, colliders, paddle, ball)
    }
}

/// Position after `t` seconds of flight from `p0` at `v0`.
pub fn position(p0: Vector3<f64>, v0: Vector3<f64>, t: f64) -> Vector3<f64> {
    p0 + v0 * t - Vector3::new(0.0, 0.0, 0.5 * G * t * t)
}

/// Time until a ball leaving the hit height upward at `v_z` comes back down to it.
pub fn flight_time(v_z: f64) -> Option<f64> {
    (v_z > 0.0).then(|| 2.0 * v_z / G)
}

/// Where, on the hit plane, a ball hit at `from` with velocity `v` comes down; with the
/// flight time and the arrival velocity.
pub fn landing(from: Vector2<f64>, v: Vector3<f64>) -> Option<(Vector2<f64>, f64, Vector3<f64>)> {
    let t = flight_time(v.z)?;
    Some((
        from + Vector2::new(v.x, v.y) * t,
        t,
        Vector3::new(v.x, v.y, -v.z),
    ))
}
