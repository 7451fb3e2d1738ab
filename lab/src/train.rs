//! The training recipe every example uses: the paper's network from a seed, trained on a
//! problem with the primal–dual solver for a fixed number of steps.

use candle_core::{Device, Module};
use candle_nn::VarMap;
use std::path::PathBuf;
use suffice::Result;
use suffice::prelude::*;
use suffice::solver::{CsvLog, Progress};

/// How to train: the network's shape, the solver, the batch and the step count.
#[derive(Clone, Debug)]
pub struct Recipe<'a> {
    /// The network.
    pub config: MlpConfig,
    /// The solver's settings.
    pub solver: &'a PrimalDualConfig,
    /// Mini-batch size.
    pub batch: usize,
    /// Solver steps.
    pub steps: u64,
    /// Progress on stderr: about this many lines over the run, each with the label.
    pub progress: Option<(u64, String)>,
    /// A CSV log of every step, written to this file.
    pub log: Option<PathBuf>,
    /// Every this many steps, the penalty's share of the gradient on the first rows of
    /// the data ([`penalty_share`]): `(every, rows)`. The steps are the same with or
    /// without it (training runs in segments; tested).
    pub probe: Option<(u64, usize)>,
}

/// A trained model with everything its training left.
pub struct Fit<M> {
    /// The learning problem, holding the trained model and its data.
    pub learning: ModelLearning<M>,
    /// The weights.
    pub varmap: VarMap,
    /// The solver's report.
    pub report: Report,
    /// Every step's record.
    pub history: History,
    /// `(step, penalty share)` at every probe (empty without [`Recipe::probe`]).
    pub shares: Vec<(u64, f64)>,
}

/// The penalty's share of the gradient of the Lagrangian in `vars` at multipliers
/// `lambda`: `‖∇ Σ λ_i E[h_i]‖ / (‖∇ E[l]‖ + ‖∇ Σ λ_i E[h_i]‖)` on `batch` (0 where every
/// λ is 0 or both gradients vanish).
pub fn penalty_share(
    problem: &ConstrainedProblem,
    model: &dyn Module,
    vars: &[candle_core::Var],
    batch: &suffice::data::Batch,
    lambda: &[f64],
) -> Result<f64> {
    if lambda.iter().all(|l| *l == 0.0) {
        return Ok(0.0);
    }
    let e = problem.evaluate(&model.forward(batch.input())?, batch)?;
    let values: Vec<candle_core::Tensor> = match &e.stacked {
        Some(t) => (0..lambda.len())
            .map(|i| t.get(i))
            .collect::<std::result::Result<_, _>>()?,
        None => e.constraints.clone(),
    };
    let mut penalty = e.objective.zeros_like()?;
    for (v, l) in values.iter().zip(lambda) {
        penalty = (penalty + v.affine(*l, 0.0)?)?;
    }
    let norm = |t: &candle_core::Tensor| -> Result<f64> {
        let g = t.backward()?;
        let mut sq = 0.0;
        for v in vars {
            if let Some(d) = g.get(v.as_tensor()) {
                sq += d
                    .sqr()?
                    .sum_all()?
                    .to_dtype(candle_core::DType::F64)?
                    .to_scalar::<f64>()?;
            }
        }
        Ok(sq.sqrt())
    };
    let (obj, pen) = (norm(&e.objective)?, norm(&penalty)?);
    Ok(if obj + pen > 0.0 {
        pen / (obj + pen)
    } else {
        0.0
    })
}

