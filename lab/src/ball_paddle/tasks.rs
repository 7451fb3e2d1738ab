//! Randomised tasks: where to bounce the ball, how hard, and what to avoid.

use nalgebra::Vector2;
use suffice::rng::Rng;

/// Obstacle slots per task (unused slots are far away with radius 0).
pub const MAX_OBSTACLES: usize = 2;

/// One task of the controller.
#[derive(Clone, Debug, PartialEq)]
pub struct Task {
    /// Target point on the hit plane, m.
    pub goal: Vector2<f64>,
    /// Lower bound on the ball's speed relative to the paddle at impact, m/s.
    pub v_min: f64,
    /// Upper bound on it, m/s.
    pub v_max: f64,
    /// Circles `(centre, radius)` where the ball must not come down.
    pub obstacles: Vec<(Vector2<f64>, f64)>,
}

impl Task {
    /// The paper's distribution: goal `U([−1, 1]²)`, `v_min ~ U[3, 4)`, `v_max = v_min + U[1, 2)`;
    /// and up to two circular obstacles (radius 0.1–0.25 m) that leave the goal and the
    /// starting point free.
    pub fn random(rng: &mut Rng) -> Self {
        let goal = Vector2::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
        let v_min = rng.uniform(3.0, 4.0);
        let v_max = v_min + rng.uniform(1.0, 2.0);
        let mut obstacles = Vec::new();
        let count = rng.below(MAX_OBSTACLES + 1);
        while obstacles.len() < count {
            let c = Vector2::new(rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2));
            let r = rng.uniform(0.1, 0.25);
            if (c - goal).norm() > r + 0.25 && c.norm() > r + 0.15 {
                obstacles.push((c, r));
            }
        }
        Task {
            goal,
            v_min,
            v_max,
            obstacles,
        }
    }

    /// `n` tasks from `seed`: the same list for every model.
    pub fn list(n: usize, seed: u64) -> Vec<Task> {
        let mut rng = Rng::seed_from(seed);
        (0..n).map(|_| Task::random(&mut rng)).collect()
    }

    /// Obstacle slot `k`: the obstacle, or a point far away with radius 0 when unused.
    pub fn obstacle_slot(&self, k: usize) -> (Vector2<f64>, f64) {
        self.obstacles
            .get(k)
            .copied()
            .unwrap_or((Vector2::new(50.0, 50.0), 0.0))
    }

    /// Whether a point lies inside one of the obstacles.
    pub fn blocked(&self, p: Vector2<f64>) -> bool {
        self.obstacles.iter().any(|(c, r)| (p - c).norm() < *r)
    }
}
