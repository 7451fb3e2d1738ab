//! A second-order solver for the horizon problem, beside Algorithm 2: sequential
//! quadratic programming over the plan, with the model's Jacobians (and curvature), the
//! constraints and action bounds linearised exactly, an `ℓ1` merit function for the line
//! search, and the same warm start as [`HorizonPolicy`](super::HorizonPolicy).
//!
//! Each iteration rolls the plan out ([`Linearization`]), assembles the Lagrangian's
//! Hessian and the constraints' Jacobian in the actions, solves the elastic QP
//! (`qp/`) for a step and new multipliers, and backtracks until the merit
//! `cost + ρ Σ max(0, g)` falls by a fraction of what the QP predicts. It stops when the
//! KKT residual at the current plan and multipliers — the same [`Kkt`] as Algorithm 2's
//! status — is within `kkt_tol`; what it returns is that pair.

use super::decision::{HorizonDecision, Policy};
use super::problem::HostHorizonProblem;
use super::qp::{self, Qp};
use super::second_order::Linearization;
use super::status::{Cycle, Kkt, Outcome, Status, outcome};
use super::warm::Warm;
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Settings of [`SqpPolicy`].
///
/// ```
/// use suffice::control::{Policy, SqpConfig, SqpPolicy};
/// let config = SqpConfig { lower: vec![-1.0], upper: vec![1.0], ..SqpConfig::default() };
/// assert_eq!(SqpPolicy::new(config.clone(), 20)?.horizon(), 20);
/// // A horizon of no steps has nothing to decide.
/// assert!(SqpPolicy::new(config, 0).is_err());
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SqpConfig {
    /// Iteration limit (QP steps per decision).
    pub iterations: usize,
    /// The KKT residual at which a decision is solved and the iterations stop.
    pub kkt_tol: f64,
    /// The merit function's first weight `ρ` on constraint violation; raised (×10, to
    /// 1e8) while a QP's multipliers reach it with its linearisation unmet.
    pub penalty: f64,
    /// Lower bounds per action component and step (may be `-inf`).
    pub lower: Vec<f64>,
    /// Upper bounds per action component and step (may be `inf`).
    pub upper: Vec<f64>,
}

impl Default for SqpConfig {
    /// 50 iterations, KKT tolerance 1e-6, penalty 100, and no bounds: set `lower` and
    /// `upper`, one per action component.
    fn default() -> Self {
        SqpConfig {
            iterations: 50,
            kkt_tol: 1e-6,
            penalty: 100.0,
            lower: Vec::new(),
            upper: Vec::new(),
        }
    }
}

impl SqpConfig {
    /// Checks the settings.
    pub fn check(&self) -> Result<()> {
        if self.iterations == 0 {
            return Err(Error::invalid("sqp.iterations", "must be at least 1"));
        }
        if !(self.kkt_tol.is_finite() && self.kkt_tol > 0.0) {
            return Err(Error::invalid(
                "sqp.kkt_tol",
                format!("must be finite and > 0, got {}", self.kkt_tol),
            ));
        }
        if !(self.penalty.is_finite() && self.penalty > 0.0) {
            return Err(Error::invalid(
                "sqp.penalty",
                format!("must be finite and > 0, got {}", self.penalty),
            ));
        }
        if self.lower.is_empty() || self.lower.len() != self.upper.len() {
            return Err(Error::invalid(
                "sqp.upper",
                format!(
                    "needs one bound per action component in both lower and upper, got {} and {}",
                    self.lower.len(),
                    self.upper.len()
                ),
            ));
        }
        for (j, (l, u)) in self.lower.iter().zip(&self.upper).enumerate() {
            if l.is_nan() || u.is_nan() || l > u {
                return Err(Error::invalid(
                    format!("sqp.lower[{j}]"),
                    format!("need lower ≤ upper, got {l}, {u}"),
                ));
            }
        }
        Ok(())
    }
}

/// The largest merit weight tried before a linearisation is called unmeetable.
const MAX_PENALTY: f64 = 1e8;

