//! The paper's set-up as written: the controller of Eq. 14 with only its own
//! constraints (the tilt limits with multipliers) and plain gradient steps, collecting
//! the data and deciding in the evaluations; the iteration budget chosen on validation
//! tasks where the unconstrained full model fails about as often as the paper's did
//! (20.8 %); then Table 1, and the two headline models again on data collected without
//! exploration noise.
//!
//! `cargo run --release --example ball_paddle -- --mode paper` (the default `both` runs
//! it after our set-up, into `paper/` of the output folder).

use crate::experiments::{self, Settings};
use crate::table;
use crate::table1;
use crate::variants::{self, Kind, Reading, VARIANTS, Variant};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::controller::Constraints;
use lab::ball_paddle::episodes::{Controller, Runner};
use lab::ball_paddle::sim::Physics;
use lab::ball_paddle::tasks::Task;
use lab::table::{Spread, spread_cell};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;
use suffice::io::write_atomic;
use suffice::prelude::*;

/// One candidate budget on the validation tasks.
#[derive(Clone, Debug)]
pub struct Candidate {
    /// Iterations per decision.
    pub iterations: usize,
    /// The unconstrained full model's failure rate per validation seed, %.
    pub failure: Vec<f64>,
    /// Its mean landing error per seed, m (`NaN` where every episode failed).
    pub error: Vec<f64>,
}

/// The budget chosen and the candidates it was chosen from.
#[derive(Clone, Debug)]
pub struct Budget {
    /// Every candidate, in the spec's order.
    pub candidates: Vec<Candidate>,
    /// The chosen iterations per decision.
    pub chosen: usize,
}

impl Budget {
    /// As Markdown.
    pub fn markdown(&self, s: &Settings) -> String {
        let mut md = format!(
            "Iteration budget of the paper's controller, chosen on {} validation tasks (not the Table 1 tasks) as the one where the unconstrained full model's mean failure rate over {} training seeds comes closest to {} %: **{}**.\n\n| iterations per decision | failure %, per seed | failure %, mean ± sd (range) | landing error, m |\n|---|---|---|---|\n",
            s.paper.validation_tasks, s.paper.validation_seeds, s.paper.target_failure, self.chosen
        );
        for c in &self.candidates {
            let per: Vec<String> = c.failure.iter().map(|f| format!("{f:.1}")).collect();
            let errors: Vec<f64> = c.error.iter().copied().filter(|e| e.is_finite()).collect();
            let _ = writeln!(
                md,
                "| {} | {} | {} | {} |",
                c.iterations,
                per.join(", "),
                spread_cell(Spread::of(&c.failure), 1),
                spread_cell(Spread::of(&errors), 3)
            );
        }
        md
    }
}

/// Trains the unconstrained full model from the first validation seeds and runs it on
/// the validation tasks at every candidate budget.
fn choose_budget(s: &Settings, base: Analytic, train: &Dataset, verbose: bool) -> Result<Budget> {
    let physics = Physics::default();
    let tasks = Task::list(s.paper.validation_tasks, s.seed ^ 0xB0D6E7);
    let seeds: Vec<usize> = (0..s.paper.validation_seeds).collect();
    let v = Variant::new(Kind::Full, Reading::Unconstrained);
    let models = lab::jobs::parallel(&seeds, verbose, |&r| {
        let seed = experiments::training_seed(s, r);
        experiments::train(
            &v.name(),
            v.kind,
            v.reading.problem(s),
            base,
            train,
            s,
            seed,
        )
    })?;
    let jobs: Vec<(usize, usize)> = (0..s.paper.iterations.len())
        .flat_map(|b| seeds.iter().map(move |&r| (b, r)))
        .collect();
    let runs = lab::jobs::parallel(&jobs, verbose, |&(b, r)| {
        let solver = s.solver_at(s.paper.iterations[b])?;
        let runner = Runner::evaluation(&physics, Controller::Paper(&solver), s.hits);
        let eps = runner.run(&models[r].frozen()?, &tasks)?;
        let row = table::summarise("validation", &eps);
        Ok((
            100.0 * row.failures as f64 / row.episodes.max(1) as f64,
            row.mean_error,
        ))
    })?;
    let candidates: Vec<Candidate> = s
        .paper
        .iterations
        .iter()
        .zip(runs.chunks(seeds.len().max(1)))
        .map(|(&iterations, per)| Candidate {
            iterations,
            failure: per.iter().map(|x| x.0).collect(),
            error: per.iter().map(|x| x.1).collect(),
        })
        .collect();
    let distance = |c: &Candidate| {
        (lab::stats::mean(&c.failure).unwrap_or(f64::INFINITY) - s.paper.target_failure).abs()
    };
    // The closest; of equally close ones the smallest budget (the list's order breaks ties).
    let chosen = candidates
        .iter()
        .min_by(|a, b| {
            distance(a)
                .total_cmp(&distance(b))
                .then(a.iterations.cmp(&b.iterations))
        })
        .map(|c| c.iterations)
        .ok_or_else(|| Error::invalid("experiment.paper.iterations", "no candidate budget"))?;
    Ok(Budget { candidates, chosen })
}

