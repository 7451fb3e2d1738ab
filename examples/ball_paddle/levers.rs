//! The levers the paper names or implies, tried one at a time on **validation** tasks (a
//! task list of its own, never the Table 1 tasks): amount of data, δ and ε, the
//! estimator, training steps, controller iterations, each changed alone from a baseline
//! of the per-component Eq. 5 at the spec's controller iterations (`--iterations N`
//! overrides them: the study that chose the spec's 200 ran at 100).
//!
//! `cargo run --release --example ball_paddle -- --levers` (after the main run with the same
//! `--out` and `--iterations`, whose data set it reads; 84 minutes of data are collected
//! anew).

use crate::experiments::{self, Settings};
use crate::table;
use crate::variants::{Kind, Reading};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::episodes::{Controller, Failure, Runner};
use lab::ball_paddle::sim::Physics;
use lab::ball_paddle::tasks::Task;
use lab::table::{Spread, spread_cell};
use std::fmt::Write as _;
use std::path::Path;
use suffice::io::write_atomic;
use suffice::prelude::*;

/// Validation tasks and training seeds per lever.
const TASKS: usize = 200;
const SEEDS: usize = 3;

/// One setting tried.
struct Lever {
    name: String,
    reading: Reading,
    problem: Option<ConstrainedProblem>,
    steps: u64,
    iterations: usize,
    data: Data,
}

#[derive(Clone, Copy, PartialEq)]
enum Data {
    Half,
    Full,
    Double,
}

/// Eq. 5 per component with its three knobs.
fn components(delta: f64, epsilon: f64, estimator: Estimator) -> Result<ConstrainedProblem> {
    ConstrainedProblem::builder()
        .objective(
            NormalizedAbsError::new(),
            abs_at_least(Block::Target, delta)?,
        )
        .constraint(
            "small_component_error",
            AbsError,
            abs_below(Block::Target, delta)?,
            epsilon,
        )
        .estimator(estimator)
        .build()
}

fn levers(s: &Settings) -> Result<Vec<Lever>> {
    let base = |name: &str, reading| Lever {
        name: name.into(),
        reading,
        problem: None,
        steps: s.train_steps,
        iterations: s.control_iterations,
        data: Data::Full,
    };
    let iterations = |name: &str, reading, n| Lever {
        iterations: n,
        ..base(name, reading)
    };
    let with = |name: &str, p: ConstrainedProblem| Lever {
        problem: Some(p),
        ..base(name, Reading::Components)
    };
    let c = Estimator::Conditional;
    Ok(vec![
        base("unconstrained", Reading::Unconstrained),
        base("Eq. 5 components", Reading::Components),
        with("ε = 0.05", components(0.1, 0.05, c)?),
        with("ε = 0.2", components(0.1, 0.2, c)?),
        with("δ = 0.05", components(0.05, 0.1, c)?),
        with("δ = 0.2", components(0.2, 0.1, c)?),
        with("joint estimator", components(0.1, 0.1, Estimator::Joint)?),
        Lever {
            steps: 2 * s.train_steps,
            ..base("2× training steps", Reading::Components)
        },
        Lever {
            steps: 2 * s.train_steps,
            ..base("unconstrained, 2× training steps", Reading::Unconstrained)
        },
        Lever {
            steps: 3 * s.train_steps,
            ..base("3× training steps", Reading::Components)
        },
        Lever {
            steps: 3 * s.train_steps,
            ..base("unconstrained, 3× training steps", Reading::Unconstrained)
        },
        iterations("150 controller iterations", Reading::Components, 150),
        iterations("200 controller iterations", Reading::Components, 200),
        iterations("300 controller iterations", Reading::Components, 300),
        iterations(
            "unconstrained, 200 controller iterations",
            Reading::Unconstrained,
            200,
        ),
        iterations("Eq. 5 rows, 200 controller iterations", Reading::Rows, 200),
        Lever {
            data: Data::Half,
            ..base("half the data (21 min)", Reading::Components)
        },
        Lever {
            data: Data::Double,
            ..base("twice the data (84 min)", Reading::Components)
        },
        Lever {
            data: Data::Double,
            ..base("unconstrained, twice the data", Reading::Unconstrained)
        },
    ])
}

