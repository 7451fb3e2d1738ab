//! The stochastic primal–dual solver (Algorithm 1) and everything around it.
//!
//! - [`problem`]: the [`StochasticProblem`] capability trait and [`ModelLearning`].
//! - [`primal_dual`]: the solver and its step.
//! - [`dual`]: dual update rules (gradient ascent, augmented Lagrangian, nuPI, resilient).
//! - [`feasibility`]: constraint senses (`≤`, `=`) and the tolerance of "met".
//! - [`optim`]: primal optimisers (Adam, SGD).
//! - [`executor`]: the [`Trainer`] that runs a solver with observers and stopping rules.
//! - [`observer`], [`report`]: what a run tells you.

mod adam;
pub mod dual;
pub mod executor;
pub mod feasibility;
mod gap;
pub mod observer;
pub mod optim;
pub mod primal_dual;
pub mod problem;
pub mod report;
mod step;

pub use dual::{
    AugmentedLagrangian, DualConfig, DualRule, GradientAscent, NuPi, RelaxationCost, Resilient,
};
pub use executor::Trainer;
pub use feasibility::{Feasibility, Sense};
pub use observer::{CsvLog, History, Observer, Progress, RunInfo};
pub use optim::{PrimalConfig, PrimalOptimizer};
pub use primal_dual::{PrimalDual, PrimalDualConfig, StepRecord, UpdateOrder};
pub use problem::{ModelLearning, StochasticProblem};
pub use report::{ConstraintReport, GapEstimate, Infeasible, PointwiseReport, Report, StopReason};
