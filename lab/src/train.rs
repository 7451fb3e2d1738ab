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
        let mut trainer = Trainer::new(&mut learning, &mut solver)
            .max_steps(self.steps)
            .observe(&mut history);
        if let Some(p) = progress.as_mut() {
            trainer = trainer.observe(p);
        }
        if let Some(l) = log.as_mut() {
            trainer = trainer.observe(l);
        }
        let report = trainer.run()?;
        Ok(Fit {
            learning,
            varmap,
            report,
            history,
        })
    }
}
