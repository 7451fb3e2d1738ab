//! The paper's ball-paddle experiment (Section V), end to end.
//!
//! `cargo run --release --example ball_paddle [-- --quick] [--out DIR] [--seeds N]`; then
//! `-- --levers` tries the levers on validation tasks (`levers.rs`); `--iterations N`
//! overrides the spec's controller iterations (collection and evaluation alike);
//! `--controller sqp` evaluates every model with the second-order solver instead of
//! Algorithm 2 (collection, and so the trained models, stay the same); `--mode ours` or
//! `--mode paper` runs one of the two set-ups (default: both, `paper.rs`).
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

pub mod compare;
pub mod diagnostics;
pub mod experiments;
pub mod levers;
pub mod paper;
pub mod pipeline;
pub mod plots;
pub mod table;
pub mod table1;
#[cfg(test)]
mod tests;
pub mod variants;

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
    /// Who decides the paddle's actions in the evaluations: Algorithm 2 (the paper's) or
    /// the second-order solver. Data collection runs Algorithm 2 either way.
    #[arg(long, value_enum, default_value = "algorithm2")]
    controller: ControllerArg,
    /// Which set-up: ours (Eq. 14 with two more constraints, Adam), the paper's (Eq. 14
    /// as written, gradient steps, `paper.rs`, into `paper/` of the output folder), or
    /// both, ours first.
    #[arg(long, value_enum, default_value = "both")]
    mode: Mode,
    /// The paper's controller's step sizes on the analytic model (`paper::step_sizes`),
    /// instead of running anything else.
    #[arg(long)]
    paper_steps: bool,
    /// Compare two finished runs' Table 1 episodes (output folders A and B), model by
    /// model, paired on seeds and tasks, instead of running anything.
    #[arg(long, num_args = 2, value_names = ["A", "B"])]
    compare: Option<Vec<std::path::PathBuf>>,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Mode {
    /// Our controller only.
    Ours,
    /// The paper's controller only.
    Paper,
    /// Both.
    Both,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum ControllerArg {
    /// Algorithm 2, the spec's iterations per decision.
    Algorithm2,
    /// SQP to a KKT residual of 1e-6 through the models' `f64` jets.
    Sqp,
}

fn main() -> suffice::Result<()> {
    let args = Args::parse();
    if let Some([a, b]) = args.compare.as_deref() {
        println!("{}", compare::run(a, b)?);
        return Ok(());
    }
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
        sqp: args.controller == ControllerArg::Sqp,
        ..settings
    };
    if args.paper_steps {
        println!("{}", paper::step_sizes(&settings)?);
        return Ok(());
    }
    if args.levers {
        println!("{}", levers::run(&settings, &out)?);
        return Ok(());
    }
    if args.mode != Mode::Paper {
        let summary = pipeline::run(&settings, &out, true)?;
        println!("{summary}");
    }
    if args.mode != Mode::Ours {
        let dir = out.join("paper");
        std::fs::create_dir_all(&dir).map_err(|e| suffice::Error::io(&dir, e))?;
        println!("{}", paper::run(&settings, &dir, true)?);
    }
    Ok(())
}
