//! The examples' experiment harness: what `examples/ball_paddle`, `examples/pendulum`,
//! `examples/normalized_error.rs` and `benches/throughput.rs` share. Not published; an
//! experiment copied from an example keeps `lab` as its one helper crate.
//!
//! - [`ball_paddle`], [`pendulum`]: the reference systems (simulators, analytic models,
//!   controllers);
//! - [`train`]: the one training recipe, [`jobs`]: the one seeded job runner;
//! - [`stats`]: intervals and paired tests, [`table`]: cells of result tables;
//! - [`args`]: the command-line flags every experiment has.

pub mod args;
pub mod ball_paddle;
pub mod jobs;
pub mod pendulum;
pub mod stats;
pub mod table;
pub mod train;
