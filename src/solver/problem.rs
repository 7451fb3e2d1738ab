//! What the primal–dual solver needs of a problem, and its implementation for learning a
//! candle model on a data set.

use crate::collective::{Collective, Shard, SingleProcess, shard};
use crate::data::{Batch, Dataset, Order, Rows, Sampler, Source, chunks};
use crate::error::{Error, Result};
use crate::problem::{ConstrainedProblem, Evaluation, Totals};
use candle_core::{Device, Var};
use candle_nn::Module;
use std::sync::Arc;

/// A constrained problem the solver can take stochastic steps on.
///
/// Implement it to run the solver on anything whose objective and constraints are
/// differentiable functions of candle `Var`s; [`ModelLearning`] is the implementation for
/// training a model on data.
pub trait StochasticProblem {
    /// Names of the constraints, in order.
    fn constraint_names(&self) -> Vec<String>;

    /// Their tolerances `ε_i`.
    fn tolerances(&self) -> Vec<f64>;

    /// Their senses: `≤ ε` (the default, for every constraint) or `= ε`.
    fn senses(&self) -> Vec<crate::problem::Sense> {
        vec![crate::problem::Sense::AtMost; self.tolerances().len()]
    }

    /// Each constraint's own tolerance of "met", where it has one (else the run's).
    fn feasibilities(&self) -> Vec<Option<crate::problem::Feasibility>> {
        Vec::new()
    }

    /// Per constraint, whether no sample of the data lies in its region (then nothing is
    /// measured, and the report does not call it met). By default none is empty.
    fn empty_regions(&self) -> Result<Vec<bool>> {
        Ok(Vec::new())
    }

    /// The primal variables `θ`.
    fn params(&self) -> Vec<Var>;

    /// The model scored on rows it does not train on, where the problem has them
    /// ([`super::Trainer::validate`] calls it). By default none.
    fn validate(&self, _rule: &crate::problem::MetRule) -> Result<Option<crate::problem::Scores>> {
        Ok(None)
    }

    /// The tolerances the report and convergence judge: the user's `ε_i`. By default
    /// [`tolerances`](Self::tolerances); a problem trained against `ε_i` minus a margin
    /// returns `ε_i` here and the tightened targets there.
    fn reported_tolerances(&self) -> Vec<f64> {
        self.tolerances()
    }

    /// Trains constraint `i` against `ε_i − margins[i]` from the next step on (the dual
    /// step sees the tightened targets; the report still judges `ε_i`). By default an
    /// error: the problem has no margins.
    fn set_margins(&mut self, margins: &[f64]) -> Result<()> {
        let _ = margins;
        Err(Error::invalid(
            "margin",
            "this problem does not train against margins (ModelLearning does)",
        ))
    }

    /// The names of [`params`](Self::params), in the same order, where they have names
    /// (parameter groups select by them). By default none.
    fn param_names(&self) -> Vec<String> {
        Vec::new()
    }

    /// Draws the data for the next step (a new mini-batch).
    fn draw(&mut self) -> Result<()>;

    /// The objective and each `E[h_i · I_Ki]` at the current `θ` on the current draw.
    fn evaluate(&self) -> Result<Evaluation>;

    /// The same quantities on all the data, as numbers: `(objective, constraint values)`.
    /// By default, the current draw: the stacked estimates where the evaluation has them,
    /// and a rate constraint's exact value where it has one (what the report judges).
    fn evaluate_full(&self) -> Result<(f64, Vec<f64>)> {
        let e = self.evaluate()?;
        let mut values = match &e.stacked {
            Some(all) => crate::transfer::to_host(&all.flatten_all()?)?,
            None => e
                .constraints
                .iter()
                .map(crate::transfer::scalar)
                .collect::<Result<_>>()?,
        };
        for (v, exact) in values.iter_mut().zip(&e.exact) {
            if let Some(x) = exact {
                *v = *x;
            }
        }
        Ok((crate::transfer::scalar(&e.objective)?, values))
    }

