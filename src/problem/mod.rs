//! The declarative constrained learning problem (the paper's Eq. 4):
//!
//! ```text
//! min_θ  E[l(s, a, φ_θ) · I_K0]   s.t.   E[h_i(s, a, φ_θ) · I_Ki] ≤ ε_i,   i = 1..m
//! ```

use crate::data::Batch;
use crate::error::{Error, Result};
use crate::function::{SampleFn, SharedFn};
use crate::region::{Region, SharedRegion};
use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

mod builder;
mod rate;

pub use builder::ProblemBuilder;
pub use rate::{Exceeds, HingeAbove};

/// How `E[h · I_K]` is estimated from a batch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Estimator {
    /// As the paper writes it: the batch mean of `h · I_K` over all rows.
    #[default]
    Joint,
    /// The conditional mean `E[h | K]`: the mean of `h` over the rows in `K`.
    Conditional,
}

/// `h` on the rows of a batch inside a region, and those rows' positions in the batch.
pub type Inside = (Tensor, Vec<u32>);

/// A term's region on one batch: its mask (`None` when it holds every row) and the
/// positions of the rows inside.
pub(crate) struct Membership {
    mask: Option<Tensor>,
    rows: Vec<u32>,
}

/// A per-sample function restricted to a region: `l · I_K0` or `h_i · I_Ki`.
#[derive(Clone)]
pub struct Term {
    /// The per-sample function.
    pub function: SharedFn,
    /// The region it counts on.
    pub region: SharedRegion,
}

impl Term {
    /// A term from a function and a region.
    pub fn new(function: impl SampleFn + 'static, region: impl Region + 'static) -> Self {
        Term {
            function: Arc::new(function),
            region: Arc::new(region),
        }
    }

    /// `h` on the rows of the batch inside `K`, with their positions in the batch and the
    /// number of values that count; `None` for the values when no row is inside.
    ///
    /// `h` is evaluated only on the rows in `K`, so a function that is undefined outside
    /// its region (a division by a zero label, say) harms neither value nor gradient. For
    /// a component region (a `(rows, width)` mask) a row is inside when any of its
    /// components is; the components outside are set to 0 and do not count. A component
    /// function on a row region counts every component of the rows inside. The values are
    /// then `(k,)` for a row function on a row region and `(k, width)` otherwise.
    pub fn inside(&self, prediction: &Tensor, batch: &Batch) -> Result<(Option<Inside>, Tensor)> {
        let member = Self::memberships(&[self], batch)?.pop();
        self.inside_with(prediction, batch, member)
    }

    /// Which rows of `batch` lie in each term's region, the masks of all of them read
    /// back in one transfer (`None` for a region holding every row: nothing to read).
    pub(crate) fn memberships(terms: &[&Term], batch: &Batch) -> Result<Vec<Membership>> {
        let n = batch.len();
        let mut masks = Vec::with_capacity(terms.len());
        let mut flags = Vec::new();
        for term in terms {
            if term.region.is_everywhere() && n > 0 {
                masks.push(None);
                continue;
            }
            let mask = term.region.mask(batch)?;
            let rows = match mask.dims() {
                [r] if *r == n => mask.clone(),
                [r, _] if *r == n => mask.max(1)?,
                got => return Err(term.shape_error("region mask", n, got)),
            };
            flags.push(rows.ne(0.0)?);
            masks.push(Some(mask));
        }
        let read = match flags.len() {
            0 => Vec::new(),
            _ => Tensor::cat(&flags, 0)?.to_vec1::<u8>()?,
        };
        let mut chunks = read.chunks(n.max(1));
        Ok(masks
            .into_iter()
            .map(|mask| {
                let rows = match &mask {
                    None => (0..n as u32).collect(),
                    Some(_) if n == 0 => Vec::new(),
                    Some(_) => chunks
                        .next()
                        .unwrap_or(&[])
                        .iter()
                        .enumerate()
                        .filter(|&(_, &m)| m != 0)
                        .map(|(i, _)| i as u32)
                        .collect(),
                };
                Membership { mask, rows }
            })
            .collect())
    }

