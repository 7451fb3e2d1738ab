//! Running a solver on a problem: step limits, convergence, observers, the report.

use super::observer::{Observer, RunInfo};
use super::primal_dual::{PrimalDual, StepRecord};
use super::problem::StochasticProblem;
use super::report::{Report, StopReason};
use crate::error::{Error, Result};
use crate::problem::Sense;
use crate::problem::{Feasibility, MetRule};

/// The convergence rule: compare the mean objective over consecutive windows of steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Convergence {
    /// Steps per window.
    pub window: u64,
    /// Relative change of the windowed mean objective below which the run has converged,
    /// provided the windowed mean of every constraint is within its tolerance.
    pub tol: f64,
}

/// Runs a [`PrimalDual`] solver on a problem (argmin's `Executor`, for this solver).
///
/// ```
/// use suffice::prelude::*;
/// # use candle_core::{Device, Tensor, Var};
/// /// min (x − 2)²  s.t.  x ≤ 1: the solution is x = 1 with λ = 2.
/// struct Scalar(Var);
/// impl StochasticProblem for Scalar {
///     fn constraint_names(&self) -> Vec<String> { vec!["x_at_most_1".into()] }
///     fn tolerances(&self) -> Vec<f64> { vec![1.0] }
///     fn params(&self) -> Vec<Var> { vec![self.0.clone()] }
///     fn draw(&mut self) -> Result<()> { Ok(()) }
///     fn evaluate(&self) -> Result<Evaluation> {
///         let x = self.0.as_tensor();
///         Ok(Evaluation::new(x.affine(1.0, -2.0)?.sqr()?.sum_all()?, vec![x.sum_all()?]))
///     }
/// }
/// let mut p = Scalar(Var::from_tensor(&Tensor::new(&[0.0f64], &Device::Cpu)?)?);
/// let mut solver = PrimalDualConfig {
///     primal: PrimalConfig::sgd(0.1),
///     dual: DualConfig::GradientAscent { lr: 0.1 },
///     ..Default::default()
/// }.build()?;
/// let mut history = History::default();
/// let report = Trainer::new(&mut p, &mut solver).max_steps(2000).observe(&mut history).run()?;
/// assert!((report.constraints[0].value - 1.0).abs() < 1e-6);
/// assert!((report.constraints[0].lambda - 2.0).abs() < 1e-6);
/// assert_eq!(history.records.len(), 2000);
/// # Ok::<(), suffice::Error>(())
/// ```
pub struct Trainer<'a, P: StochasticProblem + ?Sized> {
    pub(super) problem: &'a mut P,
    pub(super) solver: &'a mut PrimalDual,
    pub(super) observers: Vec<&'a mut dyn Observer>,
    max_steps: Option<u64>,
    max_epochs: Option<u64>,
    convergence: Option<Convergence>,
    checkpoint: Option<(u64, std::path::PathBuf, &'a candle_nn::VarMap)>,
    fingerprint: super::checkpoint::Fingerprint,
    feasibility: Feasibility,
    gap_steps: u64,
    earlier: Vec<super::StepRecord>,
    stop: Option<&'a std::sync::atomic::AtomicBool>,
    pub(super) validation: Option<super::Validation<'a>>,
    /// How the resumed checkpoint's run ended, if it did.
    resumed_end: Option<super::checkpoint::Ended>,
    /// How this run ended, for its last checkpoint.
    ended: Option<super::checkpoint::Ended>,
}

#[derive(Default)]
struct Window {
    steps: u64,
    objective: f64,
    constraints: Vec<f64>,
    previous: Option<f64>,
}

impl<'a, P: StochasticProblem + ?Sized> Trainer<'a, P> {
    /// A run of `solver` on `problem`.
    pub fn new(problem: &'a mut P, solver: &'a mut PrimalDual) -> Self {
        Trainer {
            problem,
            solver,
            observers: Vec::new(),
            max_steps: None,
            max_epochs: None,
            convergence: None,
            checkpoint: None,
            fingerprint: Default::default(),
            feasibility: Feasibility::default(),
            gap_steps: 0,
            earlier: Vec::new(),
            stop: None,
            validation: None,
            resumed_end: None,
            ended: None,
        }
    }