    /// Rows (samples) in the current draw, if that means anything: the report's
    /// samples per second counts them.
    fn batch_len(&self) -> Option<usize> {
        None
    }

    /// Steps in one pass over the data, if that means anything.
    fn steps_per_epoch(&self) -> Option<usize> {
        None
    }

    /// The pointwise constraints: `(name, ε, number of samples)`, the last sizing the
    /// multiplier store (one per sample index).
    fn pointwise(&self) -> Vec<(String, f64, usize)> {
        Vec::new()
    }

    /// Each pointwise constraint over all the data.
    fn pointwise_full(&self) -> Result<Vec<crate::problem::PointwiseSummary>> {
        Ok(Vec::new())
    }

    /// The batch sampler, if the problem draws from one (it is part of a checkpoint).
    fn sampler(&self) -> Option<&Sampler> {
        None
    }

    /// Restores the sampler from a checkpoint.
    fn restore_sampler(&mut self, _sampler: Sampler) -> Result<()> {
        Ok(())
    }

    /// The ranks whose gradients a step sums ([`crate::collective`]); by default one
    /// process. [`evaluate`](Self::evaluate) must then give the global batch's estimates.
    fn collective(&self) -> &dyn Collective {
        &crate::collective::SINGLE
    }
}

/// Learning a candle model `φ_θ` on a data set under a [`ConstrainedProblem`].
///
/// The model maps the batch input (state and action side by side) to a prediction of the
/// target; `params` are the variables to train (usually `VarMap::all_vars()`).
pub struct ModelLearning<M, D = Dataset> {
    problem: ConstrainedProblem,
    model: M,
    params: Vec<Var>,
    data: D,
    sampler: Sampler,
    device: Device,
    batch: Option<Batch>,
    names: Vec<String>,
    validation: Option<Source>,
    collective: Arc<dyn Collective>,
    /// The global batch of the last draw (this rank's `batch` is a share of it).
    global: Vec<usize>,
    /// Per constraint, how far below `ε` it is trained (`[]`: none).
    margins: Vec<f64>,
}

/// Rows per chunk when evaluating on a whole data set.
const EVAL_CHUNK: usize = 8192;

/// [`ModelLearning`]'s settings by name: `ModelLearning::builder(problem, model, params,
/// data).batch_size(256).seed(7).build()?`.
pub struct ModelLearningBuilder<M, D = Dataset> {
    problem: ConstrainedProblem,
    model: M,
    params: Vec<Var>,
    data: D,
    order: Option<Order>,
    batch_size: usize,
    seed: u64,
    device: Device,
    names: Vec<String>,
    validation: Option<Source>,
    collective: Arc<dyn Collective>,
}

impl<M: Module, D: Rows> ModelLearningBuilder<M, D> {
    /// Trains data-parallel over a group of ranks (default one process): each rank
    /// evaluates its share of every batch (`batch_size` is the global batch), the
    /// estimates and gradients are summed over ranks, and every rank takes the same step.
    pub fn collective(mut self, collective: Arc<dyn Collective>) -> Self {
        self.collective = collective;
        self
    }

    /// The parameters' names, in the order of `params` (parameter groups select by
    /// them; [`ModelLearning::from_varmap`] sets them).
    pub fn names(mut self, names: Vec<String>) -> Self {
        self.names = names;
        self
    }

    /// Rows to score the model on during the run ([`super::Trainer::validate`]), never
    /// trained on: a [`Dataset`], or a [`crate::data::RowFile`] read in place.
    pub fn validation(mut self, data: impl Into<Source>) -> Self {
        self.validation = Some(data.into());
        self
    }

    /// How the sampler orders an epoch (default: what the data prefers, a stored
    /// permutation in memory, a computed one for a [`crate::data::RowFile`]).
    pub fn order(mut self, order: Order) -> Self {
        self.order = Some(order);
        self
    }

