//! Real robot data in, end to end: episode logs of a pendulum with joint friction, as a
//! robot would record them (NumPy arrays, LeRobot's names), made into transitions whose
//! label is the residual against a faulty analytic model, and a sufficiently accurate
//! model of that residual trained and evaluated from a TOML spec:
//! `cargo run --release --example episodes -- train constraints/pendulum_episodes.toml`.
mod log;

use suffice::spec::Registry;

fn main() -> std::process::ExitCode {
    // The logs the spec reads: written anew, the same bytes every run.
    if let Err(e) = log::write_logs(&log::folder()) {
        eprintln!("error: {e}");
        return std::process::ExitCode::FAILURE;
    }
    let mut registry = Registry::default();
    registry.register_base("faulty_pendulum", log::FaultyDelta);
    suffice::cli::main_with(registry)
}

#[cfg(test)]
mod tests;
