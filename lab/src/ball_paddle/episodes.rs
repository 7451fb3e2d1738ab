//! Running the controller in the simulator: many episodes in lockstep, one batched
//! decision per hit.

use super::controller::{ACTION_DIM, Constraints, PaddleProblem, Situation};
use super::model::PaddleModel;
use super::second_order::{self, PaddleHorizon};
use super::sim::{self, Physics};
use super::tasks::Task;
use candle_core::{Device, Module, Tensor};
use nalgebra::{Vector2, Vector3};
use suffice::Result;
use suffice::control::{ActionSolver, Policy, SqpPolicy};
use suffice::rng::Rng;

/// Height above the hit plane from which each episode drops the ball, m.
pub const DROP_HEIGHT: f64 = 1.0;

/// One impact, as the data set stores it.
#[derive(Clone, Copy, Debug)]
pub struct Sample {
    /// Ball velocity before impact.
    pub v_in: Vector3<f64>,
    /// The action: paddle velocity, roll, pitch.
    pub action: [f64; ACTION_DIM],
    /// Ball velocity after impact (the label).
    pub v_out: Vector3<f64>,
    /// Ball spin before impact, rad/s: not in the model's state (the data set leaves it
    /// out, as the paper's does), kept to measure what it explains.
    pub spin_in: Vector3<f64>,
}

/// Why an episode was lost.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Failure {
    /// The rebound rose at under `Physics::min_rebound`.
    WeakRebound,
    /// The ball came down outside the arm's reach.
    OutOfReach,
}

impl Physics {
    /// Whether a rebound at `v_out` from `at` loses the ball, and why: it rises at under
    /// `min_rebound`, or comes down outside `|x|, |y| ≤ workspace`.
    pub fn lost(&self, at: Vector2<f64>, v_out: Vector3<f64>) -> Option<Failure> {
        if v_out.z < self.min_rebound {
            return Some(Failure::WeakRebound);
        }
        match sim::landing(at, v_out) {
            None => Some(Failure::WeakRebound),
            Some((p, _, _)) if p.x.abs() > self.workspace || p.y.abs() > self.workspace => {
                Some(Failure::OutOfReach)
            }
            Some(_) => None,
        }
    }
}

impl Failure {
    /// Both causes, in table order.
    pub const ALL: [Failure; 2] = [Failure::WeakRebound, Failure::OutOfReach];

    /// A short name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Failure::WeakRebound => "weak rebound",
            Failure::OutOfReach => "out of reach",
        }
    }
}

/// What happened in one episode.
#[derive(Clone, Debug, Default)]
pub struct Episode {
    /// Whether the ball was lost.
    pub failed: bool,
    /// Why, and at which hit (0-based).
    pub failure: Option<(Failure, usize)>,
    /// Landings inside an obstacle (not a failure under our rule, counted apart).
    pub obstacle_landings: usize,
    /// Duration of each flight, s, from the drop to the first hit and then hit to hit.
    pub flights: Vec<f64>,
    /// Per hit, the model's predicted rebound for the action taken.
    pub predicted: Vec<Vector3<f64>>,
    /// Where the ball came down after each hit.
    pub landings: Vec<Vector2<f64>>,
    /// Distance of each landing from the goal.
    pub errors: Vec<f64>,
    /// Every impact.
    pub samples: Vec<Sample>,
    /// Per hit, whether its decision was solved (KKT residual within the solver's
    /// tolerance).
    pub solved: Vec<bool>,
    /// Simulated seconds of flight.
    pub seconds: f64,
    /// `(time, position)` along the flight, when asked for.
    pub trajectory: Vec<(f64, Vector3<f64>)>,
}

impl Episode {
    /// Mean landing error over the episode.
    pub fn mean_error(&self) -> f64 {
        self.errors.iter().sum::<f64>() / self.errors.len().max(1) as f64
    }

