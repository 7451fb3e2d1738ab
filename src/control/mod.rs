//! Control through a learned model: the paper's Algorithm 2, and a second-order solver
//! beside it.
//!
//! - One batch of independent decisions: an [`ActionProblem`] (tensors, gradients by
//!   autograd) or a [`HostActionProblem`] (host slices, gradients given), solved by
//!   [`ActionSolver`]: a gradient (or Adam) step on the action projected onto its bounds,
//!   projected ascent on one multiplier per constraint and row.
//! - Receding-horizon control: a [`HostHorizonProblem`] (the model by its Jacobian or its
//!   products, [`MlpDynamics`], [`JetDynamics`], [`ModuleDynamics`]; the stages by their
//!   [`Expansion`]s, or [`Tracking`] declared by its parts), decided by a [`Policy`]:
//!   [`HorizonPolicy`] (Algorithm 2 over the plan) or [`SqpPolicy`] (SQP to a KKT
//!   tolerance). [`HorizonProblem`] is the same problem on tensors, for any candle model,
//!   through [`HorizonPolicy::decide_autograd`].
//! - Every decision says whether it is solved ([`Status`]: the KKT residual where it
//!   stopped, and why it stopped).

mod action;
mod adam;
mod decision;
mod dynamics;
mod horizon;
mod horizon_host;
mod host;
mod problem;
mod qp;
mod second_order;
mod sqp;
mod status;
mod tracking;
mod warm;

pub use action::{ActionSolver, ActionStep, ControlConfig, input_gradient};
pub use decision::{Decision, HorizonDecision, HostDecision, Policy};
pub use dynamics::{JetDynamics, MlpDynamics, ModuleDynamics};
pub use horizon::{HorizonPolicy, host_lagrangian};
pub use problem::{
    ActionProblem, Expansion, HorizonProblem, HostActionProblem, HostHorizonProblem,
    jacobian_product,
};
pub use sqp::{SqpConfig, SqpPolicy};
pub use status::{Kkt, Outcome, Status};
pub use tracking::{Tracking, TrackingCost};
