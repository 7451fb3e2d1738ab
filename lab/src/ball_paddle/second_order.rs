//! The paper's controller (Eq. 14) for [`SqpPolicy`]: one decision as a horizon of one
//! step. The state is where and how the ball arrives, `s = (v_in, at)`; the model maps it
//! and the action to `(v_out, at)`; the stage holds the action's constraints (the impact
//! speed band and the approach along the normal), the final state the landing point's
//! (the rebound rises; the ball stays out of the obstacles) and the cost.
//!
//! Everything analytic (Eq. 15, the landing point, the constraints) has exact first and
//! second derivatives by [`D2`]; the network's come from [`JetMlp`]. The cost is
//! `½ ‖p − goal‖²` rather than Eq. 14's `‖p − goal‖`: a monotone transform with the same
//! minimisers on the same feasible set, without the distance's kink at the goal.

use super::analytic::Analytic;
use super::controller::{ACTION_DIM, MIN_APPROACH, MIN_UP_SPEED, control_config};
use super::dual::D2;
use super::sim::G;
use super::tasks::{MAX_OBSTACLES, Task};
use suffice::Result;
use suffice::control::{Expansion, HostHorizonProblem, SqpConfig, SqpPolicy};
use suffice::model::{Jet, JetMlp};

/// Model input: ball velocity before the hit (3) and the action (5).
const INPUT: usize = 3 + ACTION_DIM;
/// State: ball velocity (3) and where on the hit plane it is (2).
pub const STATE_DIM: usize = 5;
/// `z = (s, a)`.
const Z: usize = STATE_DIM + ACTION_DIM;

/// The width of the rounded PReLU kink the second-order controller sees (in
/// pre-activation units); the decisions' outcomes are those of the exact network.
pub const SMOOTHING: f64 = 0.01;

/// The impact model in `f64` with derivatives: Eq. 15, a network, or Eq. 15 plus one.
#[derive(Clone, Debug)]
pub enum ImpactJet {
    /// Eq. 15 alone.
    Analytic(Analytic),
    /// A network predicting the rebound.
    Full(JetMlp),
    /// Eq. 15 plus a network's correction.
    Residual(Analytic, JetMlp),
}

impl ImpactJet {
    fn parts(&self) -> (Option<&Analytic>, Option<&JetMlp>) {
        match self {
            ImpactJet::Analytic(b) => (Some(b), None),
            ImpactJet::Full(n) => (None, Some(n)),
            ImpactJet::Residual(b, n) => (Some(b), Some(n)),
        }
    }
}

/// Eq. 15 at `x = (v_in, v_paddle, roll, pitch)` with the roll error, per output.
fn eq15(base: &Analytic, x: &[f64]) -> [D2<INPUT>; 3] {
    let xd: [D2<INPUT>; INPUT] = std::array::from_fn(|k| D2::var(x[k], k));
    let n = normal(xd[6] + base.roll_error, xd[7]);
    let v_rel: [D2<INPUT>; 3] = std::array::from_fn(|j| xd[j] - xd[3 + j]);
    let dot = (0..3).fold(D2::c(0.0), |s, j| s + n[j] * v_rel[j]);
    std::array::from_fn(|j| (v_rel[j] - n[j] * dot * 2.0) * base.alpha + xd[3 + j])
}

fn normal<const N: usize>(roll: D2<N>, pitch: D2<N>) -> [D2<N>; 3] {
    let cr = roll.cos();
    [pitch.sin() * cr, -roll.sin(), pitch.cos() * cr]
}

fn norm<const N: usize>(x: &[D2<N>]) -> D2<N> {
    (x.iter().fold(D2::c(0.0), |s, v| s + *v * *v) + 1e-9).sqrt()
}

/// Model-input index `k` (`v_in`, then the action) as an index of `z = (v_in, at, a)`.
fn z_of(k: usize) -> usize {
    if k < 3 { k } else { k + 2 }
}

/// One decision of the paddle controller: the task and the model.
pub struct PaddleHorizon<'a> {
    model: &'a ImpactJet,
    task: &'a Task,
    jet: Jet,
    /// Eq. 15's Hessian per output at the last linearisation (zero without a base).
    base_hess: [[[f64; INPUT]; INPUT]; 3],
    y: [f64; 3],
    net_jac: [f64; 3 * INPUT],
}

impl<'a> PaddleHorizon<'a> {
    /// The decision for `task` through `model`.
    pub fn new(model: &'a ImpactJet, task: &'a Task) -> Self {
        PaddleHorizon {
            model,
            task,
            jet: Jet::default(),
            base_hess: [[[0.0; INPUT]; INPUT]; 3],
            y: [0.0; 3],
            net_jac: [0.0; 3 * INPUT],
        }
    }
}

/// The SQP controller over one step with the paper's action bounds.
pub fn sqp_policy() -> Result<SqpPolicy> {
    let c = control_config(1);
    SqpPolicy::new(
        SqpConfig {
            lower: c.lower,
            upper: c.upper,
            ..SqpConfig::default()
        },
        1,
    )
}

