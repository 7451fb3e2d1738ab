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

    /// `(Σ h·I_K, Σ I_K)` over the batch, as scalar tensors (the first differentiable).
    ///
    /// `h` is evaluated only on the rows in `K`, so a function that is undefined outside
    /// its region (a division by a zero label, say) harms neither value nor gradient.
    pub fn sums(&self, prediction: &Tensor, batch: &Batch) -> Result<(Tensor, Tensor)> {
        let mask = self.region.mask(batch)?;
        let n = batch.len();
        if mask.dims() != [n] {
            return Err(self.shape_error("region mask", n, mask.dims()));
        }
        let count = mask.sum_all()?;
        let inside: Vec<u32> = mask
            .ne(0.0)?
            .to_vec1::<u8>()?
            .iter()
            .enumerate()
            .filter(|&(_, &m)| m != 0)
            .map(|(i, _)| i as u32)
            .collect();
        if inside.is_empty() {
            return Ok((
                Tensor::zeros((), prediction.dtype(), prediction.device())?,
                count,
            ));
        }
        let h = if inside.len() == n {
            self.function.eval(prediction, batch)?
        } else {
            let idx = Tensor::from_vec(inside.clone(), inside.len(), prediction.device())?;
            let sub = batch.select(&idx)?;
            self.function
                .eval(&prediction.index_select(&idx, 0)?, &sub)?
        };
        if h.dims() != [inside.len()] {
            return Err(self.shape_error("function", inside.len(), h.dims()));
        }
        Ok((h.sum_all()?, count))
    }

    fn shape_error(&self, what: &str, rows: usize, got: &[usize]) -> Error {
        Error::Shape {
            context: format!(
                "{what} of `{}` on `{}`",
                self.function.describe(),
                self.region.describe()
            ),
            reason: format!("expected one value per row ({rows}), got {got:?}"),
        }
    }
}

/// One named constraint `E[h · I_K] ≤ ε`.
#[derive(Clone)]
pub struct Constraint {
    /// Name, unique within the problem.
    pub name: String,
    /// `h_i` and `K_i`.
    pub term: Term,
    /// The tolerance `ε_i ≥ 0`.
    pub epsilon: f64,
}

/// The estimates on one batch: the objective and each constraint's `E[h_i · I_Ki]`
/// (before `ε_i` is subtracted), all scalar tensors differentiable in the prediction.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// `E[l · I_K0]`.
    pub objective: Tensor,
    /// `E[h_i · I_Ki]` for each constraint, in order.
    pub constraints: Vec<Tensor>,
}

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
            estimator: Estimator::Joint,
        }
    }

    /// A problem from already-checked parts (the spec loader checks them with their
    /// field paths).
    pub(crate) fn from_parts(
        objective: Term,
        constraints: Vec<Constraint>,
        estimator: Estimator,
    ) -> Self {
        ConstrainedProblem {
            objective,
            constraints,
            estimator,
        }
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
        Ok(match self.estimator {
            Estimator::Joint => sum.affine(1.0 / n.max(1) as f64, 0.0)?,
            // An empty region gives 0, not 0/0.
            Estimator::Conditional => sum.div(&count.clamp(1.0, f64::MAX)?)?,
        })
    }

    /// The estimates on one batch.
    pub fn evaluate(&self, prediction: &Tensor, batch: &Batch) -> Result<Evaluation> {
        let n = batch.len();
        let (s, c) = self.objective.sums(prediction, batch)?;
        let objective = self.estimate(s, c, n)?;
        let constraints = self
            .constraints
            .iter()
            .map(|k| {
                let (s, c) = k.term.sums(prediction, batch)?;
                self.estimate(s, c, n)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Evaluation {
            objective,
            constraints,
        })
    }

    /// Adds one batch to running totals, for estimates over a whole data set.
    pub fn accumulate(
        &self,
        prediction: &Tensor,
        batch: &Batch,
        totals: &mut Totals,
    ) -> Result<()> {
        let terms =
            std::iter::once(&self.objective).chain(self.constraints.iter().map(|c| &c.term));
        if totals.sums.is_empty() {
            totals.sums = vec![(0.0, 0.0); 1 + self.constraints.len()];
        }
        for (term, acc) in terms.zip(totals.sums.iter_mut()) {
            let (s, c) = term.sums(&prediction.detach(), batch)?;
            acc.0 += s.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?;
            acc.1 += c.to_dtype(candle_core::DType::F64)?.to_scalar::<f64>()?;
        }
        totals.rows += batch.len();
        Ok(())
    }

    /// Estimates from totals: `(objective, constraint values)`.
    pub fn finish(&self, totals: &Totals) -> (f64, Vec<f64>) {
        let value = |(s, c): (f64, f64)| match self.estimator {
            Estimator::Joint => s / totals.rows.max(1) as f64,
            Estimator::Conditional => s / c.max(1.0),
        };
        let mut vals = totals.sums.iter().map(|&p| value(p));
        let objective = vals.next().unwrap_or(0.0);
        (objective, vals.collect())
    }
}

/// Running sums `(Σ h·I_K, Σ I_K)` per term over many batches.
#[derive(Clone, Debug, Default)]
pub struct Totals {
    sums: Vec<(f64, f64)>,
    rows: usize,
}

impl Totals {
    /// Rows seen.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Per term (objective first, then each constraint): `(Σ h·I_K, Σ I_K)`.
    pub fn sums(&self) -> &[(f64, f64)] {
        &self.sums
    }
}

/// Builder for [`ConstrainedProblem`]; [`ProblemBuilder::build`] validates it.
#[derive(Default)]
pub struct ProblemBuilder {
    objective: Option<Term>,
    constraints: Vec<Constraint>,
    estimator: Estimator,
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
        mut self,
        name: impl Into<String>,
        function: impl SampleFn + 'static,
        region: impl Region + 'static,
        epsilon: f64,
    ) -> Self {
        self.constraints.push(Constraint {
            name: name.into(),
            term: Term::new(function, region),
            epsilon,
        });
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
        let objective = self
            .objective
            .ok_or_else(|| Error::invalid("objective", "a problem needs an objective"))?;
        for (i, c) in self.constraints.iter().enumerate() {
            if c.name.trim().is_empty() {
                return Err(Error::invalid(
                    format!("constraints[{i}].name"),
                    "must not be empty",
                ));
            }
            if self.constraints[..i].iter().any(|d| d.name == c.name) {
                return Err(Error::invalid(
                    format!("constraints[{i}].name"),
                    format!("`{}` is used twice", c.name),
                ));
            }
            if !(c.epsilon.is_finite() && c.epsilon >= 0.0) {
                return Err(Error::invalid(
                    format!("constraints[{i}].epsilon"),
                    format!("`{}`: ε must be finite and ≥ 0, got {}", c.name, c.epsilon),
                ));
            }
        }
        Ok(ConstrainedProblem {
            objective,
            constraints: self.constraints,
            estimator: self.estimator,
        })
    }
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
        write!(f, "{}: E[{:?}] ≤ {}", self.name, self.term, self.epsilon)
    }
}

impl std::fmt::Debug for ConstrainedProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ConstrainedProblem")
            .field("objective", &self.objective)
            .field("constraints", &self.constraints)
            .field("estimator", &self.estimator)
            .finish()
    }
}
