//! The paper's controller (Eq. 14) as an [`ActionProblem`]: choose paddle velocity, roll and
//! pitch so that the ball next comes down at the goal, with the impact speed in a band and
//! the landing point outside the obstacles. The landing point runs through the model, so
//! the gradients with respect to the action come from autograd through the network.
//!
//! [`Constraints::Ours`] adds two constraints the paper does not have: the predicted
//! rebound must rise at least [`MIN_UP_SPEED`] (so the ball stays in play), and the ball
//! must approach the paddle along its normal at [`MIN_APPROACH`] or more (a paddle that
//! recedes from the ball does not hit it, whatever Eq. 15 says); roll and pitch are kept
//! in ±[`TILT_LIMIT`] by projection and the action moves by Adam ([`control_config`]).
//! [`Constraints::Paper`] is Eq. 14 as written: the speed band, the tilt limits as
//! constraints with multipliers and the obstacles, nothing else, solved by plain
//! gradient steps with no action box ([`paper_config`]).

use super::analytic::Analytic;
use super::dual::D;
use super::sim::G;
use super::tasks::{MAX_OBSTACLES, Task};
use candle_core::{Device, Module, Tensor};
use nalgebra::{Vector2, Vector3};
use suffice::Result;
use suffice::control::{ActionProblem, ActionStep, ControlConfig, HostActionProblem};
use suffice::model::HostMlp;

/// Action layout: paddle velocity (3), roll, pitch.
pub const ACTION_DIM: usize = 5;

/// Least upward speed of the predicted rebound, m/s (an apex of 0.32 m).
pub const MIN_UP_SPEED: f64 = 2.5;

/// Least approach speed of the ball along the paddle normal, m/s.
pub const MIN_APPROACH: f64 = 1.0;

/// The limit on roll and on pitch, rad (Eq. 14's `roll_min`, `roll_max`, `pitch_min`,
/// `pitch_max`; the paper gives no value).
pub const TILT_LIMIT: f64 = 0.35;

/// Which constraints the controller imposes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Constraints {
    /// Eq. 14 plus the rebound and approach constraints; the tilt limits by projection.
    #[default]
    Ours,
    /// Eq. 14 as written: speed band, tilt limits (with multipliers) and obstacles.
    Paper,
}

impl Constraints {
    /// Constraints per decision.
    pub fn count(self) -> usize {
        match self {
            Constraints::Ours => 4 + MAX_OBSTACLES,
            Constraints::Paper => 6 + MAX_OBSTACLES,
        }
    }

    /// A name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Constraints::Ours => "ours (Eq. 14 + rebound ≥ 2.5 m/s + approach ≥ 1 m/s, Adam)",
            Constraints::Paper => "the paper's (Eq. 14 as written, gradient steps)",
        }
    }
}

/// Bounds on the action and the solver settings of [`Constraints::Ours`].
pub fn control_config(iterations: usize) -> ControlConfig {
    ControlConfig {
        step: ActionStep::Adam { lr: 0.05 },
        dual_lr: 2.0,
        iterations,
        tol: 1e-5,
        kkt_tol: 1e-6,
        stop_when_solved: false,
        lower: vec![-1.0, -1.0, -1.0, -TILT_LIMIT, -TILT_LIMIT],
        upper: vec![1.0, 1.0, 3.0, TILT_LIMIT, TILT_LIMIT],
    }
}

/// Algorithm 2 as the paper runs it on Eq. 14 ([`Constraints::Paper`]): `a ← a − lr ∇_a L`,
/// `λ ← [λ + dual_lr g]₊`, a fixed number of iterations, no action box.
pub fn paper_config(iterations: usize, lr: f64, dual_lr: f64) -> ControlConfig {
    ControlConfig {
        step: ActionStep::Gradient { lr },
        dual_lr,
        iterations,
        tol: 0.0,
        kkt_tol: 1e-6,
        stop_when_solved: false,
        lower: vec![f64::NEG_INFINITY; ACTION_DIM],
        upper: vec![f64::INFINITY; ACTION_DIM],
    }
}

/// One decision to make: the ball's arrival and the task.
pub struct Situation<'a> {
    /// Ball velocity just before the hit.
    pub v_in: Vector3<f64>,
    /// Where on the hit plane the ball is hit.
    pub at: Vector2<f64>,
    /// The task.
    pub task: &'a Task,
}

/// A batch of decisions through one model.
pub struct PaddleProblem<'a> {
    model: &'a dyn Module,
    v_in: Tensor,
    at: Tensor,
    goal: Tensor,
    v_min: Tensor,
    v_max: Tensor,
    centres: Tensor,
    radii: Tensor,
    constraints: Constraints,
}