/// The state of a decision: the ball's velocity and where it is hit.
pub fn state(v_in: [f64; 3], at: [f64; 2]) -> [f64; STATE_DIM] {
    [v_in[0], v_in[1], v_in[2], at[0], at[1]]
}

impl HostHorizonProblem for PaddleHorizon<'_> {
    fn state_dim(&self) -> usize {
        STATE_DIM
    }
    fn stage_constraints(&self) -> usize {
        3
    }
    fn final_constraints(&self) -> usize {
        1 + MAX_OBSTACLES
    }

    fn linearize(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        let x: [f64; INPUT] = std::array::from_fn(|k| if k < 3 { s[k] } else { a[k - 3] });
        jac.iter_mut().for_each(|v| *v = 0.0);
        next.iter_mut().for_each(|v| *v = 0.0);
        let (base, net) = self.model.parts();
        if let Some(b) = base {
            for (j, o) in eq15(b, &x).iter().enumerate() {
                next[j] += o.v;
                for k in 0..INPUT {
                    jac[j * Z + z_of(k)] += o.d[k];
                }
                self.base_hess[j] = o.h;
            }
        }
        if let Some(n) = net {
            n.linearize(&x, &mut self.y, &mut self.net_jac, &mut self.jet)?;
            for j in 0..3 {
                next[j] += self.y[j];
                for k in 0..INPUT {
                    jac[j * Z + z_of(k)] += self.net_jac[j * INPUT + k];
                }
            }
        }
        // Where the ball is hit does not change at the hit.
        next[3..5].copy_from_slice(&s[3..5]);
        jac[3 * Z + 3] = 1.0;
        jac[4 * Z + 4] = 1.0;
        Ok(())
    }

    fn curvature(&mut self, _: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        let (base, net) = self.model.parts();
        let mut h = [0.0; INPUT * INPUT];
        if base.is_some() {
            for (j, bh) in self.base_hess.iter().enumerate() {
                for (r, row) in bh.iter().enumerate() {
                    for (c, v) in row.iter().enumerate() {
                        h[r * INPUT + c] += p[j] * v;
                    }
                }
            }
        }
        if let Some(n) = net {
            n.curvature(&self.jet, &p[..3], &mut h)?;
        }
        for r in 0..INPUT {
            for c in 0..INPUT {
                hess[z_of(r) * Z + z_of(c)] += h[r * INPUT + c];
            }
        }
        Ok(())
    }

    fn stage(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        lambda: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        let x: [D2<INPUT>; INPUT] =
            std::array::from_fn(|k| D2::var(if k < 3 { s[k] } else { a[k - 3] }, k));
        let rel: [D2<INPUT>; 3] = std::array::from_fn(|j| x[j] - x[3 + j]);
        let speed = norm(&rel);
        let n = normal(x[6], x[7]);
        let g = [
            speed + (-self.task.v_max),
            -speed + self.task.v_min,
            (0..3).fold(D2::c(0.0), |acc, j| acc + n[j] * rel[j]) + MIN_APPROACH,
        ];
        for (i, (gi, l)) in g.iter().zip(lambda).enumerate() {
            e.constraints[i] = gi.v;
            for r in 0..INPUT {
                e.jacobian[i * Z + z_of(r)] = gi.d[r];
                for c in 0..INPUT {
                    e.hessian[z_of(r) * Z + z_of(c)] += l * gi.h[r][c];
                }
            }
        }
        Ok(())
    }

    fn terminal(&mut self, s: &[f64], mu: &[f64], e: &mut Expansion) -> Result<()> {
        let x: [D2<STATE_DIM>; STATE_DIM] = std::array::from_fn(|k| D2::var(s[k], k));
        let t = x[2].at_least(0.05) * (2.0 / G);
        let p = [x[0] * t + x[3], x[1] * t + x[4]];
        let (dx, dy) = (p[0] + (-self.task.goal.x), p[1] + (-self.task.goal.y));
        let cost = (dx * dx + dy * dy) * 0.5;
        let mut g = vec![-x[2] + MIN_UP_SPEED];
        for k in 0..MAX_OBSTACLES {
            let (c, r) = self.task.obstacle_slot(k);
            g.push(-norm(&[p[0] + (-c.x), p[1] + (-c.y)]) + r);
        }
        e.cost = cost.v;
        e.gradient.copy_from_slice(&cost.d);
        for r in 0..STATE_DIM {
            for c in 0..STATE_DIM {
                e.hessian[r * STATE_DIM + c] = cost.h[r][c];
            }
        }
        for (i, (gi, m)) in g.iter().zip(mu).enumerate() {
            e.constraints[i] = gi.v;
            e.jacobian[i * STATE_DIM..(i + 1) * STATE_DIM].copy_from_slice(&gi.d);
            for r in 0..STATE_DIM {
                for c in 0..STATE_DIM {
                    e.hessian[r * STATE_DIM + c] += m * gi.h[r][c];
                }
            }
        }
        Ok(())
    }
}
