//! The paper's ball-paddle experiment (Section V), end to end.
//!
//! `cargo run --release --example ball_paddle [-- --quick] [--out DIR]`
//!
//! Settings come from `constraints/ball_paddle.toml` (the learning problem, the solver and
//! an `[experiment]` table); `--quick` shrinks them for tests.
//!
//! 1. collects 42 simulated minutes of impacts with the faulty analytic controller;
//! 2. trains full and residual models, unconstrained (Eq. 1) and constrained (Eq. 5);
//! 3. runs every controller on the same 500 tasks (Table 1);
//! 4. sweeps the analytic model's roll error against a constrained residual model (Fig. 5);
//! 5. writes CSV tables and the figures (PNG and SVG) to one folder.

pub mod analytic;
pub mod controller;
pub mod dual;
pub mod episodes;
pub mod experiments;
pub mod pipeline;
pub mod plots;
pub mod sim;
pub mod tasks;
#[cfg(test)]
mod tests;

use std::path::PathBuf;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> suffice::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let quick = args.iter().any(|a| a == "--quick");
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
    if let Some(bad) = args
        .iter()
        .find(|a| a.starts_with("--") && *a != "--quick" && *a != "--out")
    {
        return Err(suffice::Error::invalid(
            bad.clone(),
            "unknown option; use --quick and --out DIR",
        ));
    }
    let settings = if quick {
        experiments::Settings::quick()
    } else {
        experiments::Settings::full()
    }?;
    let settings = experiments::Settings {
        progress: true,
        ..settings
    };
    let summary = pipeline::run(&settings, &out, true)?;
    println!("{summary}");
    Ok(())
}
