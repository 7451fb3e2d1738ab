//! The second reference system: a pendulum with joint friction and a torque limit, and
//! its receding-horizon controller.

pub mod fit;
pub mod mpc;
pub mod system;
