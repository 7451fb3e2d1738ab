//! The estimates of `E[h · I_K]`: on one batch (differentiable, for the step) and over a
//! whole data set (running totals, for reports and gates).

use super::term::Term;
use super::{ConstrainedProblem, Constraint, Estimator, Inside};
use crate::data::Batch;
use crate::error::{Error, Result};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// The estimates on one batch: the objective and each constraint's `E[h_i · I_Ki]`
/// (before `ε_i` is subtracted), all scalar tensors differentiable in the prediction; and
/// the per-sample values of each pointwise constraint.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// `E[l · I_K0]`.
    pub objective: Tensor,
    /// `E[h_i · I_Ki]` for each constraint, in order (empty when `stacked` holds them).
    pub constraints: Vec<Tensor>,
    /// All the constraint estimates as one `(m,)` tensor: the solver then forms the
    /// penalty in one product, so a step costs the same for 5 or 500 constraints.
    pub stacked: Option<Tensor>,
    /// Per constraint, the value the dual step and the report use where the
    /// differentiable estimate is a surrogate (a rate constraint's true rate); empty, or
    /// one entry per constraint.
    pub exact: Vec<Option<f64>>,
    /// Per pointwise constraint, its values on the batch rows in its region.
    pub pointwise: Vec<PointwiseValues>,
}

impl Evaluation {
    /// Estimates with no pointwise constraints, one scalar tensor per constraint.
    pub fn new(objective: Tensor, constraints: Vec<Tensor>) -> Self {
        Evaluation {
            objective,
            constraints,
            stacked: None,
            exact: Vec::new(),
            pointwise: Vec::new(),
        }
    }

    /// Estimates with all constraints in one `(m,)` tensor (the fast form for many).
    pub fn stacked(objective: Tensor, constraints: Tensor) -> Self {
        Evaluation {
            objective,
            constraints: Vec::new(),
            stacked: Some(constraints),
            exact: Vec::new(),
            pointwise: Vec::new(),
        }
    }
}

/// `h` of a pointwise constraint on the rows of one batch that lie in its region.
#[derive(Clone, Debug)]
pub struct PointwiseValues {
    /// `h` per row inside the region, `(k,)`, differentiable.
    pub values: Tensor,
    /// Data-set index of each of those rows (the key of its multiplier).
    pub indices: Vec<usize>,
    /// Rows in the whole batch (the estimate divides by it); over ranks, the global
    /// batch's.
    pub rows: usize,
    /// Each of those rows' position in the batch.
    pub positions: Vec<u32>,
    /// Over ranks: every rank's `(data-set index, h)` in the region, in the global
    /// batch's order, for the multiplier update (every rank updates every multiplier
    /// alike). `None` in one process: `indices` and `values` are all there is.
    pub all_ranks: Option<Vec<(usize, f64)>>,
}

/// Every term's sums on one batch: `(estimator, Σ h·I_K, Σ I_K)`.
pub(super) struct Sums {
    pub(super) objective: (Tensor, Tensor),
    pub(super) constraints: Vec<(Estimator, Tensor, Tensor)>,
    /// The exact terms, in the order of the constraints that have one.
    pub(super) exact: Vec<(Estimator, Tensor, Tensor)>,
    pub(super) pointwise: Vec<PointwiseValues>,
}

impl Constraint {
    /// A pointwise constraint's values, one per row: component terms have no per-sample
    /// multiplier to key.
    fn row_values(&self, inside: Inside) -> Result<Inside> {
        if inside.0.rank() == 1 {
            return Ok(inside);
        }
        Err(Error::Shape {
            context: format!("pointwise constraint `{}`", self.name),
            reason: "pointwise constraints need one value per row: a row function on a row \
                     region"
                .into(),
        })
    }
}

impl ConstrainedProblem {
    fn estimate(&self, sum: Tensor, count: Tensor, n: usize) -> Result<Tensor> {
        Self::estimate_as(self.estimator, sum, count, n)
    }

    fn estimate_as(estimator: Estimator, sum: Tensor, count: Tensor, n: usize) -> Result<Tensor> {
        Ok(match estimator {
            Estimator::Joint => sum.affine(1.0 / n.max(1) as f64, 0.0)?,
            // An empty region gives 0, not 0/0.
            Estimator::Conditional => sum.div(&count.clamp(1.0, f64::MAX)?)?,
        })
    }

