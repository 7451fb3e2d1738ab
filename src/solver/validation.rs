//! Scoring during a run on rows the solver does not train on: early stopping, and the
//! best feasible model kept as a checkpoint of its own.
//!
//! "Best" ranks a scoring that meets every constraint (all measured, all met) above one
//! that does not; among feasible ones the lower objective wins, among the others the
//! smaller total relative violation. The run stops after `patience` scorings that are
//! not better than the best so far.

use crate::error::{Error, Result};
use crate::problem::{Scores, Verdict};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The validation plan of a [`super::Trainer`]; see the module docs.
pub struct Validation<'a> {
    pub(super) every: u64,
    patience: Option<u64>,
    pub(super) keep: Option<(PathBuf, &'a candle_nn::VarMap)>,
    pub(super) state: ValidationState,
    pub(super) margins: Option<Margins>,
}

/// How each constraint's margin is set at every scoring: a fixed one, or (`None`) the
/// half-width of its bound on the validation rows at `level`, so that a model trained
/// to `ε − margin` has a bound near `ε` there ([`crate::problem::half_width`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Margins {
    /// The confidence level of the bound.
    pub level: f64,
    /// Per constraint: `Some(m)` fixed, `None` from the bound.
    pub per_constraint: Vec<Option<f64>>,
}

impl Margins {
    /// The margins these scores give.
    pub(super) fn at(&self, scores: &Scores) -> Vec<f64> {
        let terms = scores.constraints();
        self.per_constraint
            .iter()
            .enumerate()
            .map(|(i, m)| match m {
                Some(m) => *m,
                None => terms
                    .get(i)
                    .and_then(|t| t.units)
                    .and_then(|u| crate::problem::half_width(&u, self.level))
                    .unwrap_or(0.0),
            })
            .collect()
    }
}

/// Where validation stands: what a checkpoint keeps so that a resumed run stops and
/// keeps as an uninterrupted one would.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ValidationState {
    /// Scorings so far.
    pub scorings: u64,
    /// Scorings since the best.
    pub since_best: u64,
    /// The best scoring: its step, whether it was feasible, its objective and violation.
    pub best: Option<Best>,
    /// The constraints' margins the last scoring set (empty without margins).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub margins: Vec<f64>,
}

/// The best scoring so far.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Best {
    /// The step it was taken at.
    pub step: u64,
    /// Every constraint measured and met on the validation rows.
    pub feasible: bool,
    /// The objective there (`None` when its region is empty).
    pub objective: Option<f64>,
    /// Σ over the measured constraints not met of `violation / max(|ε|, 1e-12)`.
    pub violation: f64,
    /// Constraints whose region held no validation row.
    #[serde(default)]
    pub unmeasured: usize,
}

impl Best {
    fn of(step: u64, s: &Scores) -> Self {
        let violation = s
            .constraints()
            .iter()
            .map(|t| match (t.verdict, t.value, t.epsilon, t.sense) {
                (Some(Verdict::NotMet), Some(v), Some(e), Some(sense)) => {
                    sense.violation(v, e) / e.abs().max(1e-12)
                }
                _ => 0.0,
            })
            .sum();
        Best {
            step,
            feasible: s.all_met(),
            objective: s.objective(),
            violation,
            unmeasured: s.unmeasured().len(),
        }
    }

    /// Whether `self` ranks strictly above `other`.
    fn beats(&self, other: &Best) -> bool {
        match (self.feasible, other.feasible) {
            (true, false) => true,
            (false, true) => false,
            (true, true) => {
                self.objective.unwrap_or(f64::INFINITY) < other.objective.unwrap_or(f64::INFINITY)
            }
            // Fewer constraints unmeasured first, then the smaller violation.
            (false, false) => {
                (self.unmeasured, self.violation) < (other.unmeasured, other.violation)
            }
        }
    }
}

/// What validation did over a run, for the report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValidationReport {
    /// Scorings made (a resumed run counts those before it).
    pub scorings: u64,
    /// The best scoring.
    pub best: Option<Best>,
    /// Where the best feasible model was written, if it was kept and one was feasible.
    pub kept: Option<PathBuf>,
    /// The run stopped because `patience` scorings in a row were not better.
    pub stopped_early: bool,
    /// The last scoring in full.
    pub last: Option<Scores>,
    /// The constraints' margins the last scoring set (empty without margins).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub margins: Vec<f64>,
}

