//! Table 1 as one stage, the same in both controller modes: every model of a list
//! ([`VARIANTS`] for the table) from every training seed, each run on the same tasks, compared with its family's
//! unconstrained model, and how much each constraint acted.

use crate::experiments::{self, Settings, Trained};
use crate::plots;
use crate::table::{self, Comparison, ModelRow, Outcomes};
#[cfg(doc)]
use crate::variants::VARIANTS;
use crate::variants::{Reading, Variant};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::episodes::{Episode, Runner};
use lab::ball_paddle::model::PaddleModel;
use lab::ball_paddle::sim::Physics;
use lab::ball_paddle::tasks::Task;
use lab::table::{Spread, spread_cell};
use std::fmt::Write as _;
use std::path::Path;
use suffice::Result;
use suffice::data::Dataset;
use suffice::io::write_atomic;

/// A step counts as one where the constraint acted when its λ ended above this.
pub const LAMBDA_THRESHOLD: f64 = 0.01;

/// How a constrained training went: does the constraint act?
#[derive(Clone, Debug)]
pub struct Acting {
    /// The model.
    pub name: String,
    /// Per seed, the share of steps that ended with λ > [`LAMBDA_THRESHOLD`].
    pub active_share: Vec<f64>,
    /// Per seed, the final λ.
    pub final_lambda: Vec<f64>,
    /// Per seed, the constraint's value over the training data at the end (`NaN` where
    /// its region holds no row).
    pub value: Vec<f64>,
    /// Per seed, the share of the training rows (or row-component pairs) in its region.
    pub in_region: Vec<f64>,
    /// Per seed, the penalty's share of the gradient at the end of training.
    pub penalty_share: Vec<f64>,
    /// Per seed, its largest share over training.
    pub peak_share: Vec<f64>,
    /// Per seed, `(step, share)` every [`experiments::PROBE_EVERY`] steps.
    pub shares: Vec<Vec<(u64, f64)>>,
    /// Per seed, λ after every step (for the figure).
    pub lambdas: Vec<Vec<f64>>,
}

/// What the stage measured.
pub struct Table1 {
    /// The models trained, in table order.
    pub variants: Vec<Variant>,
    /// The analytic controller's episodes, then each variant's, in that order.
    pub outcomes: Vec<Outcomes>,
    /// `models[v][r]`: variant `v` (in `variants` order), training seed `r`.
    pub models: Vec<Vec<Trained>>,
    /// Each constrained variant against its family's unconstrained one.
    pub comparisons: Vec<Comparison>,
    /// Each constrained variant's constraint activity.
    pub acting: Vec<Acting>,
    /// The table's rows (the analytic controller first).
    pub rows: Vec<ModelRow>,
    /// Which controller decided and how many of its decisions it solved.
    pub controller: String,
}

impl Table1 {
    /// Every seed of `variant`.
    pub fn seeds(&self, variant: Variant) -> Result<Vec<&Trained>> {
        self.variants
            .iter()
            .position(|v| *v == variant)
            .and_then(|i| self.models.get(i))
            .map(|seeds| seeds.iter().collect())
            .ok_or_else(|| {
                suffice::Error::invalid("variant", format!("{} not trained", variant.name()))
            })
    }

    /// Seed 0 of `variant`.
    pub fn model(&self, variant: Variant) -> Result<&Trained> {
        self.seeds(variant)?.first().copied().ok_or_else(|| {
            suffice::Error::invalid("seeds", format!("{} has no seed", variant.name()))
        })
    }
}

/// Trains every one of `variants` from every seed on `train_set` and runs each on
/// `tasks` with `runner`; `base` is the residual models' analytic base. A constrained
/// variant is compared with its family's unconstrained one where the list holds it.
pub fn run(
    variants: &[Variant],
    s: &Settings,
    base: Analytic,
    train_set: &Dataset,
    tasks: &[Task],
    runner: &Runner,
    verbose: bool,
) -> Result<Table1> {
    let analytic_eps = runner.run(&PaddleModel::analytic(base), tasks)?;
    let mut outcomes = vec![Outcomes {
        name: format!("analytic (roll off by {} rad)", s.roll_error),
        per_seed: vec![analytic_eps],
    }];
    // Every (variant, seed) at once: the jobs keep both cores busy to the end.
    let jobs: Vec<(Variant, usize)> = variants
        .iter()
        .flat_map(|&v| (0..s.seeds).map(move |r| (v, r)))
        .collect();
    let runs = lab::jobs::parallel(&jobs, verbose, |&(v, r)| {
        let seed = experiments::training_seed(s, r);
        let t = experiments::train(
            &v.name(),
            v.kind,
            v.reading.problem(s),
            base,
            train_set,
            s,
            seed,
        )?;
        let episodes = runner.run(&t.frozen()?, tasks)?;
        Ok((t, episodes))
    })?;
    let mut runs = runs.into_iter();
    let (mut models, mut acting) = (Vec::new(), Vec::new());
    for &v in variants {
        let (seeds, per_seed): (Vec<Trained>, Vec<Vec<Episode>>) =
            runs.by_ref().take(s.seeds).unzip();
        if v.reading != Reading::Unconstrained {
            acting.push(acting_of(&v, &seeds, train_set, s)?);
        }
        outcomes.push(Outcomes {
            name: v.name(),
            per_seed,
        });
        models.push(seeds);
    }
    let index = |v: Variant| variants.iter().position(|x| *x == v).map(|i| i + 1);
    let comparisons = variants
        .iter()
        .enumerate()
        .filter_map(|(k, v)| {
            let (a, b) = (index(v.baseline()?)?, index(*v)?);
            Some(table::compare(
                &outcomes[a],
                &outcomes[b],
                s.seed + k as u64,
            ))
        })
        .collect();
    let rows = outcomes
        .iter()
        .map(|o| table::model_row(o, tasks))
        .collect();
    let (solved, decisions) = outcomes
        .iter()
        .flat_map(|o| o.per_seed.iter().flatten())
        .fold((0, 0), |(k, n), e| {
            (
                k + e.solved.iter().filter(|x| **x).count(),
                n + e.solved.len(),
            )
        });
    let controller = format!(
        "controller: {}, {} iterations per decision; decisions solved (KKT residual ≤ 1e-6): {solved} of {decisions}\n\n",
        runner.controller.name(),
        s.control_iterations
    );
    Ok(Table1 {
        variants: variants.to_vec(),
        outcomes,
        models,
        comparisons,
        acting,
        rows,
        controller,
    })
}

