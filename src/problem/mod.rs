//! The declarative constrained learning problem (the paper's Eq. 4):
//!
//! ```text
//! min_θ  E[l(s, a, φ_θ) · I_K0]   s.t.   E[h_i(s, a, φ_θ) · I_Ki] ≤ ε_i,   i = 1..m
//! ```

use crate::function::SampleFn;
use crate::region::Region;
use serde::{Deserialize, Serialize};

mod builder;
mod certificate;
mod estimate;
mod feasibility;
mod rate;
mod scores;
mod sense;
mod shard;
mod term;

pub use builder::ProblemBuilder;
pub(crate) use builder::{printable_name, same_name, shown};
pub use certificate::{BoundMethod, Certificate, Confidence, Units, half_width};
pub use estimate::{Evaluation, PointwiseSummary, PointwiseValues, Totals};
pub use feasibility::{Feasibility, MetRule, sig};
pub use rate::{Exceeds, HingeAbove};
pub use scores::{Scores, TermKind, TermScore, Verdict, evaluate, rows_in_regions, scores};
pub use sense::Sense;
pub use term::{Inside, Term};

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
    pub sense: Sense,
    /// The term the dual step and the report see, where `term` is a surrogate of it (a
    /// rate constraint's indicator: the proxy-Lagrangian of Cotter et al., 2019).
    pub exact: Option<Term>,
    /// How this constraint's expectation is estimated, if not as the problem's are
    /// (a rate `P(h > τ | K)` is conditional by definition).
    pub estimator: Option<Estimator>,
    /// When it counts as met, if not by the run's tolerance.
    pub feasibility: Option<Feasibility>,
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

    /// The same problem with another estimator of its expectations (the terms and
    /// tolerances are checked already and do not depend on it).
    ///
    /// ```
    /// use suffice::prelude::*;
    /// let p = ConstrainedProblem::unconstrained(ErrorNorm, everywhere());
    /// assert_eq!(p.estimator(), Estimator::Joint);
    /// let p = p.with_estimator(Estimator::Conditional);
    /// assert_eq!(p.estimator(), Estimator::Conditional);
    /// ```
    pub fn with_estimator(self, estimator: Estimator) -> Self {
        ConstrainedProblem { estimator, ..self }
    }
}