    /// The run resumed here had ended ([`checkpoint::stored_end`](super::checkpoint::stored_end)):
    /// under a step limit no higher than its own, no step is taken and the report gives
    /// its reason again; a higher limit extends it.
    pub fn resumed_end(mut self, ended: Option<super::checkpoint::Ended>) -> Self {
        self.resumed_end = ended;
        self
    }

    /// Stops before the next step once `flag` is set (by a signal handler, say), then
    /// finishes as at the limit: whole-data values, the last checkpoint, the observers'
    /// records, a report whose `stop` is [`StopReason::Interrupted`].
    pub fn stop_when(mut self, flag: &'a std::sync::atomic::AtomicBool) -> Self {
        self.stop = Some(flag);
        self
    }

    /// The records of the steps a resumed run took before it stopped (from its log, say
    /// [`super::CsvLog::records`]): the report's infeasibility diagnosis then judges the
    /// second half of the whole run, as an uninterrupted run's would. Observers are not
    /// told them again.
    pub fn earlier(mut self, records: Vec<super::StepRecord>) -> Self {
        self.earlier = records;
        self
    }

    /// When a constraint counts as met, for the report, the infeasibility diagnosis and
    /// convergence (default [`Feasibility::default`]).
    pub fn feasibility(mut self, feasibility: Feasibility) -> Self {
        self.feasibility = feasibility;
        self
    }

    /// After the run, estimates the duality gap with `steps` steps of primal descent at
    /// the final `λ` (on a copy: the trained model is left as it is); see
    /// [`super::report::GapEstimate`].
    pub fn duality_gap(mut self, steps: u64) -> Self {
        self.gap_steps = steps;
        self
    }

    /// What the checkpoints belong to (see [`super::checkpoint::Fingerprint`]).
    pub fn fingerprint(mut self, fingerprint: super::checkpoint::Fingerprint) -> Self {
        self.fingerprint = fingerprint;
        self
    }

    /// Writes a checkpoint of `varmap` and the solver to `path` every `every` steps and at
    /// the end (see [`super::checkpoint`]); a run stopped by an error keeps the last one,
    /// and a model whose weights or whole-data values are not finite is never saved.
    pub fn checkpoint_every(
        mut self,
        every: u64,
        path: impl Into<std::path::PathBuf>,
        varmap: &'a candle_nn::VarMap,
    ) -> Self {
        self.checkpoint = Some((every.max(1), path.into(), varmap));
        self
    }

    /// Stops once the solver has taken `n` steps in all (a resumed solver counts the steps
    /// it had already taken).
    pub fn max_steps(mut self, n: u64) -> Self {
        self.max_steps = Some(n);
        self
    }

    /// Stops after `n` passes over the data (needs [`StochasticProblem::steps_per_epoch`]).
    pub fn max_epochs(mut self, n: u64) -> Self {
        self.max_epochs = Some(n);
        self
    }

    /// Stops early by the [`Convergence`] rule.
    pub fn until_converged(mut self, window: u64, tol: f64) -> Self {
        self.convergence = Some(Convergence {
            window: window.max(1),
            tol,
        });
        self
    }

    /// Scores the model on held-out rows during the run
    /// ([`StochasticProblem::validate`]): early stopping and the best feasible model kept.
    pub fn validate(mut self, validation: super::Validation<'a>) -> Self {
        self.validation = Some(validation);
        self
    }

    /// Adds an observer.
    pub fn observe(mut self, observer: &'a mut dyn Observer) -> Self {
        self.observers.push(observer);
        self
    }

    fn limit(&self) -> Result<u64> {
        let epochs = match self.max_epochs {
            None => None,
            Some(e) => {
                let per = self.problem.steps_per_epoch().ok_or_else(|| {
                    Error::invalid("max_epochs", "this problem has no epochs; set max_steps")
                })?;
                Some(e.saturating_mul(per as u64))
            }
        };
        match (self.max_steps, epochs) {
            (Some(s), Some(e)) => Ok(s.min(e)),
            (Some(s), None) | (None, Some(s)) => Ok(s),
            (None, None) => Err(Error::invalid("max_steps", "set max_steps or max_epochs")),
        }
    }