    /// The estimates on one batch.
    ///
    /// Every term's region is read back in one transfer, and the exact values of rate
    /// constraints in one more: off the CPU, what a step costs in waiting for the device
    /// does not grow with the number of terms.
    pub fn evaluate(&self, prediction: &Tensor, batch: &Batch) -> Result<Evaluation> {
        let n = batch.len();
        let sums = self.sums(prediction, batch)?;
        let (s, c) = sums.objective;
        let objective = self.estimate(s, c, n)?;
        // Shared sums (see `sums`) give one estimate per estimator.
        let mut made: Vec<((Estimator, candle_core::TensorId), Tensor)> = Vec::new();
        let mut constraints = Vec::with_capacity(sums.constraints.len());
        for (how, s, c) in sums.constraints {
            let key = (how, s.id());
            let estimate = match made.iter().find(|(k, _)| *k == key) {
                Some((_, e)) => e.clone(),
                None => {
                    let e = Self::estimate_as(how, s, c, n)?;
                    made.push((key, e.clone()));
                    e
                }
            };
            constraints.push(estimate);
        }
        let exact_values = sums
            .exact
            .into_iter()
            .map(|(how, s, c)| Ok(Self::estimate_as(how, s, c, n)?.flatten_all()?))
            .collect::<Result<Vec<_>>>()?;
        let exact = if exact_values.is_empty() {
            Vec::new()
        } else {
            let mut read = crate::transfer::to_host(&Tensor::cat(&exact_values, 0)?)?.into_iter();
            self.constraints
                .iter()
                .map(|k| k.exact.as_ref().and_then(|_| read.next()))
                .collect()
        };
        Ok(Evaluation {
            objective,
            constraints,
            stacked: None,
            exact,
            pointwise: sums.pointwise,
        })
    }