impl Recipe<'_> {
    /// Trains `wrap(network)` on `problem` over `data` from training seed `seed` (the
    /// network's initial weights and the batch order), on the CPU.
    pub fn fit<M: Module>(
        &self,
        problem: ConstrainedProblem,
        data: &Dataset,
        seed: u64,
        wrap: impl FnOnce(Mlp) -> M,
    ) -> Result<Fit<M>> {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let net = Mlp::seeded(&self.config, &varmap, "net", seed, &dev)?;
        let mut solver = self.solver.build()?;
        let mut learning = ModelLearning::new(
            problem,
            wrap(net),
            varmap.all_vars(),
            data.clone(),
            self.batch,
            seed,
            &dev,
        )?;
        let mut history = History::default();
        let mut progress = self
            .progress
            .as_ref()
            .map(|(lines, label)| Progress::every(self.steps.div_ceil(*lines).max(1), label));
        let mut log = self.log.as_ref().map(CsvLog::new);
        let problem = learning.problem().clone();
        let vars = varmap.all_vars();
        let probe = match self.probe {
            Some((every, rows)) => Some((
                every.max(1),
                data.chunks(rows.min(data.len()).max(1), &dev)
                    .next()
                    .ok_or_else(|| Error::invalid("data", "no rows to probe"))??,
            )),
            None => None,
        };
        let mut shares = Vec::new();
        let report = loop {
            // Up to the next probe, or the end: the steps are the same either way.
            let before = solver.steps();
            let until = probe.as_ref().map_or(self.steps, |(every, _)| {
                ((before / every + 1) * every).min(self.steps)
            });
            // The steps before this segment: its report judges the whole run so far.
            let earlier = history.records.clone();
            let mut trainer = Trainer::new(&mut learning, &mut solver)
                .max_steps(until)
                .earlier(earlier)
                .observe(&mut history);
            if let Some(p) = progress.as_mut() {
                trainer = trainer.observe(p);
            }
            if let Some(l) = log.as_mut() {
                trainer = trainer.observe(l);
            }
            let report = trainer.run()?;
            if let Some((_, batch)) = &probe {
                let lambda = solver.lambda().to_vec();
                let share = penalty_share(&problem, learning.model(), &vars, batch, &lambda)?;
                shares.push((solver.steps(), share));
            }
            if solver.steps() >= self.steps || solver.steps() == before {
                break report;
            }
        };
        Ok(Fit {
            learning,
            varmap,
            report,
            history,
            shares,
        })
    }
}

/// The benches' data: `rows` rows of `(state, action, target)` widths `widths`, every
/// entry uniform in `[−1, 1)` from `seed` (the step's cost, not what it learns).
pub fn uniform_data(rows: usize, widths: [usize; 3], seed: u64) -> Result<Dataset> {
    let mut rng = Rng::seed_from(seed);
    let mut draw = |w: usize| -> Vec<Vec<f32>> {
        (0..rows)
            .map(|_| (0..w).map(|_| rng.uniform(-1.0, 1.0) as f32).collect())
            .collect()
    };
    let (s, a, f) = (draw(widths[0]), draw(widths[1]), draw(widths[2]));
    Dataset::from_rows(&s, &a, &f)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Training in segments (to probe the penalty's share) takes the same steps as one
    /// run: the same weights and multipliers to the bit.
    #[test]
    fn probed_training_takes_the_same_steps() {
        let mut rng = suffice::rng::Rng::seed_from(3);
        let (mut s, mut a, mut f) = (vec![], vec![], vec![]);
        for _ in 0..300 {
            let (x, u) = (rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32);
            s.push([x]);
            a.push([u]);
            f.push([x * u + 0.05 * x]);
        }
        let data = Dataset::from_rows(&s, &a, &f).unwrap();
        let k = norm_at_least(Block::Target, 0.05).unwrap();
        let problem = ConstrainedProblem::builder()
            .objective(NormalizedError::new(), k)
            .constraint("small", ErrorNorm, k.not(), 0.001)
            .build()
            .unwrap();
        let solver = PrimalDualConfig::default();
        let fit = |probe| {
            let recipe = Recipe {
                config: MlpConfig {
                    input: 2,
                    hidden: vec![16],
                    output: 1,
                    activation: Activation::Prelu,
                },
                solver: &solver,
                batch: 32,
                steps: 45,
                progress: None,
                log: None,
                probe,
            };
            recipe.fit(problem.clone(), &data, 7, |net| net).unwrap()
        };
        let (once, probed) = (fit(None), fit(Some((10, 64))));
        let weights = |f: &Fit<Mlp>| -> Vec<Vec<f32>> {
            suffice::model::vars_by_name(&f.varmap)
                .unwrap()
                .iter()
                .map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1().unwrap())
                .collect()
        };
        assert_eq!(weights(&once), weights(&probed));
        assert_eq!(once.history.records, probed.history.records);
        // The report covers the whole run, not the last segment.
        let judged = |f: &Fit<Mlp>| {
            (
                f.report.steps,
                f.report.constraints.clone(),
                f.report.infeasible.clone(),
            )
        };
        assert_eq!(judged(&once), judged(&probed));
        assert!(once.shares.is_empty());
        // Probes at steps 10, 20, 30, 40 and the end, each a share in [0, 1].
        let steps: Vec<u64> = probed.shares.iter().map(|x| x.0).collect();
        assert_eq!(steps, [10, 20, 30, 40, 45]);
        assert!(probed.shares.iter().all(|x| (0.0..=1.0).contains(&x.1)));
        // ε = 0.001 binds: λ > 0 at some probe, and then the penalty has a share.
        assert!(probed.shares.iter().any(|x| x.1 > 0.0));
    }
}