    /// Rows per mini-batch (default 64).
    pub fn batch_size(mut self, rows: usize) -> Self {
        self.batch_size = rows;
        self
    }

    /// The sampler's seed (default 0).
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }

    /// Where batches go (default the CPU).
    pub fn device(mut self, device: &Device) -> Self {
        self.device = device.clone();
        self
    }

    /// Checks the settings and sets up training.
    pub fn build(self) -> Result<ModelLearning<M, D>> {
        if !self.names.is_empty() && self.names.len() != self.params.len() {
            return Err(Error::invalid(
                "names",
                format!(
                    "{} names for {} parameters",
                    self.names.len(),
                    self.params.len()
                ),
            ));
        }
        if self.validation.as_ref().is_some_and(Rows::is_empty) {
            return Err(Error::invalid(
                "validation",
                "the validation set has no rows",
            ));
        }
        if self.batch_size < self.collective.size() {
            return Err(Error::invalid(
                "batch_size",
                format!(
                    "{} rows cannot be shared by {} ranks: at least one row each",
                    self.batch_size,
                    self.collective.size()
                ),
            ));
        }
        let order = self.order.unwrap_or_else(|| self.data.preferred_order());
        let sampler = Sampler::with_order(self.data.len(), self.batch_size, self.seed, order)?;
        let mut learning = ModelLearning::with_sampler(
            self.problem,
            self.model,
            self.params,
            self.data,
            sampler,
            &self.device,
        )?;
        learning.names = self.names;
        learning.validation = self.validation;
        learning.collective = self.collective;
        Ok(learning)
    }
}

impl<M: Module, D: Rows> ModelLearning<M, D> {
    /// Training `model` (its variables `params`) on `data` under `problem`, the other
    /// settings by name.
    pub fn builder(
        problem: ConstrainedProblem,
        model: M,
        params: Vec<Var>,
        data: D,
    ) -> ModelLearningBuilder<M, D> {
        ModelLearningBuilder {
            problem,
            model,
            params,
            data,
            order: None,
            batch_size: 64,
            seed: 0,
            device: Device::Cpu,
            names: Vec::new(),
            validation: None,
            collective: Arc::new(SingleProcess),
        }
    }

    /// [`ModelLearning::builder`] over every trained variable of `varmap` (all but a
    /// standardised model's statistics), in the order of their names and named (so
    /// parameter groups can select them).
    pub fn from_varmap(
        problem: ConstrainedProblem,
        model: M,
        varmap: &candle_nn::VarMap,
        data: D,
    ) -> Result<ModelLearningBuilder<M, D>> {
        let (names, params) = crate::model::trainable_by_name(varmap)?.into_iter().unzip();
        Ok(Self::builder(problem, model, params, data).names(names))
    }

    /// Sets up training; batches of `batch_size` are drawn with `seed`
    /// ([`ModelLearning::builder`] names them).
    pub fn new(
        problem: ConstrainedProblem,
        model: M,
        params: Vec<Var>,
        data: D,
        batch_size: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        let sampler = Sampler::with_order(data.len(), batch_size, seed, data.preferred_order())?;
        Self::with_sampler(problem, model, params, data, sampler, device)
    }

    fn with_sampler(
        problem: ConstrainedProblem,
        model: M,
        params: Vec<Var>,
        data: D,
        sampler: Sampler,
        device: &Device,
    ) -> Result<Self> {
        if params.is_empty() {
            return Err(Error::invalid("params", "there are no variables to train"));
        }
        Ok(ModelLearning {
            problem,
            model,
            params,
            data,
            sampler,
            device: device.clone(),
            batch: None,
            names: Vec::new(),
            validation: None,
            collective: Arc::new(SingleProcess),
            global: Vec::new(),
            margins: Vec::new(),
        })
    }

    /// The model.
    pub fn model(&self) -> &M {
        &self.model
    }

