//! [`ProblemBuilder`]: objective, constraints (`≤`, `=`, rates) and pointwise constraints,
//! validated together.

use super::Sense;
use super::rate::{Exceeds, HingeAbove};
use super::{ConstrainedProblem, Constraint, Estimator, Feasibility, Pointwise, Term};
use crate::error::{Error, Result};
use crate::function::SampleFn;
use crate::region::Region;
use std::sync::Arc;

/// Builder for [`ConstrainedProblem`]; [`ProblemBuilder::build`] validates it.
#[derive(Default)]
pub struct ProblemBuilder {
    objective: Option<Term>,
    constraints: Vec<Constraint>,
    pointwise: Vec<Pointwise>,
    estimator: Estimator,
    invalid: Option<Error>,
}

impl ProblemBuilder {
    /// The objective `E[l · I_K0]`.
    pub fn objective(
        mut self,
        function: impl SampleFn + 'static,
        region: impl Region + 'static,
    ) -> Self {
        self.objective = Some(Term::new(function, region));
        self
    }

    /// Adds the constraint `E[h · I_K] ≤ epsilon` under `name`.
    pub fn constraint(
        self,
        name: impl Into<String>,
        function: impl SampleFn + 'static,
        region: impl Region + 'static,
        epsilon: f64,
    ) -> Self {
        self.plain(
            name.into(),
            Term::new(function, region),
            epsilon,
            Sense::AtMost,
        )
    }

    /// Adds the equality constraint `E[h · I_K] = epsilon` under `name` (a multiplier of
    /// either sign).
    pub fn equality(
        self,
        name: impl Into<String>,
        function: impl SampleFn + 'static,
        region: impl Region + 'static,
        epsilon: f64,
    ) -> Self {
        self.plain(
            name.into(),
            Term::new(function, region),
            epsilon,
            Sense::Equal,
        )
    }

    fn plain(mut self, name: String, term: Term, epsilon: f64, sense: Sense) -> Self {
        self.constraints
            .push(Constraint::plain(name, term, epsilon, sense));
        self
    }

    /// Adds the rate constraint `P(h > threshold | K) ≤ rate` under `name`: at most a
    /// share `rate` of the samples in `K` may have `h` above `threshold`.
    ///
    /// The dual step and the report use the true share (an indicator, no gradient); the
    /// primal step the hinge `[1 + (h − threshold)/width]_+`, an upper bound of the
    /// indicator (the proxy-Lagrangian of Cotter, Jiang and Sridharan, 2019).
    pub fn rate(
        mut self,
        name: impl Into<String>,
        function: impl SampleFn + 'static,
        region: impl Region + 'static,
        threshold: f64,
        width: f64,
        rate: f64,
    ) -> Self {
        if !(width.is_finite() && width > 0.0 && threshold.is_finite()) && self.invalid.is_none() {
            self.invalid = Some(Error::invalid(
                format!("constraints[{}]", self.constraints.len()),
                format!(
                    "a rate needs a finite threshold and a width > 0, got {threshold} and {width}"
                ),
            ));
        }
        let h: crate::function::SharedFn = Arc::new(function);
        let region: crate::region::SharedRegion = Arc::new(region);
        self.constraints.push(Constraint {
            name: name.into(),
            term: Term {
                function: Arc::new(HingeAbove::new(h.clone(), threshold, width)),
                region: region.clone(),
            },
            epsilon: rate,
            sense: Sense::AtMost,
            exact: Some(Term {
                function: Arc::new(Exceeds::new(h, threshold)),
                region,
            }),
            estimator: Some(Estimator::Conditional),
            feasibility: None,
        });
        self
    }

    /// When the constraint added last counts as met, if not by the run's tolerance: an
    /// equality's target is reached only to the noise of the last steps, so it wants a
    /// wider one than the inequalities. `Feasibility::check` errors come out of `build`.
    pub fn met_within(mut self, feasibility: Feasibility) -> Self {
        let at = self.constraints.len();
        match (self.constraints.last_mut(), feasibility.check()) {
            (Some(c), Ok(())) => c.feasibility = Some(feasibility),
            (None, _) if self.invalid.is_none() => {
                self.invalid = Some(Error::invalid(
                    "met_within",
                    "comes after the constraint it is for; no constraint is added yet",
                ));
            }
            (Some(_), Err(e)) if self.invalid.is_none() => {
                self.invalid = Some(Error::invalid(
                    format!("constraints[{}].feasibility", at - 1),
                    e.to_string(),
                ));
            }
            _ => {}
        }
        self
    }

    /// Adds the pointwise constraint `h ≤ epsilon` for every sample in `region`, under `name`.
    pub fn pointwise(
        mut self,
        name: impl Into<String>,
        function: impl SampleFn + 'static,
        region: impl Region + 'static,
        epsilon: f64,
    ) -> Self {
        self.pointwise.push(Pointwise::plain(
            name.into(),
            Term::new(function, region),
            epsilon,
            Sense::AtMost,
        ));
        self
    }

    /// How expectations are estimated (default: [`Estimator::Joint`], as in the paper).
    pub fn estimator(mut self, estimator: Estimator) -> Self {
        self.estimator = estimator;
        self
    }