    /// [`inside`](Self::inside) with the membership already read.
    pub(crate) fn inside_with(
        &self,
        prediction: &Tensor,
        batch: &Batch,
        member: Option<Membership>,
    ) -> Result<(Option<Inside>, Tensor)> {
        let n = batch.len();
        let Some(Membership { mask, rows: inside }) = member else {
            return Err(Error::invalid("region", "no membership for this term"));
        };
        let Some(mask) = mask else {
            return self.everywhere(prediction, batch);
        };
        let component = mask.rank() == 2;
        if inside.is_empty() {
            return Ok((None, mask.sum_all()?));
        }
        let (h, mask) = if inside.len() == n {
            (self.function.eval(prediction, batch)?, mask)
        } else {
            let idx = Tensor::from_vec(inside.clone(), inside.len(), prediction.device())?;
            let sub = batch.select_known(&inside, &idx)?;
            let h = self
                .function
                .eval(&prediction.index_select(&idx, 0)?, &sub)?;
            (h, mask.index_select(&idx, 0)?)
        };
        let k = inside.len();
        let (values, count) = match (h.dims(), component) {
            ([r], false) if *r == k => (h, mask.sum_all()?),
            ([r, _], false) if *r == k => {
                let count = mask.sum_all()?.affine(h.dim(1)? as f64, 0.0)?;
                (h, count)
            }
            ([r, w], true) if *r == k && [*r, *w] == mask.dims() => {
                // `where_cond`, not a product: a value outside its region may be ±∞.
                let zeros = h.zeros_like()?;
                (mask.ne(0.0)?.where_cond(&h, &zeros)?, mask.sum_all()?)
            }
            ([r], true) if *r == k => {
                return Err(Error::Shape {
                    context: format!(
                        "`{}` on the component region `{}`",
                        self.function.describe(),
                        self.region.describe()
                    ),
                    reason: "a row function (one value per row) on a component region: use a \
                             component function such as AbsError or a row region"
                        .into(),
                });
            }
            (got, _) => {
                return Err(self.shape_error("function", k, got));
            }
        };
        Ok((Some((values, inside)), count))
    }

    /// [`inside`](Self::inside) for a region holding every row: no mask to read back.
    fn everywhere(&self, prediction: &Tensor, batch: &Batch) -> Result<(Option<Inside>, Tensor)> {
        let n = batch.len();
        let h = self.function.eval(prediction, batch)?;
        let count = match h.dims() {
            [r] if *r == n => n,
            [r, w] if *r == n => n * w,
            got => return Err(self.shape_error("function", n, got)),
        };
        let count = crate::transfer::from_host(&[count as f64], (), &h)?;
        Ok((Some((h, (0..n as u32).collect())), count))
    }

    /// `(Σ h·I_K, number of values counted)` over the batch, as scalar tensors (the first
    /// differentiable). For row terms the count is `Σ I_K`; for component terms it counts
    /// (row, component) pairs.
    pub fn sums(&self, prediction: &Tensor, batch: &Batch) -> Result<(Tensor, Tensor)> {
        let member = Self::memberships(&[self], batch)?.pop();
        self.sums_with(prediction, batch, member)
    }

    /// [`sums`](Self::sums) with the membership already read.
    fn sums_with(
        &self,
        prediction: &Tensor,
        batch: &Batch,
        member: Option<Membership>,
    ) -> Result<(Tensor, Tensor)> {
        match self.inside_with(prediction, batch, member)? {
            (Some((h, _)), count) => Ok((h.sum_all()?, count)),
            (None, count) => Ok((
                Tensor::zeros((), prediction.dtype(), prediction.device())?,
                count,
            )),
        }
    }

    fn shape_error(&self, what: &str, rows: usize, got: &[usize]) -> Error {
        Error::Shape {
            context: format!(
                "{what} of `{}` on `{}`",
                self.function.describe(),
                self.region.describe()
            ),
            reason: format!(
                "expected one value per row ({rows}) or per row and component, got {got:?}"
            ),
        }
    }
}

/// One named constraint `E[h · I_K] ≤ ε`.
#[derive(Clone)]
pub struct Constraint {
    /// Name, unique within the problem.
    pub name: String,
    /// `h_i` and `K_i`: the differentiable term the primal step sees.
    pub term: Term,
    /// The tolerance `ε_i ≥ 0`.
    pub epsilon: f64,
    /// `≤ ε` or `= ε`.
    pub sense: crate::solver::Sense,
    /// The term the dual step and the report see, where `term` is a surrogate of it (a
    /// rate constraint's indicator: the proxy-Lagrangian of Cotter et al., 2019).
    pub exact: Option<Term>,
    /// How this constraint's expectation is estimated, if not as the problem's are
    /// (a rate `P(h > τ | K)` is conditional by definition).
    pub estimator: Option<Estimator>,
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
    /// Rows in the whole batch (the estimate divides by it).
    pub rows: usize,
}

/// A pointwise constraint `h(s, a) ≤ ε` for every sample in `K`, with one multiplier per
/// sample (beyond the paper, whose constraints hold in expectation). Same parts as a
/// [`Constraint`]; only the solver treats it differently.
pub type Pointwise = Constraint;

/// A validated constrained learning problem. Build one with [`ConstrainedProblem::builder`].
///
/// ```
/// use suffice::prelude::*;
/// let k = norm_at_least(Block::Target, 0.1)?;
/// let problem = ConstrainedProblem::builder()
///     .objective(NormalizedError::new(), k)
///     .constraint("small", ErrorNorm, k.not(), 0.1)
///     .build()?;
/// assert_eq!(problem.constraints()[0].epsilon, 0.1);
/// // A negative tolerance is refused, naming the field.
/// let bad = ConstrainedProblem::builder()
///     .objective(ErrorNorm, everywhere())
///     .constraint("small", ErrorNorm, k.not(), -1.0)
///     .build();
/// assert!(bad.unwrap_err().to_string().contains("constraints[0].epsilon"));
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone)]
pub struct ConstrainedProblem {
    objective: Term,
    constraints: Vec<Constraint>,
    pointwise: Vec<Pointwise>,
    estimator: Estimator,
}