/// Receding-horizon control by SQP: the settings, the horizon and the warm start.
/// The example on [`Tracking`](super::Tracking) runs one with a state bound; here its
/// warm start and `reset`:
///
/// ```
/// use suffice::control::{JetDynamics, Policy, SqpConfig, SqpPolicy, Tracking, TrackingCost};
/// use suffice::model::{Activation, HostLayer, HostMlp};
/// // s' = s + 0.1 a through a one-layer "network" (linear, no hidden layer).
/// let layer = HostLayer { weight: vec![1.0f32, 0.1], bias: vec![0.0], n_in: 2, n_out: 1 };
/// let net = HostMlp::from_weights(&[layer], &[], Activation::Tanh)?;
/// use suffice::model::JetMlp;
/// let cost = TrackingCost {
///     reference: vec![1.0],
///     state_weight: vec![1.0],
///     action_weight: vec![0.01],
///     final_weight: vec![10.0],
///     ..TrackingCost::default()
/// };
/// let mut problem = Tracking::new(cost, JetDynamics::next_state(JetMlp::from_host(&net)), 1)?;
/// let config = SqpConfig { lower: vec![-2.0], upper: vec![2.0], ..SqpConfig::default() };
/// let mut policy = SqpPolicy::new(config, 10)?;
/// let first = policy.decide(&mut problem, &[0.0], None)?;
/// assert!(first.status.converged(), "{:?}", first.status);
/// policy.reset(); // a new episode: the same state gives the same decision
/// assert_eq!(policy.decide(&mut problem, &[0.0], None)?.plan, first.plan);
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct SqpPolicy {
    config: SqpConfig,
    warm: Warm,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl SqpPolicy {
    /// A policy over `horizon` steps; `config`'s bounds are per step.
    pub fn new(config: SqpConfig, horizon: usize) -> Result<Self> {
        config.check()?;
        if horizon == 0 {
            return Err(Error::invalid("horizon", "must be at least 1"));
        }
        let width = config.lower.len();
        Ok(SqpPolicy {
            lower: config.lower.repeat(horizon),
            upper: config.upper.repeat(horizon),
            warm: Warm::new(horizon, width),
            config,
        })
    }

    /// The settings.
    pub fn config(&self) -> &SqpConfig {
        &self.config
    }

    /// The next decision's starting plan and multipliers (the last solution shifted).
    pub fn warm_start(&self, stage_constraints: usize) -> Option<(Vec<f64>, Vec<f64>)> {
        self.warm.shifted(stage_constraints)
    }
}

/// SQP over the plan: every decision to the KKT tolerance, or a status saying why not.
impl Policy for SqpPolicy {
    fn horizon(&self) -> usize {
        self.warm.horizon
    }

    fn reset(&mut self) {
        self.warm.reset();
    }

    fn decide(
        &mut self,
        problem: &mut dyn HostHorizonProblem,
        state: &[f64],
        guess: Option<&[f64]>,
    ) -> Result<HorizonDecision> {
        let n = problem.state_dim();
        super::warm::check_state(state, n)?;
        let (m_s, m_f) = (problem.stage_constraints(), problem.final_constraints());
        let m = self.warm.horizon * m_s + m_f;
        let d = self.warm.width;
        let (mut plan, lambda) =
            self.warm
                .start(guess, (m_s, m_f), (&self.config.lower, &self.config.upper))?;
        if let Some(i) = plan.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid(format!("guess[{i}]"), "must be finite"));
        }
        for ((x, l), u) in plan.iter_mut().zip(&self.lower).zip(&self.upper) {
            *x = x.clamp(*l, *u);
        }
        let mut lam = lambda.unwrap_or_else(|| vec![0.0; m]);
        lam.iter_mut().for_each(|l| *l = l.max(0.0));
        let run = Run {
            spare: None,
            problem,
            s0: state,
            horizon: self.warm.horizon,
            bounds: (&self.lower, &self.upper),
            tol: self.config.kkt_tol,
        };
        let d_out = run.solve(&mut plan, &mut lam, &self.config)?;
        self.warm.keep(&plan, &lam);
        Ok(HorizonDecision {
            action: plan[..d].to_vec(),
            plan,
            lambda: lam,
            iterations: d_out.iterations,
            cost: d_out.cost,
            constraints: d_out.constraints,
            status: d_out.status,
        })
    }
}