fn acting_of(v: &Variant, seeds: &[Trained], data: &Dataset, s: &Settings) -> Result<Acting> {
    let problem = v.reading.problem(s);
    let mut a = Acting {
        name: v.name(),
        active_share: Vec::new(),
        final_lambda: Vec::new(),
        value: Vec::new(),
        in_region: Vec::new(),
        penalty_share: Vec::new(),
        peak_share: Vec::new(),
        shares: Vec::new(),
        lambdas: Vec::new(),
    };
    for t in seeds {
        let (share, last) = t.lambda_activity(LAMBDA_THRESHOLD);
        a.active_share.push(share);
        a.final_lambda.push(last);
        let (value, share) = t
            .constraint_values(&problem, data)?
            .first()
            .copied()
            .unwrap_or((f64::NAN, 0.0));
        a.value.push(if share > 0.0 { value } else { f64::NAN });
        a.in_region.push(share);
        a.penalty_share.push(t.shares.last().map_or(0.0, |x| x.1));
        a.peak_share
            .push(t.shares.iter().map(|x| x.1).fold(0.0, f64::max));
        a.shares.push(t.shares.clone());
        a.lambdas.push(t.lambdas());
    }
    Ok(a)
}

/// The constraint activity as Markdown: each cell the spread over seeds.
pub fn acting_markdown(acting: &[Acting]) -> String {
    let mut s = format!(
        "| model | steps with λ > {LAMBDA_THRESHOLD} | final λ | penalty's share of the gradient ‖∇λh‖ / (‖∇l‖ + ‖∇λh‖), largest over training (every {} steps) | the same at the end | share of the training data in the constraint's K | constraint value, training data |\n|---|---|---|---|---|---|---|\n",
        experiments::PROBE_EVERY
    );
    let cell = |v: &[f64], p: usize| spread_cell(Spread::of(v), p);
    for a in acting {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} |",
            a.name,
            cell(&a.active_share, 2),
            cell(&a.final_lambda, 3),
            cell(&a.peak_share, 3),
            cell(&a.penalty_share, 3),
            cell(&a.in_region, 4),
            if a.value.iter().all(|v| v.is_finite()) {
                cell(&a.value, 4)
            } else {
                "— (K empty on some seed's data)".into()
            }
        );
    }
    s
}

/// Writes the stage's tables, episodes, failure causes, seed-0 models and the λ figure
/// to `out`; returns Table 1 as Markdown.
pub fn write(
    t: &Table1,
    out: &Path,
    tasks: &[Task],
    physics: &Physics,
    s: &Settings,
) -> Result<String> {
    for (v, seeds) in t.variants.iter().zip(&t.models) {
        if let Some(first) = seeds.first() {
            crate::pipeline::save_model(out, first, &v.file())?;
        }
    }
    write_atomic(&out.join("table1.csv"), table::rows_csv(&t.rows).as_bytes())?;
    let mut md = t.controller.clone();
    md.push_str(&table::rows_markdown(&t.rows));
    md.push('\n');
    md.push_str(&table::comparisons_markdown(&t.comparisons));
    write_atomic(&out.join("table1.md"), md.as_bytes())?;
    write_atomic(
        &out.join("episodes.csv"),
        table::episodes_csv(&t.outcomes, tasks)?.as_bytes(),
    )?;
    write_atomic(
        &out.join("failures.md"),
        table::failures_markdown(&t.outcomes, physics, s.hits).as_bytes(),
    )?;
    write_atomic(
        &out.join("lambda.md"),
        acting_markdown(&t.acting).as_bytes(),
    )?;
    plots::lambda_activity(&out.join("fig_lambda"), &t.acting, LAMBDA_THRESHOLD)?;
    Ok(md)
}
