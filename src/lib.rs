#![doc = include_str!("../README.md")]

#[cfg(feature = "cli")]
pub mod cli;
pub mod collective;
pub mod control;
pub mod data;
pub mod device;
pub mod error;
pub mod function;
pub mod io;
mod kernels;
pub mod model;
pub mod nn;
pub mod ops;
#[cfg(feature = "plot")]
pub mod plot;
pub mod prelude;
pub mod problem;
pub mod region;
pub mod rng;
pub mod run;
pub mod solver;
pub mod spec;
mod transfer;

pub use error::{Error, Result};
pub use problem::evaluate;
