//! A model scored on a whole data set: every term of the problem by name, with its value,
//! its bound, whether it is met and how much of the data its region holds.

use super::certificate::certify;
use super::{Certificate, ConstrainedProblem, Estimator, MetRule, Sense, Totals, Units};
use crate::data::Rows;
use crate::error::{Error, Result};
use candle_core::Device;
use candle_nn::Module;
use serde::{Deserialize, Serialize};

/// Rows per chunk of a whole-data evaluation.
const CHUNK: usize = 8192;

/// What a term is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TermKind {
    /// `E[l · I_K0]`.
    Objective,
    /// `E[h · I_K] ≤ ε` (or `= ε`); a rate constraint by its indicator.
    Expectation,
    /// `h ≤ ε` at every sample of `K`.
    Pointwise,
}

/// Whether a constraint holds on the data.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Within its tolerance of "met".
    Met,
    /// Beyond it.
    NotMet,
    /// No row (or pair) of the data lies in its region: nothing was measured.
    EmptyRegion,
}

/// One term of the problem on the data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TermScore {
    /// The constraint's name, or `objective`.
    pub name: String,
    /// Objective, expectation or pointwise.
    pub kind: TermKind,
    /// Its function, described.
    pub function: String,
    /// Its region, described.
    pub region: String,
    /// Rows (or row–component pairs, for a component term) in the region.
    pub in_region: f64,
    /// Their share of all rows (or pairs).
    pub share: f64,
    /// The mean of `h` over the region; `None` where it is empty or for a pointwise term.
    pub mean_in_region: Option<f64>,
    /// The estimate the bound is on (the largest `h` for a pointwise term); `None` where
    /// the region is empty.
    pub value: Option<f64>,
    /// The bound, for a constraint.
    pub epsilon: Option<f64>,
    /// `≤` or `=`, for a constraint.
    pub sense: Option<Sense>,
    /// Met, not met or not measured, for a constraint.
    pub verdict: Option<Verdict>,
    /// For a pointwise term, the samples above `ε`.
    pub violated: Option<usize>,
    /// The independent values behind the estimate, one per row, for a bound on it
    /// (`None` for a pointwise term, and for a term of several values per row).
    #[serde(default)]
    pub units: Option<Units>,
    /// How far the value can be trusted on new rows, once [`Scores::certify`] has judged
    /// it (held-out and test rows; see [`Certificate`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub certificate: Option<Certificate>,
}

/// A model's scores on a data set: the objective first, then each expectation
/// constraint, then each pointwise constraint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Scores {
    /// Rows evaluated.
    pub rows: usize,
    /// Every term.
    pub terms: Vec<TermScore>,
}

impl Scores {
    /// The objective's value (`None` when its region is empty).
    pub fn objective(&self) -> Option<f64> {
        self.terms.first().and_then(|t| t.value)
    }

    /// The constraints (every term but the objective).
    pub fn constraints(&self) -> &[TermScore] {
        self.terms.get(1..).unwrap_or(&[])
    }

    /// The term named `name`.
    pub fn get(&self, name: &str) -> Option<&TermScore> {
        self.terms.iter().find(|t| t.name == name)
    }

    /// Whether every constraint was measured and met: a constraint over an empty region
    /// is not counted as met.
    pub fn all_met(&self) -> bool {
        self.constraints()
            .iter()
            .all(|t| t.verdict == Some(Verdict::Met))
    }

    /// Gives every constraint its [`Certificate`] at confidence `level` (in (0, 1)),
    /// judged by `rule`: for scores on rows the model was not trained on.
    pub fn certify(&mut self, level: f64, rule: &MetRule) -> Result<()> {
        if !(level > 0.0 && level < 1.0) {
            return Err(Error::invalid(
                "confidence",
                format!("a confidence level lies strictly between 0 and 1, got {level}"),
            ));
        }
        let mut expectation = 0;
        for t in self.terms.iter_mut() {
            // The rule numbers expectation constraints; pointwise ones use the run's.
            let i = match t.kind {
                TermKind::Expectation => {
                    expectation += 1;
                    expectation - 1
                }
                _ => usize::MAX,
            };
            t.certificate = certify(t, i, level, rule);
        }
        Ok(())
    }

    /// Whether every constraint is met with confidence (false before
    /// [`certify`](Self::certify)).
    pub fn all_met_with_confidence(&self) -> bool {
        self.constraints().iter().all(|t| {
            t.certificate.as_ref().map(|c| c.confidence)
                == Some(super::Confidence::MetWithConfidence)
        })
    }

    /// The constraints whose region is empty on this data.
    pub fn unmeasured(&self) -> Vec<&str> {
        self.constraints()
            .iter()
            .filter(|t| t.verdict == Some(Verdict::EmptyRegion))
            .map(|t| t.name.as_str())
            .collect()
    }
}