    /// The problem.
    pub fn problem(&self) -> &ConstrainedProblem {
        &self.problem
    }

    /// The training data.
    pub fn data(&self) -> &D {
        &self.data
    }

    /// The model and the problem, giving up the rest.
    pub fn into_model(self) -> M {
        self.model
    }

    /// The training data, giving up the rest.
    pub fn into_data(self) -> D {
        self.data
    }

    /// The current model scored on any data set: every term by name, its value, bound,
    /// verdict and the share of the data in its region ([`crate::evaluate`]).
    pub fn scores<R: Rows + ?Sized>(
        &self,
        data: &R,
        rule: &crate::problem::MetRule,
    ) -> Result<crate::problem::Scores> {
        crate::problem::evaluate(&self.problem, &self.model, data, &self.device, rule)
    }

    /// `(objective, constraint values)` of the current model on any data set.
    pub fn evaluate_on<R: Rows + ?Sized>(&self, data: &R) -> Result<(f64, Vec<f64>)> {
        let mut totals = Totals::default();
        for batch in chunks(data, EVAL_CHUNK, &self.device) {
            let batch = batch?;
            let pred = self.model.forward(batch.input())?;
            self.problem.accumulate(&pred, &batch, &mut totals)?;
        }
        Ok(self.problem.finish(&totals))
    }

    /// The model's predictions on a data set, row-major on the host.
    pub fn predict<R: Rows + ?Sized>(&self, data: &R) -> Result<Vec<f32>> {
        let mut out = Vec::with_capacity(data.len() * data.dim(crate::data::Block::Target));
        for batch in chunks(data, EVAL_CHUNK, &self.device) {
            let pred = self.model.forward(batch?.input())?;
            out.extend(
                pred.to_dtype(candle_core::DType::F32)?
                    .flatten_all()?
                    .to_vec1::<f32>()?,
            );
        }
        Ok(out)
    }
}

impl<M: Module, D: Rows> StochasticProblem for ModelLearning<M, D> {
    fn constraint_names(&self) -> Vec<String> {
        self.problem
            .constraints()
            .iter()
            .map(|c| c.name.clone())
            .collect()
    }

    fn tolerances(&self) -> Vec<f64> {
        let margin = |i: usize| self.margins.get(i).copied().unwrap_or(0.0);
        self.problem
            .constraints()
            .iter()
            .enumerate()
            .map(|(i, c)| c.epsilon - margin(i))
            .collect()
    }

    fn reported_tolerances(&self) -> Vec<f64> {
        self.problem
            .constraints()
            .iter()
            .map(|c| c.epsilon)
            .collect()
    }

    fn set_margins(&mut self, margins: &[f64]) -> Result<()> {
        let cs = self.problem.constraints();
        if margins.len() != cs.len() {
            return Err(Error::invalid(
                "margin",
                format!("{} margins for {} constraints", margins.len(), cs.len()),
            ));
        }
        for (c, &m) in cs.iter().zip(margins) {
            if !(m.is_finite() && m >= 0.0) {
                return Err(Error::invalid(
                    format!("{}.margin", c.name),
                    format!("a margin is finite and ≥ 0, got {m}"),
                ));
            }
            if m > 0.0 && c.sense == crate::problem::Sense::Equal {
                return Err(Error::invalid(
                    format!("{}.margin", c.name),
                    "an equality has no margin: its target is ε itself",
                ));
            }
        }
        self.margins = margins.to_vec();
        Ok(())
    }

    fn senses(&self) -> Vec<crate::problem::Sense> {
        self.problem.constraints().iter().map(|c| c.sense).collect()
    }