struct Run<'a> {
    /// The last rejected or replaced rollout, its buffers reused by the next trial.
    spare: Option<Linearization>,
    problem: &'a mut dyn HostHorizonProblem,
    s0: &'a [f64],
    horizon: usize,
    bounds: (&'a [f64], &'a [f64]),
    tol: f64,
}

struct Solved {
    iterations: usize,
    cost: f64,
    constraints: Vec<f64>,
    status: Status,
}

impl Run<'_> {
    fn at(&mut self, plan: &[f64], lam: &[f64]) -> Result<Linearization> {
        Linearization::at(self.problem, self.s0, plan, lam, self.horizon)
    }

    /// The KKT residual at `(plan, lam)`, over the constraints not in `skip`.
    fn kkt(&self, lin: &Linearization, plan: &[f64], lam: &[f64], skip: &[usize]) -> Kkt {
        let (_, grad) = lin.adjoint(lam);
        self.kkt_at(lin, plan, lam, &grad, skip)
    }

    /// [`kkt`](Self::kkt) with the Lagrangian's gradient already at hand.
    fn kkt_at(
        &self,
        lin: &Linearization,
        plan: &[f64],
        lam: &[f64],
        grad: &[f64],
        skip: &[usize],
    ) -> Kkt {
        let mut g = lin.g.clone();
        for &k in skip {
            g[k] = g[k].min(0.0);
        }
        Kkt::at(plan, self.bounds, grad, &g, lam)
    }

    fn solve(mut self, plan: &mut Vec<f64>, lam: &mut Vec<f64>, c: &SqpConfig) -> Result<Solved> {
        let big_n = plan.len();
        let mut lin = self.at(plan, lam)?;
        if !lin.finite() {
            return Err(Error::NonFinite {
                step: 0,
                quantity: "cost, constraint or state of the starting plan".into(),
            });
        }
        // Multipliers carried from an infeasible decision sit at the penalty: start from
        // at most the largest one, so that they do not grow from one decision to the next.
        lam.iter_mut().for_each(|l| *l = l.min(MAX_PENALTY));
        let mut rho = lam
            .iter()
            .fold(c.penalty, |r, l| r.max(2.0 * l))
            .min(MAX_PENALTY);
        let mut unreachable: Vec<usize> = Vec::new();
        let mut unmet_linearisation = false;
        let mut damping = 0.0;
        let (mut taken, mut hit_cap, mut cycle) = (0, true, Cycle::default());
        for it in 0..c.iterations {
            // One adjoint pass: its gradient for the residual, its costates for the
            // model's curvature.
            let (p, grad) = lin.adjoint(lam);
            let kkt = self.kkt_at(&lin, plan, lam, &grad, &unreachable);
            if kkt.max() <= self.tol {
                hit_cap = false;
                break;
            }
            cycle.push(plan, lam);
            let (mut h, jac_g, grad_f) = lin.assemble(self.problem, &p)?;
            // A violated constraint no action moves is left out of the step.
            let row_scale = |k: usize| {
                jac_g[k * big_n..(k + 1) * big_n]
                    .iter()
                    .fold(0.0f64, |a, v| a.max(v.abs()))
            };
            for k in 0..lin.g.len() {
                if lin.g[k] > self.tol && row_scale(k) <= 1e-12 && !unreachable.contains(&k) {
                    unreachable.push(k);
                }
            }
            for &k in &unreachable {
                lam[k] = 0.0;
            }
            convexify(&mut h, big_n)?;
            let g_step: Vec<f64> = (0..lin.g.len())
                .map(|k| {
                    if unreachable.contains(&k) {
                        -1.0
                    } else {
                        lin.g[k]
                    }
                })
                .collect();
            let lo: Vec<f64> = plan.iter().zip(self.bounds.0).map(|(x, l)| l - x).collect();
            let hi: Vec<f64> = plan.iter().zip(self.bounds.1).map(|(x, u)| u - x).collect();
            // Levenberg–Marquardt damping on top: where the quadratic model overreaches
            // (a network's flat directions, a piecewise-linear model's kinks) the step
            // shortens; where full steps succeed the damping decays to 0 and the
            // iteration is Newton's again.
            let h_scale = (0..big_n)
                .map(|i| h[i * big_n + i].abs())
                .fold(1e-12, f64::max);
            let mut tries = 0;
            let accepted = loop {
                let mut hd = h.clone();
                for i in 0..big_n {
                    hd[i * big_n + i] += damping;
                }
                let sub = Sub {
                    h: &hd,
                    jac_g: &jac_g,
                    grad_f: &grad_f,
                    g: &g_step,
                    lo: &lo,
                    hi: &hi,
                    lam,
                };
                let (sol, unmet) = sub.solve(&mut rho)?;
                unmet_linearisation = unmet;
                let found =
                    self.line_search(&lin, plan, lam, &sol, &sub, rho, kkt.max(), &unreachable)?;
                match found {
                    Some(step) => {
                        damping = if step.3 < 1.0 {
                            (4.0 * damping).max(1e-4 * h_scale)
                        } else if damping <= 1e-8 * h_scale {
                            0.0
                        } else {
                            0.25 * damping
                        };
                        break Some(step);
                    }
                    None => {
                        damping = (10.0 * damping).max(1e-3 * h_scale);
                        tries += 1;
                        if tries == MAX_DAMPING_TRIES {
                            break None;
                        }
                    }
                }
            };
            let Some((trial, trial_lam, t_lin, _)) = accepted else {
                hit_cap = false;
                break;
            };
            // A step that no longer moves the plan: nothing more to gain (a point of
            // least violation, or the limit of the arithmetic).
            let moved = trial
                .iter()
                .zip(plan.iter())
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let still = moved <= 1e-12 * (1.0 + plan.iter().fold(0.0f64, |m, v| m.max(v.abs())));
            *plan = trial;
            *lam = trial_lam;
            self.spare = Some(std::mem::replace(&mut lin, t_lin));
            taken = it + 1;
            if still {
                hit_cap = false;
                break;
            }
        }
        let (_, grad) = lin.adjoint(lam);
        let kkt_all = self.kkt_at(&lin, plan, lam, &grad, &[]);
        let kkt_reached = self.kkt_at(&lin, plan, lam, &grad, &unreachable);
        let mut out = outcome(
            &kkt_all,
            self.tol,
            hit_cap,
            cycle.oscillating(plan, lam),
            !unreachable.is_empty(),
        );
        // Stopped at a point of least violation: the linearised constraints could not be
        // met at any penalty, and the step has nothing left to give.
        if out != Outcome::Converged && unmet_linearisation && kkt_reached.primal > self.tol {
            out = Outcome::Infeasible;
        }
        unreachable.sort_unstable();
        Ok(Solved {
            iterations: taken,
            cost: lin.cost,
            constraints: lin.g.clone(),
            status: Status {
                outcome: out,
                kkt: kkt_all,
                iterations: taken,
                unreachable,
            },
        })
    }
}

