//! A user's own model, function, region and data, trained and evaluated from a TOML spec
//! by the `suffice` command line: `cargo run --release --example custom_model -- train
//! constraints/cartpole.toml` (then `eval … --checkpoint …`, `check …`).
mod cartpole;
#[cfg(test)]
mod tests;

use suffice::spec::Registry;

/// The names `constraints/cartpole.toml` uses.
fn registry() -> Registry {
    let mut r = Registry::default();
    r.register_model("skip_net", cartpole::SkipNet::build)
        .register_function("angle_weighted", cartpole::angle_weighted)
        .register_region("near_goal", cartpole::near_goal)
        .register_generator("cartpole", cartpole::transitions);
    r
}

fn main() -> std::process::ExitCode {
    suffice::cli::main_with(registry())
}