    /// Writes the checkpoint, if the run keeps one, after the observers have brought
    /// their files up to this step.
    fn save(&mut self) -> Result<()> {
        if self.checkpoint.is_some() {
            for o in self.observers.iter_mut() {
                o.checkpoint()?;
            }
        }
        match &self.checkpoint {
            Some((_, path, varmap)) => self.write(path, varmap),
            None => Ok(()),
        }
    }

    /// A checksum of the variables in the problem's order (the order the gradients are
    /// summed in), the multipliers and the step: what every rank must hold alike.
    fn state_hash(&self) -> Result<u32> {
        let mut h = crc32fast::Hasher::new();
        for var in self.problem.params() {
            for v in crate::transfer::to_host(var.as_tensor())? {
                h.update(&v.to_le_bytes());
            }
        }
        let mu = self.solver.pointwise_multipliers().iter().flatten();
        for v in self.solver.lambda().iter().chain(mu) {
            h.update(&v.to_le_bytes());
        }
        h.update(&self.solver.steps().to_le_bytes());
        Ok(h.finalize())
    }

    /// Whether the stop flag is set: over ranks, on any rank (a signal reaches the ranks
    /// at different steps; all must stop at the same one).
    fn stopped(&self) -> Result<bool> {
        let here = self
            .stop
            .is_some_and(|f| f.load(std::sync::atomic::Ordering::SeqCst));
        let group = self.problem.collective();
        if group.is_single() || self.stop.is_none() {
            return Ok(here);
        }
        let mut any = [f64::from(u8::from(here))];
        group.sum_f64(&mut any)?;
        Ok(any[0] > 0.0)
    }

    /// The model in `varmap` and the solver's state (and validation's), as a checkpoint
    /// at `path`. Over ranks, rank 0 writes it (the state is the same on every rank),
    /// with the world size in its fingerprint: a resumed run must have the same.
    pub(super) fn write(&self, path: &std::path::Path, varmap: &candle_nn::VarMap) -> Result<()> {
        let group = self.problem.collective();
        if !group.is_single() {
            crate::collective::agree(group, "weights and multipliers", self.state_hash()?)?;
        }
        if group.rank() != 0 {
            return Ok(());
        }
        let fingerprint = match group.size() {
            1 => self.fingerprint.clone(),
            n => self
                .fingerprint
                .clone()
                .with(super::checkpoint::WORLD_SIZE, n.to_string()),
        };
        super::checkpoint::save_with(
            path,
            varmap,
            self.solver,
            self.problem.sampler(),
            &fingerprint,
            self.validation.as_ref().map(|v| v.state()),
            self.ended,
        )
    }