/// What one scoring means for the run.
pub(super) struct Outcome {
    /// A new best that is feasible: write it.
    pub keep: bool,
    /// Stop the run.
    pub stop: bool,
}

impl<'a> Validation<'a> {
    /// Scores every `every` steps (at least 1).
    pub fn every(every: u64) -> Self {
        Validation {
            every: every.max(1),
            patience: None,
            keep: None,
            state: ValidationState::default(),
            margins: None,
        }
    }

    /// Sets each constraint's margin at every scoring ([`Margins`]): the solver trains
    /// against `ε − margin` from then on.
    pub fn margins(mut self, margins: Margins) -> Self {
        self.margins = Some(margins);
        self
    }

    /// Stops the run after `n` scorings (at least 1) that are not better than the best.
    pub fn patience(mut self, n: u64) -> Self {
        self.patience = Some(n.max(1));
        self
    }

    /// Writes the best feasible model (the variables of `varmap`, with the solver's
    /// state, as [`super::checkpoint::save`] does) to `path` whenever one is found.
    pub fn keep_best(mut self, path: impl Into<PathBuf>, varmap: &'a candle_nn::VarMap) -> Self {
        self.keep = Some((path.into(), varmap));
        self
    }

    /// Continues from the state a checkpoint kept ([`super::Trainer`] writes it into
    /// each checkpoint; [`super::checkpoint::stored_validation`] reads it).
    pub fn resume(mut self, state: ValidationState) -> Self {
        self.state = state;
        self
    }

    /// The state as it stands.
    pub fn state(&self) -> &ValidationState {
        &self.state
    }

    /// Takes in a scoring at `step`.
    pub(super) fn consider(&mut self, step: u64, scores: &Scores) -> Outcome {
        let now = Best::of(step, scores);
        self.state.scorings += 1;
        let better = self.state.best.as_ref().is_none_or(|b| now.beats(b));
        let keep = better && now.feasible && self.keep.is_some();
        if better {
            self.state.best = Some(now);
            self.state.since_best = 0;
        } else {
            self.state.since_best += 1;
        }
        Outcome {
            keep,
            stop: self.patience.is_some_and(|p| self.state.since_best >= p),
        }
    }

    pub(super) fn report(&self, stopped_early: bool, last: Option<Scores>) -> ValidationReport {
        let best = self.state.best.clone();
        ValidationReport {
            scorings: self.state.scorings,
            kept: self
                .keep
                .as_ref()
                .filter(|_| best.as_ref().is_some_and(|b| b.feasible))
                .map(|(p, _)| p.clone()),
            best,
            stopped_early,
            last,
            margins: self.state.margins.clone(),
        }
    }
}

impl<P: super::StochasticProblem + ?Sized> super::Trainer<'_, P> {
    /// Scores the model if `step` is a validation step: the scores and whether the run
    /// stops; the best feasible model written when there is a new one.
    pub(super) fn score(
        &mut self,
        step: u64,
        rule: &crate::problem::MetRule,
    ) -> Result<Option<(Scores, bool)>> {
        let Some(every) = self.validation.as_ref().map(|v| v.every) else {
            return Ok(None);
        };
        if !step.is_multiple_of(every) {
            return Ok(None);
        }
        let scores = self.problem.validate(rule)?.ok_or_else(|| {
            Error::invalid(
                "validation",
                "this problem has no validation rows (ModelLearning::builder(..).validation(data))",
            )
        })?;
        for o in self.observers.iter_mut() {
            o.validated(step, &scores)?;
        }
        let Some(v) = self.validation.as_mut() else {
            return Ok(None);
        };
        if let Some(plan) = &v.margins {
            let margins = plan.at(&scores);
            self.problem.set_margins(&margins)?;
            v.state.margins = margins;
        }
        let outcome = v.consider(step, &scores);
        // Over ranks, each scored the rows itself: its decisions must be the others'.
        let decided = u32::from(outcome.keep) | (u32::from(outcome.stop) << 1);
        crate::collective::agree(self.problem.collective(), "validation decision", decided)?;
        if outcome.keep
            && let Some((path, varmap)) = v.keep.clone()
        {
            self.write(&path, varmap)?;
        }
        Ok(Some((scores, outcome.stop)))
    }
}