/// Scores `model` on all of `data` under `problem`, "met" judged by `rule` (the run's
/// tolerance and each constraint's own). A non-finite value is an error naming the term.
pub fn evaluate<M: Module + ?Sized, R: Rows + ?Sized>(
    problem: &ConstrainedProblem,
    model: &M,
    data: &R,
    device: &Device,
    rule: &MetRule,
) -> Result<Scores> {
    let mut totals = Totals::default();
    for batch in crate::data::chunks(data, CHUNK, device) {
        let batch = batch?;
        let pred = model.forward(batch.input())?;
        problem.accumulate(&pred, &batch, &mut totals)?;
    }
    scores(problem, &totals, data, rule)
}

/// Per term (`objective`, then each constraint, then each pointwise one), its name and
/// how many rows of `data` lie in its region: no model needed, the regions are on the
/// data. For refusing a constraint no row can measure before training on it.
pub fn rows_in_regions<R: Rows + ?Sized>(
    problem: &ConstrainedProblem,
    data: &R,
    device: &Device,
) -> Result<Vec<(String, usize)>> {
    let terms: Vec<(&str, &super::Term)> = std::iter::once(("objective", problem.objective()))
        .chain(
            problem
                .constraints()
                .iter()
                .chain(problem.pointwise())
                .map(|c| (c.name.as_str(), c.exact.as_ref().unwrap_or(&c.term))),
        )
        .collect();
    let mut counts = vec![0usize; terms.len()];
    for batch in crate::data::chunks(data, CHUNK, device) {
        let batch = batch?;
        for (c, m) in counts
            .iter_mut()
            .zip(super::Term::memberships(&terms, &batch)?)
        {
            *c += m.len();
        }
    }
    Ok(terms
        .iter()
        .map(|(n, _)| n.to_string())
        .zip(counts)
        .collect())
}

/// The scores from whole-data totals.
pub fn scores<R: Rows + ?Sized>(
    problem: &ConstrainedProblem,
    totals: &Totals,
    data: &R,
    rule: &MetRule,
) -> Result<Scores> {
    if totals.rows() == 0 {
        return Err(Error::invalid(
            "data",
            format!("{} has no rows to score the model on", data.origin()),
        ));
    }
    let (objective, values) = problem.finish(totals);
    let shares = totals.fractions_in_region();
    let non_finite = |name: &str, v: f64| {
        Error::invalid(
            name,
            format!(
                "the model gives a non-finite value ({v}) on {} rows of {}",
                data.len(),
                data.origin()
            ),
        )
    };
    let mut terms = Vec::new();
    let expectations = std::iter::once(("objective".to_string(), problem.objective(), None)).chain(
        problem.constraints().iter().enumerate().map(|(i, c)| {
            let shown = c.exact.as_ref().unwrap_or(&c.term);
            (c.name.clone(), shown, Some((i, c.epsilon, c.sense)))
        }),
    );
    let values = std::iter::once(objective).chain(values);
    for (k, (((name, term, bound), value), &(sum, count))) in
        expectations.zip(values).zip(totals.sums()).enumerate()
    {
        let joint = match k {
            0 => problem.estimator == Estimator::Joint,
            _ => {
                let c = &problem.constraints()[k - 1];
                c.estimator.unwrap_or(problem.estimator) == Estimator::Joint
            }
        };
        let indicator = k > 0 && problem.constraints()[k - 1].exact.is_some();
        let squares = totals.squares().get(k).copied().unwrap_or(0.0);
        let units = (totals.widths().get(k) == Some(&1)).then(|| Units {
            count: if joint { totals.rows() as f64 } else { count },
            sum,
            squares,
            indicator,
        });
        let empty = count <= 0.0;
        let mean = (!empty).then(|| sum / count);
        if !value.is_finite() || mean.is_some_and(|m| !m.is_finite()) {
            return Err(non_finite(&name, value));
        }
        let verdict = bound.map(
            |(i, e, sense)| match (empty, rule.met(i, sense, value, e)) {
                (true, _) => Verdict::EmptyRegion,
                (false, true) => Verdict::Met,
                (false, false) => Verdict::NotMet,
            },
        );
        terms.push(TermScore {
            name,
            kind: if k == 0 {
                TermKind::Objective
            } else {
                TermKind::Expectation
            },
            function: term.function.describe(),
            region: term.region.describe(),
            in_region: count,
            share: shares.get(k).copied().unwrap_or(0.0),
            mean_in_region: mean,
            value: (!empty).then_some(value),
            epsilon: bound.map(|b| b.1),
            sense: bound.map(|b| b.2),
            verdict,
            violated: None,
            units,
            certificate: None,
        });
    }
    for (p, sum) in problem.pointwise().iter().zip(totals.pointwise()) {
        let max = (sum.in_region > 0).then_some(sum.max);
        if let Some(m) = max.filter(|m| !m.is_finite()) {
            return Err(non_finite(&p.name, m));
        }
        let verdict = match max {
            None => Verdict::EmptyRegion,
            Some(m) if rule.run().met(Sense::AtMost, m, p.epsilon) => Verdict::Met,
            Some(_) => Verdict::NotMet,
        };
        terms.push(TermScore {
            name: p.name.clone(),
            kind: TermKind::Pointwise,
            function: p.term.function.describe(),
            region: p.term.region.describe(),
            in_region: sum.in_region as f64,
            share: sum.in_region as f64 / totals.rows().max(1) as f64,
            mean_in_region: None,
            value: max,
            epsilon: Some(p.epsilon),
            sense: Some(Sense::AtMost),
            verdict: Some(verdict),
            violated: Some(sum.violated),
            units: None,
            certificate: None,
        });
    }
    Ok(Scores {
        rows: totals.rows(),
        terms,
    })
}