    fn empty_regions(&self) -> Result<Vec<bool>> {
        let mut seen = vec![false; self.problem.constraints().len()];
        for batch in chunks(&self.data, EVAL_CHUNK, &self.device) {
            let batch = batch?;
            for (s, c) in seen.iter_mut().zip(self.problem.constraints()) {
                if !*s {
                    let term = c.exact.as_ref().unwrap_or(&c.term);
                    *s = crate::problem::Term::memberships(&[(&c.name, term)], &batch)?
                        .pop()
                        .is_some_and(|m| m.holds_any());
                }
            }
            if seen.iter().all(|&s| s) {
                break;
            }
        }
        Ok(seen.into_iter().map(|s| !s).collect())
    }

    fn validate(&self, rule: &crate::problem::MetRule) -> Result<Option<crate::problem::Scores>> {
        self.validation
            .as_ref()
            .map(|data| self.scores(data, rule))
            .transpose()
    }

    fn param_names(&self) -> Vec<String> {
        self.names.clone()
    }

    fn feasibilities(&self) -> Vec<Option<crate::problem::Feasibility>> {
        self.problem
            .constraints()
            .iter()
            .map(|c| c.feasibility)
            .collect()
    }

    fn params(&self) -> Vec<Var> {
        self.params.clone()
    }

    fn draw(&mut self) -> Result<()> {
        // Every rank draws the same global batch and keeps its share of it.
        self.global.clear();
        self.global.extend_from_slice(self.sampler.next_indices());
        let group = &self.collective;
        let (start, end) = shard(self.global.len(), group.rank(), group.size());
        let mine = self.global.get(start..end).unwrap_or(&[]);
        self.batch = Some(self.data.batch(mine, &self.device)?);
        Ok(())
    }

    fn evaluate(&self) -> Result<Evaluation> {
        let batch = self
            .batch
            .as_ref()
            .ok_or_else(|| Error::invalid("batch", "evaluate() before the first draw()"))?;
        let pred = self.model.forward(batch.input())?;
        let group = &*self.collective;
        let shard = Shard {
            collective: group,
            rows: self.global.len(),
            offset: shard(self.global.len(), group.rank(), group.size()).0,
            indices: &self.global,
        };
        self.problem.evaluate_shard(&pred, batch, &shard)
    }

    fn evaluate_full(&self) -> Result<(f64, Vec<f64>)> {
        self.evaluate_on(&self.data)
    }

    fn steps_per_epoch(&self) -> Option<usize> {
        Some(self.sampler.batches_per_epoch())
    }

    fn sampler(&self) -> Option<&Sampler> {
        Some(&self.sampler)
    }

    fn batch_len(&self) -> Option<usize> {
        // The global batch: the report's samples per second are the group's.
        self.batch.as_ref().map(|_| self.global.len())
    }

    fn collective(&self) -> &dyn Collective {
        &*self.collective
    }

    fn pointwise(&self) -> Vec<(String, f64, usize)> {
        self.problem
            .pointwise()
            .iter()
            .map(|p| (p.name.clone(), p.epsilon, self.data.len()))
            .collect()
    }

    fn pointwise_full(&self) -> Result<Vec<crate::problem::PointwiseSummary>> {
        let mut totals = Totals::default();
        for batch in chunks(&self.data, EVAL_CHUNK, &self.device) {
            let batch = batch?;
            let pred = self.model.forward(batch.input())?;
            self.problem.accumulate(&pred, &batch, &mut totals)?;
        }
        Ok(totals.pointwise().to_vec())
    }

    fn restore_sampler(&mut self, sampler: Sampler) -> Result<()> {
        if sampler.len() != self.data.len() {
            return Err(Error::invalid(
                "checkpoint",
                format!(
                    "its sampler covers {} samples, the data set has {}",
                    sampler.len(),
                    self.data.len()
                ),
            ));
        }
        if sampler.order() != self.sampler.order() {
            return Err(Error::invalid(
                "checkpoint",
                format!(
                    "its sampler's order is {:?}, this run's {:?}",
                    sampler.order(),
                    self.sampler.order()
                ),
            ));
        }
        self.sampler = sampler;
        Ok(())
    }
}