    /// Runs to the step limit or convergence and reports on all the data.
    pub fn run(mut self) -> Result<Report> {
        let max_steps = self.limit()?;
        if let Some(c) = self.convergence
            && !(c.tol.is_finite() && c.tol >= 0.0)
        {
            return Err(Error::invalid(
                "tol",
                format!("must be finite and ≥ 0, got {}", c.tol),
            ));
        }
        self.feasibility.check()?;
        let rule = MetRule::new(self.feasibility, self.problem.feasibilities());
        rule.check()?;
        self.solver.init(&*self.problem)?;
        // A resumed run trains against the margins its last scoring set.
        if let Some(v) = self
            .validation
            .as_ref()
            .filter(|v| !v.state.margins.is_empty())
        {
            self.problem.set_margins(&v.state.margins)?;
        }
        let group = self.problem.collective();
        if !group.is_single() {
            // The same model, initialised (or resumed) alike, its variables listed in the
            // same order: the gradients are summed by position.
            let what = "weights (in the order of `params`, the same on every rank), \
                        multipliers and step at the start";
            crate::collective::agree(group, what, self.state_hash()?)?;
        }
        let names = self.problem.constraint_names();
        let tolerances = self.problem.reported_tolerances();
        let senses = self.problem.senses();
        let info = RunInfo {
            constraints: names.clone(),
            tolerances: tolerances.clone(),
            max_steps,
        };
        for o in self.observers.iter_mut() {
            o.start(&info)?;
        }
        let judge = Judge {
            eps: &tolerances,
            senses: &senses,
            rule: &rule,
        };
        // The run's first step: before the earlier records of a resumed run, if it has them.
        let done = self.solver.steps();
        let first = self
            .earlier
            .first()
            .map_or(done, |r| r.step.saturating_sub(1).min(done));
        let mut track = Track {
            best: vec![f64::INFINITY; names.len()],
            lambda_mid: self.solver.lambda().to_vec(),
            start: None,
            samples: None,
            halfway: first + (max_steps.saturating_sub(first)) / 2,
        };
        for r in self.earlier.iter().filter(|r| r.step <= done) {
            track.push(r, None, &judge);
        }
        let mut window = Window::default();
        let mut stop = StopReason::MaxSteps;
        // A finished run under the same limit: nothing to do.
        let finished = self.resumed_end.filter(|e| max_steps <= e.limit);
        if let Some(e) = finished {
            stop = e.reason;
        }
        let mut last_scores = None;
        let started = std::time::Instant::now();
        while finished.is_none() && self.solver.steps() < max_steps {
            if self.stopped()? {
                stop = StopReason::Interrupted;
                break;
            }
            let record = self.solver.step(&mut *self.problem)?;
            track.push(&record, self.problem.batch_len(), &judge);
            for o in self.observers.iter_mut() {
                o.observe(&record)?;
            }
            // Validation first: a checkpoint at this step then holds this scoring.
            let mut stops = false;
            if let Some((scores, stop_here)) = self.score(record.step, &rule)? {
                last_scores = Some(scores);
                stops = stop_here;
            }
            if stops {
                stop = StopReason::EarlyStopped;
                break;
            }
            if let Some((every, _, _)) = &self.checkpoint
                && record.step.is_multiple_of(*every)
            {
                self.save()?;
            }
            if let Some(c) = self.convergence
                && window.push(&record.objective, &record.constraints, c, &judge)
            {
                stop = StopReason::Converged;
                break;
            }
        }
        let seconds = started.elapsed().as_secs_f64();
        let (objective, values) = self.final_values(&names)?;
        self.ended = match stop {
            StopReason::Interrupted => None,
            _ => Some(super::checkpoint::Ended {
                reason: stop,
                limit: finished.map_or(max_steps, |e| e.limit),
            }),
        };
        self.save()?;
        let mut report = Report::new(
            self.solver.steps(),
            stop,
            objective,
            &values,
            &names,
            &tolerances,
            &senses,
            self.solver.lambda(),
            &rule,
        );
        for (c, &empty) in report
            .constraints
            .iter_mut()
            .zip(&self.problem.empty_regions()?)
        {
            c.empty_region = empty;
            c.satisfied &= !empty;
        }
        report.validation = self
            .validation
            .as_ref()
            .map(|v| v.report(stop == StopReason::EarlyStopped, last_scores));
        report.seconds = seconds;
        report.samples_per_second = track
            .samples
            .filter(|_| seconds > 0.0)
            .map(|n| n as f64 / seconds);
        report.diagnose(&track.best, &track.lambda_mid, track.start.as_deref());
        self.complete(&mut report, &rule)?;
        for o in self.observers.iter_mut() {
            o.finish(&report)?;
        }
        Ok(report)
    }

    /// The objective and constraint values on all the data, after checking that the last
    /// update left every parameter finite (a step's record is taken before its update).
    fn final_values(&mut self, names: &[String]) -> Result<(f64, Vec<f64>)> {
        let step = self.solver.steps();
        let params = self.problem.params();
        for (i, p) in params.iter().enumerate() {
            if let Some(k) = crate::transfer::first_non_finite(p.as_tensor())? {
                return Err(Error::NonFinite {
                    step,
                    quantity: format!(
                        "parameter {} of {} ({:?}, entry {k})",
                        i + 1,
                        params.len(),
                        p.dims()
                    ),
                });
            }
        }
        let (objective, values) = self.problem.evaluate_full()?;
        // Every constraint is judged, or the run is an error: a report short of values
        // would call a problem feasible that was never checked.
        if values.len() != names.len() {
            return Err(Error::Shape {
                context: "StochasticProblem::evaluate_full".into(),
                reason: format!(
                    "{} values for {} constraints: one per constraint",
                    values.len(),
                    names.len()
                ),
            });
        }
        for (v, what) in std::iter::once((objective, "objective".to_string())).chain(
            values
                .iter()
                .zip(names)
                .map(|(v, n)| (*v, format!("constraint '{n}'"))),
        ) {
            if !v.is_finite() {
                return Err(Error::NonFinite {
                    step,
                    quantity: format!("{what} on the whole data set (value {v})"),
                });
            }
        }
        Ok((objective, values))
    }

