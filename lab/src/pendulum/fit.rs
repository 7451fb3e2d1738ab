//! A network of the pendulum's dynamics fitted quickly, for benchmarks and tests of the
//! controllers (the example's models are trained on the controller's own data instead).

use super::system::{Pendulum, U_MAX};
use crate::train::Recipe;
use suffice::model::HostMlp;
use suffice::prelude::*;

/// `(θ, ω), u → (Δθ, Δω)` of the real pendulum from `rows` uniform draws over
/// `|θ| ≤ 1.2`, `|ω| ≤ 3`, `|u| ≤ U_MAX`.
pub fn transitions(rows: usize, seed: u64) -> Result<Dataset> {
    let real = Pendulum::real();
    let mut rng = Rng::seed_from(seed);
    let (mut s, mut a, mut f) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..rows {
        let x = [rng.uniform(-1.2, 1.2), rng.uniform(-3.0, 3.0)];
        let u = rng.uniform(-U_MAX, U_MAX);
        let n = real.step(x, u);
        s.push([x[0] as f32, x[1] as f32]);
        a.push([u as f32]);
        f.push([(n[0] - x[0]) as f32, (n[1] - x[1]) as f32]);
    }
    Dataset::from_rows(&s, &a, &f)
}

/// A `3 → hidden → 2` network of `activation` fitted to [`transitions`] by mean squared
/// error (Adam, batch 256, `steps` steps), on the host.
pub fn fitted(activation: Activation, hidden: &[usize], steps: u64, seed: u64) -> Result<HostMlp> {
    let data = transitions(8192, seed)?;
    let solver = PrimalDualConfig::default();
    let recipe = Recipe {
        config: MlpConfig {
            input: 3,
            hidden: hidden.to_vec(),
            output: 2,
            activation,
        },
        solver: &solver,
        batch: 256,
        steps,
        progress: None,
        log: None,
        probe: None,
    };
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .build()?;
    let fit = recipe.fit(problem, &data, seed, |net| net)?;
    HostMlp::from_mlp(fit.learning.model())
}