fn rows(values: Vec<f32>, cols: usize, dev: &Device) -> Result<Tensor> {
    let n = values.len() / cols;
    Ok(Tensor::from_vec(values, (n, cols), dev)?)
}

/// The landing point `p(v_out)` of a ball hit at `at`: differentiable, as the controller needs.
pub fn landing_point(v_out: &Tensor, at: &Tensor) -> Result<Tensor> {
    // A ball predicted not to rise gets the flight time of a weak rebound, keeping p finite.
    let t = v_out
        .narrow(1, 2, 1)?
        .clamp(0.05, f64::MAX)?
        .affine(2.0 / G, 0.0)?;
    Ok((at + v_out.narrow(1, 0, 2)?.broadcast_mul(&t)?)?)
}

impl<'a> PaddleProblem<'a> {
    /// The decisions for `situations` through `model`.
    pub fn new(model: &'a dyn Module, situations: &[Situation], dev: &Device) -> Result<Self> {
        let mut v = Vec::new();
        let (mut at, mut goal, mut vmin, mut vmax, mut c, mut r) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        for s in situations {
            v.extend(s.v_in.iter().map(|x| *x as f32));
            at.extend([s.at.x as f32, s.at.y as f32]);
            goal.extend([s.task.goal.x as f32, s.task.goal.y as f32]);
            vmin.push(s.task.v_min as f32);
            vmax.push(s.task.v_max as f32);
            for k in 0..MAX_OBSTACLES {
                let (centre, radius) = s.task.obstacle_slot(k);
                c.extend([centre.x as f32, centre.y as f32]);
                r.push(radius as f32);
            }
        }
        let b = situations.len();
        Ok(PaddleProblem {
            model,
            v_in: rows(v, 3, dev)?,
            at: rows(at, 2, dev)?,
            goal: rows(goal, 2, dev)?,
            v_min: rows(vmin, 1, dev)?,
            v_max: rows(vmax, 1, dev)?,
            centres: Tensor::from_vec(c, (b, MAX_OBSTACLES, 2), dev)?,
            radii: rows(r, MAX_OBSTACLES, dev)?,
            constraints: Constraints::Ours,
        })
    }

    /// The same decisions under `constraints`.
    pub fn with(self, constraints: Constraints) -> Self {
        PaddleProblem {
            constraints,
            ..self
        }
    }

    /// The model's prediction of the ball velocity after the hit, for each row's action.
    pub fn predict(&self, action: &Tensor) -> Result<Tensor> {
        let input = Tensor::cat(&[&self.v_in, action], 1)?;
        Ok(self.model.forward(&input)?)
    }
}

fn norm(x: &Tensor, dim: usize) -> Result<Tensor> {
    Ok(x.sqr()?.sum_keepdim(dim)?.affine(1.0, 1e-9)?.sqrt()?)
}

impl ActionProblem for PaddleProblem<'_> {
    fn num_constraints(&self) -> usize {
        self.constraints.count()
    }

    fn evaluate(&self, action: &Tensor) -> Result<(Tensor, Tensor)> {
        let v_out = self.predict(action)?;
        let p = landing_point(&v_out, &self.at)?;
        let cost = norm(&(&p - &self.goal)?, 1)?.squeeze(1)?;
        let v_rel = (&self.v_in - action.narrow(1, 0, 3)?)?;
        let speed = norm(&v_rel, 1)?;
        let too_fast = (&speed - &self.v_max)?;
        let too_slow = (&self.v_min - &speed)?;
        let (roll, pitch) = (action.narrow(1, 3, 1)?, action.narrow(1, 4, 1)?);
        let to_centres = p.unsqueeze(1)?.broadcast_sub(&self.centres)?;
        let inside = (&self.radii - norm(&to_centres, 2)?.squeeze(2)?)?;
        if self.constraints == Constraints::Paper {
            let over = |x: &Tensor| x.affine(1.0, -TILT_LIMIT);
            let under = |x: &Tensor| x.affine(-1.0, -TILT_LIMIT);
            let g = [
                too_fast,
                too_slow,
                over(&roll)?,
                under(&roll)?,
                over(&pitch)?,
                under(&pitch)?,
                inside,
            ];
            return Ok((cost, Tensor::cat(&g, 1)?));
        }
        let weak = v_out.narrow(1, 2, 1)?.neg()?.affine(1.0, MIN_UP_SPEED)?;
        let cr = roll.cos()?;
        let n = Tensor::cat(
            &[
                pitch.sin()?.mul(&cr)?,
                roll.sin()?.neg()?,
                pitch.cos()?.mul(&cr)?,
            ],
            1,
        )?;
        let receding = n.mul(&v_rel)?.sum_keepdim(1)?.affine(1.0, MIN_APPROACH)?;
        Ok((
            cost,
            Tensor::cat(&[too_fast, too_slow, weak, receding, inside], 1)?,
        ))
    }
}