    /// The report's parts beyond the values: relaxations, the duality-gap estimate and
    /// the pointwise constraints.
    fn complete(&mut self, report: &mut Report, rule: &MetRule) -> Result<()> {
        for (c, u) in report.constraints.iter_mut().zip(self.solver.relaxations()) {
            c.relaxation = u;
        }
        if self.gap_steps > 0 {
            let feasible = report.feasible().then_some(report.objective);
            report.duality_gap = Some(super::gap::estimate(
                &mut *self.problem,
                self.solver,
                self.gap_steps,
                feasible,
                rule,
            )?);
        }
        let summaries = self.problem.pointwise_full()?;
        if let Some((name, _)) = self
            .problem
            .pointwise()
            .iter()
            .zip(&summaries)
            .map(|(p, s)| (&p.0, s))
            .find(|(_, s)| s.in_region > 0 && !s.max.is_finite())
        {
            return Err(Error::NonFinite {
                step: self.solver.steps(),
                quantity: format!("pointwise constraint `{name}` on all the data"),
            });
        }
        for ((name, epsilon, _), (sum, mu)) in self
            .problem
            .pointwise()
            .into_iter()
            .zip(summaries.iter().zip(self.solver.pointwise_multipliers()))
        {
            report.pointwise.push(super::report::PointwiseReport {
                name,
                epsilon,
                in_region: sum.in_region,
                violated: sum.violated,
                max: sum.max,
                active: mu.iter().filter(|&&m| m > 0.0).count(),
                max_multiplier: mu.iter().copied().fold(0.0, f64::max),
                satisfied: sum.in_region > 0
                    && self.feasibility.met(Sense::AtMost, sum.max, epsilon),
            });
        }
        Ok(())
    }
}

/// What the run keeps for the report as it goes: the smallest violation of each
/// constraint in the second half, `λ` at the halfway step, the constraints' batch values
/// at the first step, the samples drawn.
struct Track {
    best: Vec<f64>,
    lambda_mid: Vec<f64>,
    start: Option<Vec<f64>>,
    samples: Option<u64>,
    halfway: u64,
}

impl Track {
    fn push(&mut self, record: &StepRecord, batch: Option<usize>, judge: &Judge) {
        if let Some(n) = batch {
            *self.samples.get_or_insert(0) += n as u64;
        }
        if self.start.is_none() {
            self.start = Some(record.constraints.clone());
        }
        if record.step > self.halfway {
            for ((b, v), (s, e)) in self
                .best
                .iter_mut()
                .zip(&record.constraints)
                .zip(judge.senses.iter().zip(judge.eps))
            {
                *b = b.min(s.violation(*v, *e));
            }
        }
        if record.step == self.halfway {
            self.lambda_mid = record.lambda.clone();
        }
    }
}

/// How convergence judges the windowed constraint means.
struct Judge<'a> {
    eps: &'a [f64],
    senses: &'a [Sense],
    rule: &'a MetRule,
}

impl Window {
    /// Adds a step; true when a full window has converged.
    fn push(
        &mut self,
        objective: &f64,
        constraints: &[f64],
        c: Convergence,
        judge: &Judge,
    ) -> bool {
        self.steps += 1;
        self.objective += objective;
        self.constraints.resize(constraints.len(), 0.0);
        for (a, v) in self.constraints.iter_mut().zip(constraints) {
            *a += v;
        }
        if self.steps < c.window {
            return false;
        }
        let n = self.steps as f64;
        let mean = self.objective / n;
        let feasible = self
            .constraints
            .iter()
            .zip(judge.eps.iter().zip(judge.senses))
            .enumerate()
            .all(|(i, (s, (e, sense)))| judge.rule.met(i, *sense, s / n, *e));
        let done = match self.previous {
            Some(p) => feasible && (mean - p).abs() <= c.tol * p.abs().max(1e-12),
            None => false,
        };
        self.previous = Some(mean);
        self.steps = 0;
        self.objective = 0.0;
        self.constraints.iter_mut().for_each(|s| *s = 0.0);
        done
    }
}
