//! The stochastic primal–dual solver (Algorithm 1) and everything around it.
//!
//! Every type has one path, `suffice::solver::X`; the files hold one concept each:
//! `problem.rs` (the [`StochasticProblem`] capability trait and [`ModelLearning`]),
//! `primal_dual.rs` (the solver and its settings), `step.rs` (one step), `state.rs`
//! ([`SolverState`]), `dual.rs` (dual rules),
//! `optim.rs` (Adam, SGD), `executor.rs` (the [`Trainer`]), `observer.rs`, `report.rs`
//! (what a run tells you) and [`checkpoint`] (the state on disk).

pub mod checkpoint;
mod dual;
mod executor;
mod gap;
mod observer;
mod optim;
mod primal_dual;
mod problem;
mod report;
mod schedule;
mod state;
mod step;
mod validation;

pub use crate::problem::{Feasibility, MetRule, sig};
pub use dual::{
    AugmentedLagrangian, DualConfig, DualRule, GradientAscent, NuPi, RelativeAscent,
    RelaxationCost, Resilient,
};
pub use executor::{Convergence, Trainer};
pub use observer::{CsvLog, History, Observer, Progress, RunInfo};
pub use optim::{Controls, PrimalConfig, PrimalOptimizer};
pub(crate) use primal_dual::default_pointwise_lr;
pub use primal_dual::{PrimalDual, PrimalDualConfig, StepRecord, UpdateOrder};
pub use problem::{ModelLearning, ModelLearningBuilder, StochasticProblem};
pub use report::{
    ConstraintReport, FAR_ABOVE, GapEstimate, Infeasible, PointwiseReport, Report, StopReason,
};
pub use schedule::{ParamGroup, Schedule};
pub use state::SolverState;
pub use validation::{Best, Margins, Validation, ValidationReport, ValidationState};