    /// The paper's mean error: the ball's horizontal distance to the goal averaged over
    /// time, from the first hit to the last landing (the ball moves in a straight line
    /// over the plane between hits).
    pub fn mean_error_over_time(&self, start: Vector2<f64>, goal: Vector2<f64>) -> f64 {
        let (mut area, mut time) = (0.0, 0.0);
        let mut from = start;
        for (p, t) in self.landings.iter().zip(self.flights.iter().skip(1)) {
            // Simpson's rule on 8 panels of |from + (p − from)·u − goal|, u in [0, 1].
            let d = |u: f64| (from + (p - from) * u - goal).norm();
            let k = 8;
            let mut acc = d(0.0) + d(1.0);
            for i in 1..k {
                acc += if i % 2 == 1 { 4.0 } else { 2.0 } * d(i as f64 / k as f64);
            }
            area += t * acc / (3.0 * k as f64);
            time += t;
            from = *p;
        }
        if time > 0.0 { area / time } else { 0.0 }
    }
}

/// Which solver makes the decisions.
#[derive(Clone, Copy, Debug)]
pub enum Controller<'a> {
    /// Algorithm 2, the paper's: primal–dual over the action, batched over the episodes.
    Algorithm2(&'a ActionSolver),
    /// Algorithm 2 on Eq. 14 as the paper writes it ([`Constraints::Paper`]); the solver
    /// should be [`super::controller::paper_config`]'s.
    Paper(&'a ActionSolver),
    /// SQP to a KKT residual of 1e-6 ([`second_order::sqp_policy`]), one decision at a
    /// time, each episode warm-started from its last decision.
    Sqp,
}

impl Controller<'_> {
    /// A name for tables.
    pub fn name(&self) -> &'static str {
        match self {
            Controller::Algorithm2(_) => "Algorithm 2 (primal–dual)",
            Controller::Paper(_) => "Algorithm 2 on Eq. 14 as written (gradient steps)",
            Controller::Sqp => "SQP (second order, KKT 1e-6)",
        }
    }
}

/// How to run a batch of episodes.
pub struct Runner<'a> {
    /// The world.
    pub physics: &'a Physics,
    /// The controller's solver.
    pub controller: Controller<'a>,
    /// Hits per episode.
    pub hits: usize,
    /// Gaussian exploration noise on the executed action (per component), for data collection.
    pub noise: Option<([f64; ACTION_DIM], u64)>,
    /// Record flight trajectories (for plots).
    pub trajectories: bool,
}

/// Per-row values, as candle gives them.
type Rows = Vec<Vec<f32>>;

/// One batched decision: per row the action, what the model predicts of it and whether
/// it was solved; Algorithm 2's multipliers for the next warm start.
struct Decided {
    actions: Vec<[f64; ACTION_DIM]>,
    predicted: Rows,
    solved: Vec<bool>,
    lambda: Option<Tensor>,
}

struct Live {
    at: Vector2<f64>,
    v_in: Vector3<f64>,
    spin: Vector3<f64>,
    action: [f64; ACTION_DIM],
    time: f64,
}

impl<'a> Runner<'a> {
    /// A runner for evaluation: no exploration noise, no trajectories.
    pub fn evaluation(physics: &'a Physics, controller: Controller<'a>, hits: usize) -> Self {
        Runner {
            physics,
            controller,
            hits,
            noise: None,
            trajectories: false,
        }
    }