/// Backtracking halvings per line search before the damping is raised.
const HALVINGS: usize = 12;
/// Raised dampings tried at one plan before the decision is called stalled.
const MAX_DAMPING_TRIES: usize = 6;

/// One iteration's QP data.
struct Sub<'a> {
    h: &'a [f64],
    jac_g: &'a [f64],
    grad_f: &'a [f64],
    g: &'a [f64],
    lo: &'a [f64],
    hi: &'a [f64],
    /// The current multipliers: their active set is the QP's first guess.
    lam: &'a [f64],
}

impl Sub<'_> {
    /// The QP's step at penalty `rho`, raised (×10, to [`MAX_PENALTY`]) while the
    /// linearised constraints stay unmet; and whether they still are.
    fn solve(&self, rho: &mut f64) -> Result<(qp::QpSolution, bool)> {
        loop {
            let sol = qp::solve(
                &Qp {
                    h: self.h,
                    q: self.grad_f,
                    jac: self.jac_g,
                    g: self.g,
                    lo: self.lo,
                    hi: self.hi,
                    penalty: *rho,
                },
                1e-11,
                Some(self.lam),
            )?;
            let unmet = sol.t.iter().any(|t| *t > 1e-9);
            if unmet && *rho < MAX_PENALTY {
                *rho *= 10.0;
                continue;
            }
            return Ok((sol, unmet));
        }
    }
}

