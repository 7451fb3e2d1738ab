//! The paper's ball-paddle experiment (Section V), end to end.
//!
//! `cargo run --release --example ball_paddle [-- --quick] [--out DIR] [--seeds N]`; then
//! `-- --levers` tries the levers on validation tasks (`levers.rs`); `--iterations N`
//! overrides the spec's controller iterations (collection and evaluation alike).
//!
//! Settings come from `constraints/ball_paddle.toml` (the learning problem, the solver and
//! an `[experiment]` table); `--quick` shrinks them for tests.
//!
//! 1. collects 42 simulated minutes of impacts with the faulty analytic controller;
//! 2. trains full and residual models, unconstrained (Eq. 1) and constrained (Eq. 5 over
//!    rows, `constraints/ball_paddle.toml`, and per component,
//!    `constraints/ball_paddle_components.toml`), each from several training seeds;
//! 3. runs every controller on the same 500 tasks (Table 1) and compares constrained with
//!    unconstrained models task by task (paired tests), with every failure classified;
//! 4. sweeps the analytic model's roll error against constrained residual models (Fig. 5);
//! 5. probes the models' landing points and slopes along lines in action space against
//!    the simulator, and measures what the ball's spin explains of the model error;
//! 6. writes CSV and Markdown tables and the figures (PNG and SVG) to one folder.

pub mod diagnostics;
pub mod experiments;
pub mod levers;
pub mod pipeline;
pub mod plots;
pub mod table;
#[cfg(test)]
mod tests;

use clap::Parser;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// The paper's ball-paddle experiment (Section V), end to end.
#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: lab::args::Common,
    /// Try the levers on validation tasks instead (`levers.rs`).
    #[arg(long)]
    levers: bool,
    /// Controller iterations per decision, instead of the spec's (collection and
    /// evaluation alike).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    iterations: Option<u64>,
}

fn main() -> suffice::Result<()> {
    let args = Args::parse();
    let out = args.common.out_or("ball_paddle");
    let settings = if args.common.quick {
        experiments::Settings::quick()
    } else {
        experiments::Settings::full()
    }?;
    // Jobs run side by side and report as they finish; per-step lines would interleave.
    let settings = experiments::Settings {
        progress: args.levers,
        control_iterations: args
            .iterations
            .map_or(settings.control_iterations, |n| n as usize),
        seeds: args.common.seeds_or(settings.seeds),
        ..settings
    };
    if args.levers {
        println!("{}", levers::run(&settings, &out)?);
        return Ok(());
    }
    let summary = pipeline::run(&settings, &out, true)?;
    println!("{summary}");
    Ok(())
}