    /// Checks the problem: an objective is given, names are non-empty and unique, every
    /// `ε` is finite and non-negative.
    pub fn build(self) -> Result<ConstrainedProblem> {
        if let Some(e) = self.invalid {
            return Err(e);
        }
        let objective = self
            .objective
            .ok_or_else(|| Error::invalid("objective", "a problem needs an objective"))?;
        check_named("constraints", &self.constraints)?;
        check_named("pointwise", &self.pointwise)?;
        for (i, p) in self.pointwise.iter().enumerate() {
            if let Some(j) = self
                .constraints
                .iter()
                .position(|c| same_name(&c.name, &p.name))
            {
                return Err(Error::invalid(
                    format!("pointwise[{i}].name"),
                    format!("`{}` is also the name of constraints[{j}]", p.name),
                ));
            }
        }
        for (i, c) in self.constraints.iter().enumerate() {
            if c.exact.is_some() && c.epsilon > 1.0 {
                return Err(Error::invalid(
                    format!("constraints[{i}].epsilon"),
                    format!("`{}`: a rate is at most 1, got {}", c.name, c.epsilon),
                ));
            }
        }
        Ok(ConstrainedProblem {
            objective,
            constraints: self.constraints,
            pointwise: self.pointwise,
            estimator: self.estimator,
        })
    }
}

impl Constraint {
    /// A constraint on `term` itself: no separate exact term, the problem's estimator.
    pub(crate) fn plain(name: String, term: Term, epsilon: f64, sense: Sense) -> Self {
        Constraint {
            name,
            term,
            epsilon,
            sense,
            exact: None,
            estimator: None,
            feasibility: None,
        }
    }
}

/// Names non-empty and unique, every ε finite and ≥ 0 (any finite target for an equality); errors name `{list}[i].field`.
fn check_named(list: &str, items: &[Constraint]) -> Result<()> {
    for (i, c) in items.iter().enumerate() {
        if c.name.trim().is_empty() {
            return Err(Error::invalid(
                format!("{list}[{i}].name"),
                "must not be empty",
            ));
        }
        if let Some(j) = items[..i].iter().position(|d| same_name(&d.name, &c.name)) {
            return Err(Error::invalid(
                format!("{list}[{i}].name"),
                format!("`{}` is used twice (also {list}[{j}])", c.name),
            ));
        }
        if let Err(reason) = printable_name(&c.name) {
            return Err(Error::invalid(format!("{list}[{i}].name"), reason));
        }
        // An equality's target may be any finite value (a signed h may average to −0.5).
        if !(c.epsilon.is_finite() && (c.epsilon >= 0.0 || c.sense == Sense::Equal)) {
            return Err(Error::invalid(
                format!("{list}[{i}].epsilon"),
                format!("`{}`: ε must be finite and ≥ 0, got {}", c.name, c.epsilon),
            ));
        }
    }
    Ok(())
}

impl std::fmt::Debug for Term {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} on {}",
            self.function.describe(),
            self.region.describe()
        )
    }
}

impl std::fmt::Debug for Constraint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}: E[{:?}] {} {}",
            self.name,
            self.term,
            self.sense.symbol(),
            self.epsilon
        )
    }
}

impl std::fmt::Debug for ConstrainedProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConstrainedProblem")
            .field("objective", &self.objective)
            .field("constraints", &self.constraints)
            .field(
                "pointwise",
                &self
                    .pointwise
                    .iter()
                    .map(|p| (&p.name, &p.term, p.epsilon))
                    .collect::<Vec<_>>(),
            )
            .field("estimator", &self.estimator)
            .finish()
    }
}

/// A constraint's name reaches CSV headers, reports and terminals: one line of printable
/// text, without control characters or the invisible marks that reorder text (bidi).
pub(crate) fn printable_name(name: &str) -> std::result::Result<(), String> {
    match name.chars().find(|&c| hidden(c)) {
        Some(c) => Err(format!(
            "a name is one line of printable text; it holds U+{:04X}",
            c as u32
        )),
        None => Ok(()),
    }
}

/// Whether two names read the same: equal after Unicode normalisation (NFC), so that a
/// composed "é" and "e" with a combining accent are one name.
pub(crate) fn same_name(a: &str, b: &str) -> bool {
    use unicode_normalization::UnicodeNormalization;
    a.nfc().eq(b.nfc())
}

/// A character a reader would not see: a control character, a byte-order mark, or a mark
/// that reorders text (bidi).
fn hidden(c: char) -> bool {
    c.is_control()
        || matches!(c, '\u{061c}' | '\u{200e}' | '\u{200f}' | '\u{feff}')
        || ('\u{202a}'..='\u{202e}').contains(&c)
        || ('\u{2066}'..='\u{2069}').contains(&c)
}

/// `name` as a report prints it: hidden characters escaped (`\u{202e}`), so a name from a
/// user's own `StochasticProblem`, which no builder checked, cannot disguise a line.
pub(crate) fn shown(name: &str) -> std::borrow::Cow<'_, str> {
    if name.chars().any(hidden) {
        name.chars()
            .map(|c| match hidden(c) {
                true => c.escape_unicode().to_string(),
                false => c.to_string(),
            })
            .collect::<String>()
            .into()
    } else {
        name.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hidden_characters_are_refused_in_names_and_escaped_in_reports() {
        assert!(printable_name("small, \"label\" error").is_ok());
        assert!(printable_name("a\nb").is_err());
        assert!(printable_name("err\u{202e}or").is_err());
        assert_eq!(shown("err\u{202e}or"), "err\\u{202e}or");
        assert_eq!(shown("plain"), "plain");
    }
}