impl std::fmt::Display for Scores {
    /// A table, each column as wide as its widest cell; `—` where nothing was measured.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let sig = super::sig;
        let certified = self.terms.iter().any(|t| t.certificate.is_some());
        let cells: Vec<[String; 8]> = self
            .terms
            .iter()
            .map(|t| {
                let bound = match (t.epsilon, t.sense, t.verdict) {
                    (Some(e), Some(sense), Some(v)) => {
                        let every = match (t.kind, t.violated) {
                            (TermKind::Pointwise, Some(n)) => {
                                format!(" at every sample ({n} of {} above)", t.in_region)
                            }
                            _ => String::new(),
                        };
                        let verdict = match v {
                            Verdict::Met => "met",
                            Verdict::NotMet => "NOT met",
                            Verdict::EmptyRegion => "not measured: empty region",
                        };
                        format!("{} {}{every}  {verdict}", sense.symbol(), sig(e))
                    }
                    _ => String::new(),
                };
                [
                    t.name.clone(),
                    t.function.clone(),
                    t.region.clone(),
                    format!("{:.1}%", 100.0 * t.share),
                    t.mean_in_region.map_or_else(|| "—".into(), sig),
                    t.value.map_or_else(|| "—".into(), sig),
                    bound,
                    t.certificate.as_ref().map_or_else(String::new, bound_cell),
                ]
            })
            .collect();
        let head = [
            "term",
            "function",
            "region",
            "in region",
            "mean there",
            "value",
            "ε",
            "on new rows",
        ];
        let shown = if certified {
            head.len()
        } else {
            head.len() - 1
        };
        let widths: Vec<usize> = (0..head.len())
            .map(|j| {
                cells
                    .iter()
                    .map(|c| c[j].chars().count())
                    .chain(std::iter::once(head[j].chars().count()))
                    .max()
                    .unwrap_or(0)
            })
            .collect();
        let line = |f: &mut std::fmt::Formatter<'_>, c: &[String]| {
            let parts: Vec<String> = c[..shown]
                .iter()
                .zip(&widths)
                .enumerate()
                .map(|(j, (v, w))| {
                    let pad = " ".repeat(w.saturating_sub(v.chars().count()));
                    // Numbers to the right, words to the left.
                    if (3..6).contains(&j) {
                        format!("{pad}{v}")
                    } else {
                        format!("{v}{pad}")
                    }
                })
                .collect();
            writeln!(f, "{}", parts.join("  ").trim_end())
        };
        line(f, &head.map(String::from))?;
        for c in &cells {
            line(f, c)?;
        }
        Ok(())
    }
}

/// A certificate as a table cell: the bound, its level and the verdict it supports.
fn bound_cell(c: &Certificate) -> String {
    use super::Confidence::*;
    let verdict = match c.confidence {
        MetWithConfidence => "met with confidence",
        MetOnTheseRowsOnly => "met on these rows only",
        NotMet => "NOT met",
    };
    let level = format!("{}%", (100.0 * c.level * 1e4).round() / 1e4);
    match (c.upper, c.lower) {
        (Some(u), Some(l)) => format!(
            "[{}, {}] at {level}: {verdict}",
            super::sig(l),
            super::sig(u)
        ),
        (Some(u), None) if c.note.is_some() => {
            format!("share above ε ≤ {} at {level}: {verdict}", super::sig(u))
        }
        (Some(u), None) => format!("≤ {} at {level}: {verdict}", super::sig(u)),
        (None, _) => format!("{verdict} ({})", c.note.as_deref().unwrap_or("no bound")),
    }
}
