//! The paper's ball-paddle experiment (Section V), end to end.
//!
//! `cargo run --release --example ball_paddle [-- --quick] [--out DIR]`; then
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

pub mod analytic;
pub mod controller;
pub mod diagnostics;
pub mod dual;
pub mod episodes;
pub mod experiments;
pub mod levers;
pub mod pipeline;
pub mod plots;
pub mod sim;
pub mod stats;
pub mod table;
pub mod tasks;
#[cfg(test)]
mod tests;

use std::path::PathBuf;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> suffice::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
    let study = args.iter().any(|a| a == "--levers");
    let out = args
        .iter()
        .position(|a| a == "--out")
        .and_then(|i| args.get(i + 1))
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(if quick {
                "target/suffice/ball_paddle_quick"
            } else {
                "target/suffice/ball_paddle"
            })
        });
    let known = ["--quick", "--out", "--levers", "--iterations"];
    if let Some(bad) = args
        .iter()
        .find(|a| a.starts_with("--") && !known.contains(&a.as_str()))
    {
        return Err(suffice::Error::invalid(
            bad.clone(),
            "unknown option; use --quick, --levers, --iterations N and --out DIR",
        ));
    }
    let iterations = match args.iter().position(|a| a == "--iterations") {
        None => None,
        Some(i) => Some(
            args.get(i + 1)
                .and_then(|v| v.parse::<usize>().ok())
                .filter(|&n| n > 0)
                .ok_or_else(|| {
                    suffice::Error::invalid("--iterations", "needs a whole number ≥ 1")
                })?,
        ),
    };
    let settings = if quick {
        experiments::Settings::quick()
    } else {
        experiments::Settings::full()
    }?;
    // Jobs run side by side and report as they finish; per-step lines would interleave.
    let settings = experiments::Settings {
        progress: study,
        control_iterations: iterations.unwrap_or(settings.control_iterations),
        ..settings
    };
    if study {
        println!("{}", levers::run(&settings, &out)?);
        return Ok(());
    }
    let summary = pipeline::run(&settings, &out, true)?;
    println!("{summary}");
    Ok(())
}