/// The same decision for one situation on the host (the fast path): Eq. 15 and the
/// constraints by forward-mode dual numbers, the network by [`HostMlp::vjp`].
pub struct HostPaddle<'a> {
    /// The analytic base.
    pub base: Analytic,
    /// The residual network on the host.
    pub net: &'a mut HostMlp,
    /// The situation.
    pub v_in: Vector3<f64>,
    /// Where the ball is hit.
    pub at: Vector2<f64>,
    /// The task.
    pub task: &'a Task,
}

type D5 = D<ACTION_DIM>;
type D8 = D<8>;

fn normal_dual<const N: usize>(roll: D<N>, pitch: D<N>) -> [D<N>; 3] {
    let cr = roll.cos();
    [pitch.sin() * cr, -roll.sin(), pitch.cos() * cr]
}

fn norm_dual<const N: usize>(x: &[D<N>]) -> D<N> {
    (x.iter().fold(D::c(0.0), |s, v| s + *v * *v) + 1e-9).sqrt()
}

impl HostActionProblem for HostPaddle<'_> {
    fn num_constraints(&self) -> usize {
        4 + MAX_OBSTACLES
    }

    fn evaluate(&mut self, a: &[f64], lambda: &[f64], grad: &mut [f64]) -> Result<(f64, Vec<f64>)> {
        // Eq. 15 with derivatives in the action.
        let ad: [D5; ACTION_DIM] = std::array::from_fn(|k| D5::var(a[k], k));
        let v_p = [ad[0], ad[1], ad[2]];
        let n = normal_dual(ad[3] + self.base.roll_error, ad[4]);
        let v_rel: [D5; 3] = std::array::from_fn(|j| D5::c(self.v_in[j]) - v_p[j]);
        let dot = (0..3).fold(D5::c(0.0), |s, j| s + n[j] * v_rel[j]);
        let base: [D5; 3] =
            std::array::from_fn(|j| (v_rel[j] - n[j] * dot * 2.0) * self.base.alpha + v_p[j]);
        // The network's correction.
        let x: Vec<f32> = self
            .v_in
            .iter()
            .chain(a.iter())
            .map(|v| *v as f32)
            .collect();
        let y = self.net.forward(&x)?;
        let v_out: [f64; 3] = std::array::from_fn(|j| base[j].v + y[j] as f64);

        // The Lagrangian in (action, v_out): variables 0..5 and 5..8.
        let a8: [D8; ACTION_DIM] = std::array::from_fn(|k| D8::var(a[k], k));
        let vo: [D8; 3] = std::array::from_fn(|j| D8::var(v_out[j], 5 + j));
        let t = vo[2].at_least(0.05) * (2.0 / G);
        let p = [vo[0] * t + self.at.x, vo[1] * t + self.at.y];
        let cost = norm_dual(&[p[0] + (-self.task.goal.x), p[1] + (-self.task.goal.y)]);
        let rel: [D8; 3] = std::array::from_fn(|j| D8::c(self.v_in[j]) - a8[j]);
        let speed = norm_dual(&rel);
        let n8 = normal_dual(a8[3], a8[4]);
        let mut g = vec![
            speed + (-self.task.v_max),
            -speed + self.task.v_min,
            -vo[2] + MIN_UP_SPEED,
            (0..3).fold(D8::c(0.0), |s, j| s + n8[j] * rel[j]) + MIN_APPROACH,
        ];
        for k in 0..MAX_OBSTACLES {
            let (c, r) = self.task.obstacle_slot(k);
            g.push(-norm_dual(&[p[0] + (-c.x), p[1] + (-c.y)]) + r);
        }
        let lagrangian = g.iter().zip(lambda).fold(cost, |s, (gk, l)| s + *gk * *l);
        // Chain rule: ∂L/∂a + (∂L/∂v_out)ᵀ (∂base/∂a + ∂net/∂a).
        let dl_dv: [f64; 3] = std::array::from_fn(|j| lagrangian.d[5 + j]);
        let net_part = self.net.vjp(&dl_dv.map(|v| v as f32))?;
        for k in 0..ACTION_DIM {
            let through_base: f64 = (0..3).map(|j| dl_dv[j] * base[j].d[k]).sum();
            grad[k] = lagrangian.d[k] + through_base + net_part[3 + k] as f64;
        }
        Ok((cost.v, g.iter().map(|x| x.v).collect()))
    }
}
