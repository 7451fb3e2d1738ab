//! The second reference system: a pendulum with joint friction and a torque limit, held
//! upright by receding-horizon control (`suffice::control::HorizonPolicy`) through a
//! learned model, unconstrained against sufficiently accurate near upright.
//!
//! `cargo run --release --example pendulum` (`-- --quick` for a small run,
//! `-- --validation` to compare ε values on the validation tasks, `--out DIR`, `--seeds N`).

mod experiment;
mod plot;
#[cfg(test)]
mod tests;

use experiment::Settings;
use std::path::Path;
use suffice::prelude::*;

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Table {
    episodes: usize,
    episode_steps: usize,
    explore: f64,
    seeds: usize,
    tasks: usize,
    validation_tasks: usize,
    task_steps: usize,
    hold_steps: usize,
    hold_angle: f64,
}

/// The settings `constraints/pendulum.toml` gives, and how many validation tasks.
fn settings(path: &Path) -> Result<(Settings, usize)> {
    let exp = suffice::spec::Experiment::load(path, &suffice::spec::Registry::default())?;
    let spec = exp.spec();
    let bad = |m: String| Error::invalid(format!("{}: experiment", path.display()), m);
    let table: Table = toml::Value::Table(
        spec.experiment
            .clone()
            .ok_or_else(|| bad("the spec has no [experiment] table".into()))?,
    )
    .try_into()
    .map_err(|e: toml::de::Error| bad(e.to_string()))?;
    for (name, v) in [
        ("episodes", table.episodes),
        ("episode_steps", table.episode_steps),
        ("seeds", table.seeds),
        ("tasks", table.tasks),
        ("task_steps", table.task_steps),
        ("hold_steps", table.hold_steps),
    ] {
        if v == 0 {
            return Err(bad(format!("{name} must be at least 1")));
        }
    }
    let sane = (0.0..=1.0).contains(&table.explore)
        && table.hold_angle.is_finite()
        && table.hold_angle > 0.0;
    if !sane {
        return Err(bad("explore must be in [0, 1] and hold_angle > 0".into()));
    }
    Ok((
        Settings {
            episodes: table.episodes,
            episode_steps: table.episode_steps,
            explore: table.explore,
            seeds: table.seeds,
            tasks: table.tasks,
            task_steps: table.task_steps,
            hold_steps: table.hold_steps.min(table.task_steps),
            hold_angle: table.hold_angle,
            train_steps: spec.solver.steps.unwrap_or(6000),
            batch: spec.solver.batch_size,
            hidden: spec.model.hidden.clone(),
            seed: spec.solver.seed,
            solver: exp.solver().clone(),
            problem: exp.problem().clone(),
            controller: experiment::Controller::Algorithm2,
        },
        table.validation_tasks,
    ))
}

/// The pendulum held upright through a learned model, unconstrained against
/// sufficiently accurate near upright.
#[derive(clap::Parser)]
struct Args {
    #[command(flatten)]
    common: lab::args::Common,
    /// Compare the candidate problems on the validation tasks instead.
    #[arg(long)]
    validation: bool,
    /// Who decides the torques: Algorithm 2 (the paper's) or the second-order solver.
    #[arg(long, value_enum, default_value = "algorithm2")]
    controller: experiment::Controller,
}

fn main() -> Result<()> {
    let args = <Args as clap::Parser>::parse();
    let out = args.common.out_or("pendulum");
    let spec = Path::new(env!("CARGO_MANIFEST_DIR")).join("constraints/pendulum.toml");
    let (mut s, validation) = settings(&spec)?;
    if args.common.quick {
        s.quick();
    }
    s.seeds = args.common.seeds_or(s.seeds);
    s.controller = args.controller;
    let folder = suffice::io::RunFolder::lock(&out)?;
    let summary = if args.validation {
        experiment::validation(&s, validation.max(1), folder.path())?
    } else {
        experiment::run(&s, folder.path())?
    };
    println!("{summary}");
    Ok(())
}