    /// Runs one episode per task through `model`, all in lockstep.
    pub fn run(&self, model: &PaddleModel, tasks: &[Task]) -> Result<Vec<Episode>> {
        let dev = Device::Cpu;
        let mut rng = self.noise.map(|(_, seed)| Rng::seed_from(seed));
        let (mut live, mut episodes) = self.start(tasks);
        let mut policies = match self.controller {
            Controller::Sqp => tasks
                .iter()
                .map(|_| second_order::sqp_policy())
                .collect::<Result<Vec<SqpPolicy>>>()?,
            Controller::Algorithm2(_) | Controller::Paper(_) => Vec::new(),
        };
        let mut lambda: Option<Tensor> = None;
        for hit in 0..self.hits {
            let idx: Vec<usize> = (0..tasks.len()).filter(|&i| live[i].is_some()).collect();
            if idx.is_empty() {
                break;
            }
            let decided = match self.controller {
                Controller::Algorithm2(solver) => {
                    let with = (solver, Constraints::Ours);
                    self.decide(with, model, tasks, &live, &idx, lambda.as_ref(), &dev)?
                }
                Controller::Paper(solver) => {
                    let with = (solver, Constraints::Paper);
                    self.decide(with, model, tasks, &live, &idx, lambda.as_ref(), &dev)?
                }
                Controller::Sqp => {
                    self.decide_sqp(model, tasks, &live, &idx, &mut policies, hit == 0)?
                }
            };
            let mut keep = Vec::new();
            for (row, &i) in idx.iter().enumerate() {
                let Some(l) = live[i].as_mut() else { continue };
                let mut a = decided.actions[row];
                l.action = a;
                episodes[i].solved.push(decided.solved[row]);
                if let (Some(r), Some((sigma, _))) = (rng.as_mut(), self.noise) {
                    for j in 0..ACTION_DIM {
                        a[j] += sigma[j] * r.normal();
                    }
                }
                let q = &decided.predicted[row];
                if self.advance(l, &mut episodes[i], &tasks[i], a, q, hit) {
                    keep.push(row as u32);
                } else {
                    live[i] = None;
                }
            }
            // Warm-start the multipliers of the episodes still running.
            lambda = match (decided.lambda, keep.len()) {
                (Some(l), k) if k > 0 => {
                    Some(l.index_select(&Tensor::from_vec(keep, k, &dev)?, 0)?)
                }
                _ => None,
            };
        }
        Ok(episodes)
    }

    /// Every ball dropped from [`DROP_HEIGHT`] onto the paddle at the origin.
    fn start(&self, tasks: &[Task]) -> (Vec<Option<Live>>, Vec<Episode>) {
        let drop_speed = (2.0 * sim::G * DROP_HEIGHT).sqrt();
        let live: Vec<Option<Live>> = tasks
            .iter()
            .map(|_| {
                Some(Live {
                    at: Vector2::zeros(),
                    v_in: Vector3::new(0.0, 0.0, -drop_speed),
                    spin: Vector3::zeros(),
                    action: [0.0, 0.0, 0.5, 0.0, 0.0],
                    time: 0.0,
                })
            })
            .collect();
        let mut episodes: Vec<Episode> = tasks
            .iter()
            .map(|_| Episode {
                flights: vec![drop_speed / sim::G],
                ..Episode::default()
            })
            .collect();
        if self.trajectories {
            for e in episodes.iter_mut() {
                let top = Vector3::new(0.0, 0.0, DROP_HEIGHT);
                for k in 0..=20 {
                    let t = drop_speed / sim::G * k as f64 / 20.0;
                    e.trajectory.push((
                        t - drop_speed / sim::G,
                        sim::position(top, Vector3::zeros(), t),
                    ));
                }
            }
        }
        (live, episodes)
    }

    /// One batched decision by Algorithm 2 for the episodes `idx`.
    #[allow(clippy::too_many_arguments)]
    fn decide(
        &self,
        (solver, constraints): (&ActionSolver, Constraints),
        model: &PaddleModel,
        tasks: &[Task],
        live: &[Option<Live>],
        idx: &[usize],
        lambda: Option<&Tensor>,
        dev: &Device,
    ) -> Result<Decided> {
        let situations: Vec<Situation> = idx
            .iter()
            .filter_map(|&i| {
                live[i].as_ref().map(|l| Situation {
                    v_in: l.v_in,
                    at: l.at,
                    task: &tasks[i],
                })
            })
            .collect();
        let problem = PaddleProblem::new(model, &situations, dev)?.with(constraints);
        let start: Vec<f32> = idx
            .iter()
            .filter_map(|&i| live[i].as_ref())
            .flat_map(|l| l.action.map(|v| v as f32))
            .collect();
        let start = Tensor::from_vec(start, (idx.len(), ACTION_DIM), dev)?;
        let decision = solver.solve(
            &problem,
            &start,
            lambda.filter(|l| l.dim(0).ok() == Some(idx.len())),
        )?;
        let actions: Vec<[f64; ACTION_DIM]> = decision
            .action
            .to_vec2::<f32>()?
            .iter()
            .map(|a| std::array::from_fn(|j| a[j] as f64))
            .collect();
        Ok(Decided {
            predicted: predictions(model, &situations, &actions)?,
            actions,
            solved: decision.status.iter().map(|s| s.converged()).collect(),
            lambda: Some(decision.lambda),
        })
    }

