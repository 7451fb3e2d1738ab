//! What a user of `suffice` needs in one import.

pub use crate::control::{HostHorizonProblem, Policy};
pub use crate::data::{Batch, Block, Columns, Dataset, Sampler, Table};
pub use crate::error::{Error, Result};
pub use crate::function::{
    AbsError, ErrorNorm, Huber, NormalizedAbsError, NormalizedError, SampleFn, SampleFnExt,
    SquaredError,
};
pub use crate::model::{Activation, Mlp, MlpConfig, Residual};
pub use crate::problem::{
    ConstrainedProblem, Estimator, Evaluation, Feasibility, MetRule, Scores, Verdict, evaluate,
};
pub use crate::region::{
    Region, RegionExt, abs_at_least, abs_below, components, everywhere, half_space, in_box,
    norm_at_least, norm_below,
};
pub use crate::rng::Rng;
pub use crate::solver::{
    DualConfig, DualRule, History, ModelLearning, Observer, ParamGroup, PrimalConfig, PrimalDual,
    PrimalDualConfig, Report, Schedule, StepRecord, StochasticProblem, Trainer, UpdateOrder,
    Validation,
};
