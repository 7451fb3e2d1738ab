//! Running the controller in the simulator: many episodes in lockstep, one batched
//! decision per hit.

use crate::controller::{ACTION_DIM, PaddleProblem, Situation};
use crate::sim::{self, Physics};
use crate::tasks::Task;
use candle_core::{Device, Module, Tensor};
use nalgebra::{Vector2, Vector3};
use suffice::Result;
use suffice::control::ActionSolver;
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
}

/// What happened in one episode.
#[derive(Clone, Debug, Default)]
pub struct Episode {
    /// Whether the ball was lost.
    pub failed: bool,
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

struct Live {
    at: Vector2<f64>,
    v_in: Vector3<f64>,
    spin: Vector3<f64>,
    action: [f64; ACTION_DIM],
    time: f64,
}

impl Runner<'_> {
    /// Runs one episode per task through `model`, all in lockstep.
    pub fn run(&self, model: &dyn Module, tasks: &[Task]) -> Result<Vec<Episode>> {
        let dev = Device::Cpu;
        let mut rng = self.noise.map(|(_, seed)| Rng::seed_from(seed));
        let drop_speed = (2.0 * sim::G * DROP_HEIGHT).sqrt();
        let mut live: Vec<Option<Live>> = tasks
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
        let mut episodes: Vec<Episode> = tasks.iter().map(|_| Episode::default()).collect();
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
        let mut lambda: Option<Tensor> = None;
        for _ in 0..self.hits {
            let idx: Vec<usize> = (0..tasks.len()).filter(|&i| live[i].is_some()).collect();
            if idx.is_empty() {
                break;
            }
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
            let problem = PaddleProblem::new(model, &situations, &dev)?;
            let start: Vec<f32> = idx
                .iter()
                .filter_map(|&i| live[i].as_ref())
                .flat_map(|l| l.action.map(|v| v as f32))
                .collect();
            let start = Tensor::from_vec(start, (idx.len(), ACTION_DIM), &dev)?;
            let decision = self.solver.solve(
                &problem,
                &start,
                lambda.as_ref().filter(|l| l.dim(0).ok() == Some(idx.len())),
            )?;
            let actions = decision.action.to_vec2::<f32>()?;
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
                let v_p = Vector3::new(a[0], a[1], a[2]);
                let out = self.physics.impact(l.v_in, l.spin, v_p, a[3], a[4]);
                let ep = &mut episodes[i];
                ep.samples.push(Sample {
                    v_in: l.v_in,
                    action: a,
                    v_out: out.velocity,
                });
                let landed = (out.velocity.z >= self.physics.min_rebound)
                    .then(|| sim::landing(l.at, out.velocity))
                    .flatten();
                let Some((p, t, v_next)) = landed else {
                    ep.failed = true;
                    live[i] = None;
                    continue;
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
                ep.landings.push(p);
                ep.errors.push((p - tasks[i].goal).norm());
                if p.x.abs() > self.physics.workspace || p.y.abs() > self.physics.workspace {
                    ep.failed = true;
                    live[i] = None;
                    continue;
                }
                l.at = p;
                l.v_in = v_next;
                l.spin = out.spin;
                l.time += t;
                keep.push(row as u32);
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
}