    /// The same decisions by SQP, one per episode, each from its episode's warm start.
    fn decide_sqp(
        &self,
        model: &PaddleModel,
        tasks: &[Task],
        live: &[Option<Live>],
        idx: &[usize],
        policies: &mut [SqpPolicy],
        first: bool,
    ) -> Result<Decided> {
        let (mut actions, mut solved, mut situations) = (vec![], vec![], vec![]);
        for &i in idx {
            let Some(l) = live[i].as_ref() else { continue };
            let mut problem = PaddleHorizon::new(model.jet(), &tasks[i]);
            let s = second_order::state(l.v_in.into(), l.at.into());
            // The first decision of an episode starts where Algorithm 2's does.
            let guess = first.then_some(&l.action[..]);
            let d = policies[i].decide(&mut problem, &s, guess)?;
            actions.push(std::array::from_fn(|j| d.action[j]));
            solved.push(d.status.converged());
            situations.push(Situation {
                v_in: l.v_in,
                at: l.at,
                task: &tasks[i],
            });
        }
        Ok(Decided {
            predicted: predictions(model, &situations, &actions)?,
            actions,
            solved,
            lambda: None,
        })
    }

    /// Executes action `a` in episode `ep` (the model predicted `q`): the impact, the
    /// flight and where it lands. Whether the episode goes on.
    fn advance(
        &self,
        l: &mut Live,
        ep: &mut Episode,
        task: &Task,
        a: [f64; ACTION_DIM],
        q: &[f32],
        hit: usize,
    ) -> bool {
        let v_p = Vector3::new(a[0], a[1], a[2]);
        let out = self.physics.impact(l.v_in, l.spin, v_p, a[3], a[4]);
        ep.predicted
            .push(Vector3::new(q[0] as f64, q[1] as f64, q[2] as f64));
        ep.samples.push(Sample {
            v_in: l.v_in,
            action: a,
            v_out: out.velocity,
            spin_in: l.spin,
        });
        let lost = self.physics.lost(l.at, out.velocity);
        let landed = sim::landing(l.at, out.velocity);
        let (Some((p, t, v_next)), false) = (landed, lost == Some(Failure::WeakRebound)) else {
            ep.failed = true;
            ep.failure = Some((Failure::WeakRebound, hit));
            return false;
        };
        if self.trajectories {
            let from = Vector3::new(l.at.x, l.at.y, 0.0);
            for k in 1..=30 {
                let s = t * k as f64 / 30.0;
                ep.trajectory
                    .push((l.time + s, sim::position(from, out.velocity, s)));
            }
        }
        ep.seconds += t;
        ep.flights.push(t);
        ep.landings.push(p);
        ep.errors.push((p - task.goal).norm());
        ep.obstacle_landings += task.blocked(p) as usize;
        if lost == Some(Failure::OutOfReach) {
            ep.failed = true;
            ep.failure = Some((Failure::OutOfReach, hit));
            return false;
        }
        l.at = p;
        l.v_in = v_next;
        l.spin = out.spin;
        l.time += t;
        true
    }
}

/// What `model` predicts of each row's action (the exact model, whichever solver chose).
fn predictions(
    model: &PaddleModel,
    situations: &[Situation],
    actions: &[[f64; ACTION_DIM]],
) -> Result<Rows> {
    let dev = Device::Cpu;
    let input: Vec<f32> = situations
        .iter()
        .zip(actions)
        .flat_map(|(s, a)| {
            s.v_in
                .iter()
                .chain(a.iter())
                .map(|v| *v as f32)
                .collect::<Vec<_>>()
        })
        .collect();
    let n = actions.len();
    Ok(model
        .forward(&Tensor::from_vec(input, (n, 3 + ACTION_DIM), &dev)?)?
        .to_vec2::<f32>()?)
}