    /// Every term's `(Σ h·I_K, Σ I_K)` on one batch (the exact terms' detached), and the
    /// pointwise constraints' values.
    pub(super) fn sums(&self, prediction: &Tensor, batch: &Batch) -> Result<Sums> {
        let n = batch.len();
        // In this order: objective, constraints, exact terms, pointwise terms.
        let terms: Vec<(&str, &Term)> = std::iter::once(("objective", &self.objective))
            .chain(self.constraints.iter().map(|k| (k.name.as_str(), &k.term)))
            .chain(
                self.constraints
                    .iter()
                    .filter_map(|k| k.exact.as_ref().map(|t| (k.name.as_str(), t))),
            )
            .chain(self.pointwise.iter().map(|p| (p.name.as_str(), &p.term)))
            .collect();
        let mut members = Term::memberships(&terms, batch)?.into_iter();
        let objective = self
            .objective
            .sums_with(prediction, batch, members.next())?;
        // Terms with the same function on the same region have the same sums: each is
        // computed once (many tolerances or estimators on one `h` cost one evaluation).
        let mut done: Vec<(&Term, (Tensor, Tensor))> = vec![(&self.objective, objective.clone())];
        let mut constraints = Vec::with_capacity(self.constraints.len());
        for k in &self.constraints {
            let how = k.estimator.unwrap_or(self.estimator);
            let member = members.next();
            let (s, c) = match done.iter().find(|(t, _)| t.same_as(&k.term)) {
                Some((_, sums)) => sums.clone(),
                None => {
                    let sums = k.term.sums_with(prediction, batch, member)?;
                    done.push((&k.term, sums.clone()));
                    sums
                }
            };
            constraints.push((how, s, c));
        }
        let mut exact = Vec::new();
        for k in &self.constraints {
            if let Some(term) = &k.exact {
                let how = k.estimator.unwrap_or(self.estimator);
                let (s, c) = term.sums_with(&prediction.detach(), batch, members.next())?;
                exact.push((how, s, c));
            }
        }
        let pointwise = self
            .pointwise
            .iter()
            .map(|p| {
                let (inside, _) = p.term.inside_with(prediction, batch, members.next())?;
                let (values, positions) = match inside.map(|v| p.row_values(v)).transpose()? {
                    Some(v) => v,
                    None => (
                        Tensor::zeros(0, prediction.dtype(), prediction.device())?,
                        Vec::new(),
                    ),
                };
                let indices = positions
                    .iter()
                    .map(|&i| batch.indices()[i as usize])
                    .collect();
                Ok(PointwiseValues {
                    values,
                    indices,
                    rows: n,
                    positions,
                    all_ranks: None,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Sums {
            objective,
            constraints,
            exact,
            pointwise,
        })
    }

    /// Adds one batch to running totals, for estimates over a whole data set.
    pub fn accumulate(
        &self,
        prediction: &Tensor,
        batch: &Batch,
        totals: &mut Totals,
    ) -> Result<()> {
        // The exact term where there is one: whole-data values are what the report judges.
        let terms = std::iter::once(("objective", &self.objective)).chain(
            self.constraints
                .iter()
                .map(|c| (c.name.as_str(), c.exact.as_ref().unwrap_or(&c.term))),
        );
        if totals.sums.is_empty() {
            totals.sums = vec![(0.0, 0.0); 1 + self.constraints.len()];
            totals.squares = vec![0.0; 1 + self.constraints.len()];
            totals.widths = vec![1; 1 + self.constraints.len()];
        }
        let scalar = |t: Tensor| crate::transfer::scalar(&t);
        for ((((name, term), acc), square), width) in terms
            .zip(totals.sums.iter_mut())
            .zip(totals.squares.iter_mut())
            .zip(totals.widths.iter_mut())
        {
            let member = Term::memberships(&[(name, term)], batch)?.pop();
            let (inside, count) = term.inside_with(&prediction.detach(), batch, member)?;
            if let Some((h, _)) = inside {
                acc.0 += scalar(h.sum_all()?)?;
                *square += scalar(h.sqr()?.sum_all()?)?;
                *width = if h.rank() == 2 { h.dim(1)? } else { 1 };
            }
            acc.1 += scalar(count)?;
        }
        if totals.pointwise.is_empty() {
            totals.pointwise = vec![PointwiseSummary::default(); self.pointwise.len()];
        }
        for (p, acc) in self.pointwise.iter().zip(totals.pointwise.iter_mut()) {
            let member = Term::memberships(&[(p.name.as_str(), &p.term)], batch)?.pop();
            if let (Some(inside), _) = p.term.inside_with(&prediction.detach(), batch, member)? {
                let (h, _) = p.row_values(inside)?;
                for v in crate::transfer::to_host(&h)? {
                    acc.in_region += 1;
                    // A NaN stays NaN (f64::max would drop it), so no reader takes it for met.
                    acc.max = if v.is_nan() || acc.max.is_nan() {
                        f64::NAN
                    } else {
                        acc.max.max(v)
                    };
                    acc.violated += (v > p.epsilon) as usize;
                }
            }
        }
        totals.rows += batch.len();
        Ok(())
    }

    /// Estimates from totals: `(objective, constraint values)`.
    pub fn finish(&self, totals: &Totals) -> (f64, Vec<f64>) {
        let value = |how: Estimator, (s, c): (f64, f64)| match how {
            Estimator::Joint => s / totals.rows.max(1) as f64,
            Estimator::Conditional => s / c.max(1.0),
        };
        let hows = std::iter::once(self.estimator).chain(
            self.constraints
                .iter()
                .map(|c| c.estimator.unwrap_or(self.estimator)),
        );
        let mut vals = totals.sums.iter().zip(hows).map(|(&p, how)| value(how, p));
        let objective = vals.next().unwrap_or(0.0);
        (objective, vals.collect())
    }
}

/// Running sums `(Σ h·I_K, Σ I_K)` per term over many batches, and `Σ h²·I_K` for the
/// held-out bounds.
#[derive(Clone, Debug, Default)]
pub struct Totals {
    sums: Vec<(f64, f64)>,
    squares: Vec<f64>,
    /// Values per row of each term: 1, or the width of a component term.
    widths: Vec<usize>,
    pointwise: Vec<PointwiseSummary>,
    rows: usize,
}

/// A pointwise constraint over a whole data set.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointwiseSummary {
    /// Samples in its region.
    pub in_region: usize,
    /// Samples with `h > ε`.
    pub violated: usize,
    /// The largest `h` in the region.
    pub max: f64,
}

impl Default for PointwiseSummary {
    fn default() -> Self {
        PointwiseSummary {
            in_region: 0,
            violated: 0,
            max: f64::NEG_INFINITY,
        }
    }
}

impl Totals {
    /// Per pointwise constraint, its summary.
    pub fn pointwise(&self) -> &[PointwiseSummary] {
        &self.pointwise
    }

    /// Rows seen.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Per term (objective first, then each constraint): `(Σ h·I_K, Σ I_K)`; for a
    /// component term `Σ I_K` counts (sample, component) pairs.
    pub fn sums(&self) -> &[(f64, f64)] {
        &self.sums
    }

    /// Per term, the values per row: 1, or the width of a component term.
    pub(crate) fn widths(&self) -> &[usize] {
        &self.widths
    }

    /// Per term, `Σ h²·I_K`: with [`sums`](Self::sums), the spread of the values.
    pub fn squares(&self) -> &[f64] {
        &self.squares
    }

    /// Per term, the share of its values that lie in its region: of the rows, or of the
    /// (row, component) pairs for a component term.
    pub fn fractions_in_region(&self) -> Vec<f64> {
        self.sums
            .iter()
            .zip(&self.widths)
            .map(|(&(_, c), &w)| c / (self.rows.max(1) * w.max(1)) as f64)
            .collect()
    }
}
