//! The integration tests, one binary: each module was a test file of its own, and each
//! such binary linked the whole crate again (most of a clean test build's own time).

mod common;

mod architecture;
mod attacks;
mod cartpole_bench;
mod certificate;
mod cli;
mod collective;
mod components;
mod contracts;
mod decisions;
mod devices;
mod duality;
mod empty_regions;
mod episode_formats;
mod episodes;
mod episodes_lerobot;
mod fused;
mod fuzz_found;
mod gate;
mod horizon;
mod kill_resume;
mod margin;
mod margin_bench;
mod model;
#[cfg(feature = "mpi")]
mod mpi;
mod nn;
mod pointwise;
mod problem;
mod promises;
mod reliability;
mod resilient;
mod row_file;
mod run;
mod scale;
mod second_order;
mod solver_step;
mod spec;
mod standardize;
mod sweep;
mod toolkit;
mod tracking;
mod training_controls;
mod user_code;