/// What the labels look like under a data set, on `f` and on the residual `f − f̂`.
fn labels(name: &str, data: &Dataset, base: Analytic) -> Result<String> {
    let residual = variants::residual_labels(data, base)?;
    Ok(format!(
        "### {name}: the label f\n\n{}\n### {name}: the residual label f − f̂ (roll off by {} rad)\n\n{}\n",
        table::labels_markdown(data),
        base.roll_error,
        table::labels_markdown(&residual)
    ))
}

/// Collects a data set with the paper's controller on the faulty analytic model and
/// writes it to `file` in `out`.
fn collect(s: &Settings, out: &Path, file: &str, verbose: bool) -> Result<Dataset> {
    let physics = Physics::default();
    let c = experiments::collect(&physics, s, |p| {
        if verbose {
            eprint!("\r  {:>3.0}%", 100.0 * p);
        }
    })?;
    if verbose {
        eprintln!(
            " {} samples, {} of {} episodes failed",
            c.data.len(),
            c.failures,
            c.episodes
        );
    }
    let meta = HashMap::from([
        ("controller".to_string(), "paper".to_string()),
        ("noise".to_string(), s.noise.to_string()),
        ("episodes".to_string(), c.episodes.to_string()),
        ("failed_episodes".to_string(), c.failures.to_string()),
    ]);
    c.data.save_safetensors(out.join(file), &meta)?;
    Ok(Dataset::from_safetensors(out.join(file))?.0)
}

