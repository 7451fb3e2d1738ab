//! A user's own model, function, region and data, trained and evaluated from a TOML spec
//! by the `suffice` command line: `cargo run --release --example custom_model -- train
//! constraints/cartpole.toml` (then `eval … --checkpoint …`, `check …`).
mod cartpole;

use suffice::spec::Registry;

fn main() -> std::process::ExitCode {
    let mut registry = Registry::default();
    registry
        .register_model("skip_net", cartpole::SkipNet::build)
        .register_function("angle_weighted", cartpole::angle_weighted)
        .register_region("near_goal", cartpole::near_goal)
        .register_generator("cartpole", cartpole::transitions);
    suffice::cli::main_with(registry)
}
