//! Running the controller in the simulator: many episodes in lockstep, one batched
//! decision per hit.

use super::controller::{ACTION_DIM, PaddleProblem, Situation};
use super::sim::{self, Physics};
use super::tasks::Task;
use candle_core::{Device, Module, Tensor};
use nalgebra::{Vector2, Vector3};
use suffice::Result;
use suffice::control::{ActionSolver, Decision};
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

/// How to run a batch of episodes.
pub struct Runner<'a> {
    /// The world.
    pub physics: &'a Physics,
    /// The controller's solver.
    pub solver: &'a ActionSolver,
    /// Hits per episode.
    pub hits: usize,
    /// Gaussian exploration noise on the executed action (per component), for data collection.
    pub noise: Option<([f64; ACTION_DIM], u64)>,
    /// Record flight trajectories (for plots).
    pub trajectories: bool,
}

/// Per-row values, as candle gives them.
type Rows = Vec<Vec<f32>>;

struct Live {
    at: Vector2<f64>,
    v_in: Vector3<f64>,
    spin: Vector3<f64>,
    action: [f64; ACTION_DIM],
    time: f64,
}

impl<'a> Runner<'a> {
    /// A runner for evaluation: no exploration noise, no trajectories.
    pub fn evaluation(physics: &'a Physics, solver: &'a ActionSolver, hits: usize) -> Self {
        Runner {
            physics,
            solver,
            hits,
            noise: None,
            trajectories: false,
        }
    }

    /// Runs one episode per task through `model`, all in lockstep.
    pub fn run(&self, model: &dyn Module, tasks: &[Task]) -> Result<Vec<Episode>> {
        let dev = Device::Cpu;
        let mut rng = self.noise.map(|(_, seed)| Rng::seed_from(seed));
        let (mut live, mut episodes) = self.start(tasks);
        let mut lambda: Option<Tensor> = None;
        for hit in 0..self.hits {
            let idx: Vec<usize> = (0..tasks.len()).filter(|&i| live[i].is_some()).collect();
            if idx.is_empty() {
                break;
            }
            let (decision, actions, predicted) =
                self.decide(model, tasks, &live, &idx, lambda.as_ref(), &dev)?;
            let mut keep = Vec::new();
            for (row, &i) in idx.iter().enumerate() {
                let Some(l) = live[i].as_mut() else { continue };
                let mut a: [f64; ACTION_DIM] = std::array::from_fn(|j| actions[row][j] as f64);
                l.action = a;
                if let (Some(r), Some((sigma, _))) = (rng.as_mut(), self.noise) {
                    for j in 0..ACTION_DIM {
                        a[j] += sigma[j] * r.normal();
                    }
                }
                if self.advance(l, &mut episodes[i], &tasks[i], a, &predicted[row], hit) {
                    keep.push(row as u32);
                } else {
                    live[i] = None;
                }
            }
            // Warm-start the multipliers of the episodes still running.
            lambda = if keep.is_empty() {
                None
            } else {
                let k = keep.len();
                Some(
                    decision
                        .lambda
                        .index_select(&Tensor::from_vec(keep, k, &dev)?, 0)?,
                )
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

    /// One batched decision for the episodes `idx`: the solver's decision, its actions,
    /// and what the model expects of them (to tell model errors from plans).
    fn decide(
        &self,
        model: &dyn Module,
        tasks: &[Task],
        live: &[Option<Live>],
        idx: &[usize],
        lambda: Option<&Tensor>,
        dev: &Device,
    ) -> Result<(Decision, Rows, Rows)> {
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
        let problem = PaddleProblem::new(model, &situations, dev)?;
        let start: Vec<f32> = idx
            .iter()
            .filter_map(|&i| live[i].as_ref())
            .flat_map(|l| l.action.map(|v| v as f32))
            .collect();
        let start = Tensor::from_vec(start, (idx.len(), ACTION_DIM), dev)?;
        let decision = self.solver.solve(
            &problem,
            &start,
            lambda.filter(|l| l.dim(0).ok() == Some(idx.len())),
        )?;
        let actions = decision.action.to_vec2::<f32>()?;
        let v_in: Vec<f32> = situations
            .iter()
            .flat_map(|x| [x.v_in.x as f32, x.v_in.y as f32, x.v_in.z as f32])
            .collect();
        let input = Tensor::cat(
            &[
                Tensor::from_vec(v_in, (idx.len(), 3), dev)?,
                decision.action.clone(),
            ],
            1,
        )?;
        let predicted = model.forward(&input)?.to_vec2::<f32>()?;
        Ok((decision, actions, predicted))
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