/// The paper's set-up end to end, into `out`; returns the summary as Markdown.
pub fn run(settings: &Settings, out: &Path, verbose: bool) -> Result<String> {
    let started = std::time::Instant::now();
    let _folder = suffice::io::RunFolder::lock(out)?;
    let say = |what: &str| {
        if verbose {
            eprintln!("[paper {:>6.1}s] {what}", started.elapsed().as_secs_f64());
        }
    };
    let mut s = Settings {
        constraints: Constraints::Paper,
        sqp: false,
        ..settings.clone()
    };
    let physics = Physics::default();
    let base = Analytic {
        alpha: physics.restitution,
        roll_error: s.roll_error,
    };
    say("collecting with the paper's controller (exploration noise as ours)");
    let data = collect(&s, out, "dataset.safetensors", verbose)?;
    say("collecting again without exploration noise");
    let quiet = Settings {
        noise: false,
        ..s.clone()
    };
    let data_quiet = collect(&quiet, out, "dataset_noiseless.safetensors", verbose)?;
    let mut labels_md = labels("with exploration noise", &data, base)?;
    labels_md.push_str(&labels("without exploration noise", &data_quiet, base)?);
    write_atomic(&out.join("labels.md"), labels_md.as_bytes())?;

    let (train_set, _) = data.split(0.1, s.seed)?;
    say("choosing the iteration budget on validation tasks");
    let budget = choose_budget(&s, base, &train_set, verbose)?;
    write_atomic(&out.join("budget.md"), budget.markdown(&s).as_bytes())?;
    s.control_iterations = budget.chosen;

    let tasks = Task::list(s.eval_tasks, s.seed ^ 0x7AB1E);
    let solver = s.solver()?;
    let runner = Runner::evaluation(&physics, s.controller(&solver)?, s.hits);
    say(&format!(
        "Table 1: {} models × {} seeds at {} iterations, each on {} tasks",
        VARIANTS.len(),
        s.seeds,
        s.control_iterations,
        tasks.len()
    ));
    let t1 = table1::run(&VARIANTS, &s, base, &train_set, &tasks, &runner, verbose)?;
    let table_md = table1::write(&t1, out, &tasks, &physics, &s)?;

    say("Eq. 1 and Eq. 5 per component on the data without exploration noise");
    let quiet_out = out.join("noiseless");
    std::fs::create_dir_all(&quiet_out).map_err(|e| Error::io(&quiet_out, e))?;
    let (quiet_train, _) = data_quiet.split(0.1, s.seed)?;
    let pair = [
        Variant::new(Kind::Full, Reading::Unconstrained),
        Variant::new(Kind::Full, Reading::Components),
    ];
    let few = Settings {
        seeds: s.paper.noiseless_seeds,
        ..s.clone()
    };
    let t_quiet = table1::run(&pair, &few, base, &quiet_train, &tasks, &runner, verbose)?;
    let quiet_md = table1::write(&t_quiet, &quiet_out, &tasks, &physics, &s)?;
    let seconds = started.elapsed().as_secs_f64();
    let mut md = format!(
        "# The paper's set-up: {}\n\n{} samples with exploration noise, {} without.\n\n",
        Constraints::Paper.name(),
        data.len(),
        data_quiet.len()
    );
    md.push_str(&budget.markdown(&s));
    md.push_str("\n## Table 1\n\n");
    md.push_str(&table_md);
    md.push_str("\n## Constraint activity\n\n");
    md.push_str(&table1::acting_markdown(&t1.acting));
    md.push_str("\n## Without exploration noise (data and models)\n\n");
    md.push_str(&quiet_md);
    let _ = writeln!(md, "\n{seconds:.0} s; outputs in {}", out.display());
    write_atomic(&out.join("summary.md"), md.as_bytes())?;
    say("done");
    Ok(md)
}

/// The look at the paper's controller's step sizes that chose `[experiment.paper]`'s
/// `lr` and `dual_lr`: the analytic model (exact roll and the faulty one), no learned
/// model, on 200 tasks of their own, each pair at several budgets.
/// `cargo run --release --example ball_paddle -- --paper-steps`.
pub fn step_sizes(s: &Settings) -> Result<String> {
    let physics = Physics::default();
    let tasks = Task::list(200, s.seed ^ 0x57E95);
    let grid: Vec<(f64, f64, f64, usize)> = [0.0, s.roll_error]
        .into_iter()
        .flat_map(|roll| {
            [0.001, 0.002, 0.005, 0.01, 0.02]
                .into_iter()
                .flat_map(move |lr| {
                    [0.5, 2.0].into_iter().flat_map(move |dual| {
                        [25, 50, 100, 200]
                            .into_iter()
                            .map(move |it| (roll, lr, dual, it))
                    })
                })
        })
        .collect();
    let rows = lab::jobs::parallel(&grid, true, |&(roll, lr, dual, it)| {
        let solver = suffice::control::ActionSolver::new(
            lab::ball_paddle::controller::paper_config(it, lr, dual),
        )?;
        let runner = Runner::evaluation(&physics, Controller::Paper(&solver), s.hits);
        let model = lab::ball_paddle::model::PaddleModel::analytic(Analytic {
            alpha: physics.restitution,
            roll_error: roll,
        });
        Ok(table::summarise("analytic", &runner.run(&model, &tasks)?))
    })?;
    let mut md = String::from(
        "| analytic roll error, rad | lr | dual lr | iterations | failed of 200 | landing error, m |\n|---|---|---|---|---|---|\n",
    );
    for ((roll, lr, dual, it), r) in grid.iter().zip(&rows) {
        let err = if r.mean_error.is_finite() {
            format!("{:.3}", r.mean_error)
        } else {
            "—".into()
        };
        let _ = writeln!(
            md,
            "| {roll} | {lr} | {dual} | {it} | {} | {err} |",
            r.failures
        );
    }
    Ok(md)
}