/// Runs every lever on the full model and writes `levers.md` to `out`.
// Long on purpose: one lever after another, each a few lines, in the order of the table.
pub fn run(s: &Settings, out: &Path) -> Result<String> {
    let _folder = suffice::io::RunFolder::lock(out)?;
    let physics = Physics::default();
    let (data, _) = Dataset::from_safetensors(out.join("dataset.safetensors"))?;
    let (train_set, _) = data.split(0.1, s.seed)?;
    let half = train_set.subset(&(0..train_set.len() / 2).collect::<Vec<_>>())?;
    eprintln!(
        "collecting {} simulated minutes for the data lever",
        2.0 * s.minutes
    );
    let double = experiments::collect(
        &physics,
        &Settings {
            minutes: 2.0 * s.minutes,
            ..s.clone()
        },
        |_| {},
    )?
    .data
    .split(0.1, s.seed)?
    .0;
    let base = Analytic {
        alpha: physics.restitution,
        roll_error: s.roll_error,
    };
    let tasks = Task::list(TASKS, s.seed ^ 0x7A11D);
    let mut md = format!(
        "| lever (full model, {SEEDS} seeds, {TASKS} validation tasks; baseline Eq. 5 components, {} controller iterations) | failure % | landing error, m | weak rebound | out of reach | steps with λ > {threshold} | constraint value, training data |\n|---|---|---|---|---|---|---|\n",
        s.control_iterations,
        threshold = crate::table1::LAMBDA_THRESHOLD
    );
    let all = levers(s)?;
    let jobs: Vec<(usize, usize)> = (0..all.len())
        .flat_map(|l| (0..SEEDS).map(move |r| (l, r)))
        .collect();
    eprintln!("{} levers × {SEEDS} seeds", all.len());
    let runs = lab::jobs::parallel(&jobs, true, |&(l, r)| {
        let lever = &all[l];
        let solver = suffice::control::ActionSolver::new(
            lab::ball_paddle::controller::control_config(lever.iterations),
        )?;
        let runner = Runner::evaluation(&physics, Controller::Algorithm2(&solver), s.hits);
        let set = match lever.data {
            Data::Half => &half,
            Data::Full => &train_set,
            Data::Double => &double,
        };
        let settings = Settings {
            train_steps: lever.steps,
            progress: false,
            ..s.clone()
        };
        let problem = lever
            .problem
            .clone()
            .unwrap_or_else(|| lever.reading.problem(s));
        let t = experiments::train(
            &lever.name,
            Kind::Full,
            problem.clone(),
            base,
            set,
            &settings,
            experiments::training_seed(s, r),
        )?;
        let value = t
            .constraint_values(&problem, set)?
            .first()
            .map_or(
                f64::NAN,
                |&(v, share)| if share > 0.0 { v } else { f64::NAN },
            );
        let activity = (t.lambda_activity(crate::table1::LAMBDA_THRESHOLD).0, value);
        Ok((runner.run(&t.frozen()?, &tasks)?, activity))
    })?;
    for (lever, seeds) in all.iter().zip(runs.chunks(SEEDS)) {
        let (mut fail, mut err, mut causes) = (Vec::new(), Vec::new(), [0usize; 2]);
        let share: Vec<f64> = seeds.iter().map(|x| x.1.0).collect();
        let value: Vec<f64> = seeds.iter().map(|x| x.1.1).collect();
        for (eps, _) in seeds {
            let row = table::summarise(&lever.name, eps);
            fail.push(100.0 * row.failures as f64 / row.episodes.max(1) as f64);
            err.push(row.mean_error);
            for e in eps {
                if let Some((c, _)) = e.failure {
                    causes[Failure::ALL.iter().position(|&x| x == c).unwrap_or(0)] += 1;
                }
            }
        }
        let cell = |v: &[f64], p: usize| spread_cell(Spread::of(v), p);
        let constrained = lever.reading != Reading::Unconstrained;
        let _ = writeln!(
            md,
            "| {} | {} | {} | {} | {} | {} | {} |",
            lever.name,
            cell(&fail, 1),
            cell(&err, 3),
            causes[0],
            causes[1],
            if constrained {
                cell(&share, 2)
            } else {
                "—".into()
            },
            if constrained {
                cell(&value, 4)
            } else {
                "—".into()
            },
        );
    }
    write_atomic(&out.join("levers.md"), md.as_bytes())?;
    Ok(md)
}