/// An accepted step: plan, multipliers, its rollout, and the step length taken.
type Step = (Vec<f64>, Vec<f64>, Linearization, f64);

impl Run<'_> {
    /// Backtracks along the QP's step until the merit `cost + ρ Σ max(0, g)` falls by a
    /// fraction of the decrease the QP predicts (or, for the full step, the KKT residual
    /// halves: near the solution the Maratos effect can raise the merit a little).
    #[allow(clippy::too_many_arguments)]
    fn line_search(
        &mut self,
        lin: &Linearization,
        plan: &[f64],
        lam: &[f64],
        sol: &qp::QpSolution,
        sub: &Sub,
        rho: f64,
        kkt: f64,
        unreachable: &[usize],
    ) -> Result<Option<Step>> {
        let big_n = plan.len();
        let viol = |g: &[f64]| -> f64 {
            g.iter()
                .enumerate()
                .filter(|(k, _)| !unreachable.contains(k))
                .map(|(_, v)| v.max(0.0))
                .sum()
        };
        let merit = lin.cost + rho * viol(&lin.g);
        let linear_g: Vec<f64> = (0..lin.g.len())
            .map(|k| {
                let row = &sub.jac_g[k * big_n..(k + 1) * big_n];
                lin.g[k] + row.iter().zip(&sol.d).map(|(a, b)| a * b).sum::<f64>()
            })
            .collect();
        let pred = -sub
            .grad_f
            .iter()
            .zip(&sol.d)
            .map(|(a, b)| a * b)
            .sum::<f64>()
            + rho * (viol(&lin.g) - viol(&linear_g));
        let mut alpha = 1.0;
        for _ in 0..HALVINGS {
            let trial: Vec<f64> = plan
                .iter()
                .zip(&sol.d)
                .zip(self.bounds.0.iter().zip(self.bounds.1))
                .map(|((x, d), (l, u))| (x + alpha * d).clamp(*l, *u))
                .collect();
            let trial_lam: Vec<f64> = (0..lam.len())
                .map(|k| {
                    if unreachable.contains(&k) {
                        0.0
                    } else {
                        (lam[k] + alpha * (sol.y[k] - lam[k])).max(0.0)
                    }
                })
                .collect();
            let mut t_lin = match self.spare.take() {
                Some(mut l) => {
                    l.refill(self.problem, self.s0, &trial, &trial_lam, self.horizon)?;
                    l
                }
                None => self.at(&trial, &trial_lam)?,
            };
            if t_lin.finite() {
                let t_merit = t_lin.cost + rho * viol(&t_lin.g);
                let noise = 1e-13 * (1.0 + merit.abs());
                let armijo = t_merit <= merit - 1e-4 * alpha * pred.max(0.0) + noise;
                let closer = alpha == 1.0
                    && self.kkt(&t_lin, &trial, &trial_lam, unreachable).max() <= 0.5 * kkt;
                if armijo || closer {
                    return Ok(Some((trial, trial_lam, t_lin, alpha)));
                }
            }
            self.spare = Some(std::mem::replace(&mut t_lin, Linearization::empty()));
            alpha *= 0.5;
        }
        Ok(None)
    }
}

/// Makes `h` positive definite for the QP: unchanged when it is, otherwise shifted by
/// the smallest `δ I` (from 1e-8 of its scale, ×10) whose Cholesky factorisation holds.
fn convexify(h: &mut [f64], n: usize) -> Result<()> {
    let scale = (0..n).map(|i| h[i * n + i].abs()).fold(1.0, f64::max);
    let mut shift = 0.0;
    let mut work = h.to_vec();
    for _ in 0..20 {
        work.copy_from_slice(h);
        for i in 0..n {
            work[i * n + i] += shift;
        }
        if qp::cholesky(&mut work, n).is_ok() {
            for i in 0..n {
                h[i * n + i] += shift;
            }
            return Ok(());
        }
        shift = if shift == 0.0 {
            1e-8 * scale
        } else {
            shift * 10.0
        };
    }
    Err(Error::NonFinite {
        step: 0,
        quantity: "the Lagrangian's Hessian (no shift makes it positive definite)".into(),
    })
}