impl ConstrainedProblem {
    /// Starts a problem.
    pub fn builder() -> ProblemBuilder {
        ProblemBuilder::default()
    }

    /// The problem with no constraints, the paper's Eq. 1: `min E[l · I_K]`.
    pub fn unconstrained(function: impl SampleFn + 'static, region: impl Region + 'static) -> Self {
        ConstrainedProblem {
            objective: Term::new(function, region),
            constraints: Vec::new(),
            pointwise: Vec::new(),
            estimator: Estimator::Joint,
        }
    }

    /// A problem from already-checked parts (the spec loader checks them with their
    /// field paths).
    pub(crate) fn from_parts(
        objective: Term,
        constraints: Vec<Constraint>,
        pointwise: Vec<Pointwise>,
        estimator: Estimator,
    ) -> Self {
        ConstrainedProblem {
            objective,
            constraints,
            pointwise,
            estimator,
        }
    }

    /// The pointwise constraints, in order.
    pub fn pointwise(&self) -> &[Pointwise] {
        &self.pointwise
    }

    /// The objective term.
    pub fn objective(&self) -> &Term {
        &self.objective
    }

    /// The constraints, in order.
    pub fn constraints(&self) -> &[Constraint] {
        &self.constraints
    }

    /// The estimator of expectations.
    pub fn estimator(&self) -> Estimator {
        self.estimator
    }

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
        // In this order: objective, constraints, exact terms, pointwise terms.
        let terms: Vec<&Term> = std::iter::once(&self.objective)
            .chain(self.constraints.iter().map(|k| &k.term))
            .chain(self.constraints.iter().filter_map(|k| k.exact.as_ref()))
            .chain(self.pointwise.iter().map(|p| &p.term))
            .collect();
        let mut members = Term::memberships(&terms, batch)?.into_iter();
        let (s, c) = self
            .objective
            .sums_with(prediction, batch, members.next())?;
        let objective = self.estimate(s, c, n)?;
        let constraints = self
            .constraints
            .iter()
            .map(|k| {
                let how = k.estimator.unwrap_or(self.estimator);
                let (s, c) = k.term.sums_with(prediction, batch, members.next())?;
                Self::estimate_as(how, s, c, n)
            })
            .collect::<Result<Vec<_>>>()?;
        let mut exact_values = Vec::new();
        for k in &self.constraints {
            if let Some(term) = &k.exact {
                let how = k.estimator.unwrap_or(self.estimator);
                let (s, c) = term.sums_with(&prediction.detach(), batch, members.next())?;
                exact_values.push(Self::estimate_as(how, s, c, n)?.flatten_all()?);
            }
        }
        let exact = if exact_values.is_empty() {
            Vec::new()
        } else {
            let mut read = crate::transfer::to_host(&Tensor::cat(&exact_values, 0)?)?.into_iter();
            self.constraints
                .iter()
                .map(|k| k.exact.as_ref().and_then(|_| read.next()))
                .collect()
        };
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
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Evaluation {
            objective,
            constraints,
            stacked: None,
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
        let terms = std::iter::once(&self.objective).chain(
            self.constraints
                .iter()
                .map(|c| c.exact.as_ref().unwrap_or(&c.term)),
        );
        if totals.sums.is_empty() {
            totals.sums = vec![(0.0, 0.0); 1 + self.constraints.len()];
            totals.widths = vec![1; 1 + self.constraints.len()];
        }
        let scalar = |t: Tensor| crate::transfer::scalar(&t);
        for ((term, acc), width) in terms
            .zip(totals.sums.iter_mut())
            .zip(totals.widths.iter_mut())
        {
            let (inside, count) = term.inside(&prediction.detach(), batch)?;
            if let Some((h, _)) = inside {
                acc.0 += scalar(h.sum_all()?)?;
                *width = if h.rank() == 2 { h.dim(1)? } else { 1 };
            }
            acc.1 += scalar(count)?;
        }
        if totals.pointwise.is_empty() {
            totals.pointwise = vec![PointwiseSummary::default(); self.pointwise.len()];
        }
        for (p, acc) in self.pointwise.iter().zip(totals.pointwise.iter_mut()) {
            if let (Some(inside), _) = p.term.inside(&prediction.detach(), batch)? {
                let (h, _) = p.row_values(inside)?;
                for v in crate::transfer::to_host(&h)? {
                    acc.in_region += 1;
                    acc.max = acc.max.max(v);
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

/// Running sums `(Σ h·I_K, Σ I_K)` per term over many batches.
#[derive(Clone, Debug, Default)]
pub struct Totals {
    sums: Vec<(f64, f64)>,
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
