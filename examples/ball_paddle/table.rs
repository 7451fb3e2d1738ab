//! Table 1 over training seeds: per-model rows, paired comparisons on the same tasks, and
//! why episodes failed.

use lab::ball_paddle::episodes::{Episode, Failure};
use lab::ball_paddle::tasks::Task;
use lab::stats::{self, Paired};
use lab::table::{Spread, spread_cell};
use nalgebra::Vector2;
use std::fmt::Write as _;

/// One controller's episodes on the shared tasks, one list per training seed.
pub struct Outcomes {
    /// The model's name.
    pub name: String,
    /// `per_seed[r][t]`: seed `r`, task `t`.
    pub per_seed: Vec<Vec<Episode>>,
}

/// What an episode list gives per seed.
fn failure_pct(e: &[Episode]) -> f64 {
    100.0 * e.iter().filter(|e| e.failed).count() as f64 / e.len().max(1) as f64
}

fn landing_error(e: &[Episode]) -> f64 {
    let ok: Vec<f64> = e
        .iter()
        .filter(|e| !e.failed)
        .map(Episode::mean_error)
        .collect();
    stats::mean(&ok).unwrap_or(f64::NAN)
}

fn time_error(e: &[Episode], tasks: &[Task]) -> f64 {
    let ok: Vec<f64> = e
        .iter()
        .zip(tasks)
        .filter(|(e, _)| !e.failed)
        .map(|(e, t)| e.mean_error_over_time(Vector2::zeros(), t.goal))
        .collect();
    stats::mean(&ok).unwrap_or(f64::NAN)
}

/// One row of Table 1: each figure's spread over the training seeds.
#[derive(Clone, Debug)]
pub struct ModelRow {
    /// The model.
    pub name: String,
    /// Training seeds.
    pub seeds: usize,
    /// Failure rate, %.
    pub failure: Option<Spread>,
    /// Mean landing error of the episodes that did not fail, m.
    pub landing_error: Option<Spread>,
    /// The paper's mean error (distance to the goal averaged over time), m.
    pub time_error: Option<Spread>,
}

/// Table 1's row for one model.
pub fn model_row(o: &Outcomes, tasks: &[Task]) -> ModelRow {
    let per = |f: &dyn Fn(&[Episode]) -> f64| -> Vec<f64> {
        o.per_seed.iter().map(|e| f(e)).collect::<Vec<_>>()
    };
    ModelRow {
        name: o.name.clone(),
        seeds: o.per_seed.len(),
        failure: Spread::of(&per(&failure_pct)),
        landing_error: Spread::of(&per(&landing_error)),
        time_error: Spread::of(&per(&|e| time_error(e, tasks))),
    }
}

/// A constrained model against the unconstrained one of the same kind, on the same tasks.
#[derive(Clone, Debug)]
pub struct Comparison {
    /// `"constrained vs unconstrained"`.
    pub name: String,
    /// Per task, failure indicator averaged over seeds, constrained minus unconstrained,
    /// in percentage points.
    pub failure: Option<Paired>,
    /// McNemar's exact p-value per seed (seed `r` of one against seed `r` of the other:
    /// the same initial weights and batch order).
    pub mcnemar: Vec<f64>,
    /// Per task, the landing error difference averaged over the seeds where both
    /// succeeded, m.
    pub error: Option<Paired>,
    /// The failure difference with the training seed as the unit (seed `r` of one
    /// against seed `r` of the other, each seed's mean over tasks), pp.
    pub failure_seeds: Option<stats::OverSeeds>,
    /// The landing-error difference with the seed as the unit (each seed's mean over the
    /// tasks where both succeeded), m.
    pub error_seeds: Option<stats::OverSeeds>,
}

/// The paired comparison of `b` against `a` (differences are `b − a`).
pub fn compare(a: &Outcomes, b: &Outcomes, seed: u64) -> Comparison {
    let tasks = a.per_seed.first().map_or(0, Vec::len);
    let seeds = a.per_seed.len().min(b.per_seed.len());
    let mut fail_d = Vec::with_capacity(tasks);
    let mut err_d = Vec::new();
    for t in 0..tasks {
        let (mut f, mut e, mut k) = (0.0, 0.0, 0usize);
        for r in 0..seeds {
            let (x, y) = (&a.per_seed[r][t], &b.per_seed[r][t]);
            f += (y.failed as u8 as f64 - x.failed as u8 as f64) * 100.0;
            if !x.failed && !y.failed {
                e += y.mean_error() - x.mean_error();
                k += 1;
            }
        }
        fail_d.push(f / seeds.max(1) as f64);
        if k > 0 {
            err_d.push(e / k as f64);
        }
    }
    let by_seed = |f: &dyn Fn(&Episode, &Episode) -> Option<f64>| -> Vec<Vec<f64>> {
        (0..seeds)
            .map(|r| {
                a.per_seed[r]
                    .iter()
                    .zip(&b.per_seed[r])
                    .filter_map(|(x, y)| f(x, y))
                    .collect()
            })
            .collect()
    };
    let fail_seeds = by_seed(&|x, y| Some((y.failed as u8 as f64 - x.failed as u8 as f64) * 100.0));
    let err_seeds =
        by_seed(&|x, y| (!x.failed && !y.failed).then(|| y.mean_error() - x.mean_error()));
    let mcnemar = (0..seeds)
        .map(|r| {
            let pairs = a.per_seed[r].iter().zip(&b.per_seed[r]);
            let only_a = pairs.clone().filter(|(x, y)| x.failed && !y.failed).count();
            let only_b = pairs.filter(|(x, y)| !x.failed && y.failed).count();
            stats::mcnemar(only_a, only_b)
        })
        .collect();
    Comparison {
        name: format!("{} vs {}", b.name, a.name),
        failure: stats::paired(&fail_d, seed),
        mcnemar,
        error: stats::paired(&err_d, seed ^ 0xE),
        failure_seeds: stats::over_seeds(&fail_seeds, seed ^ 0x5),
        error_seeds: stats::over_seeds(&err_seeds, seed ^ 0x5E),
    }
}

/// Why one model's episodes failed, over all its seeds.
#[derive(Clone, Debug, Default)]
pub struct FailureCauses {
    /// Episodes run.
    pub episodes: usize,
    /// Weak rebounds.
    pub weak: usize,
    /// Out of reach although the model predicted a landing within reach: a model error.
    pub model_error: usize,
    /// Out of reach as the model predicted: the controller's plan sent it there.
    pub planned: usize,
    /// Failures per hit (0-based).
    pub by_hit: Vec<usize>,
    /// Failures whose losing decision was not solved (its KKT residual above tolerance).
    pub unsolved: usize,
    /// Mean ‖φ − f‖ of the model at the hit that lost the ball, m/s (`None`: no failure).
    pub error_at_failure: Option<f64>,
    /// Mean ‖φ − f‖ over every hit of the episodes that did not fail, m/s.
    pub error_elsewhere: Option<f64>,
}

/// Classifies every failure of `o`.
pub fn failures(
    o: &Outcomes,
    physics: &lab::ball_paddle::sim::Physics,
    hits: usize,
) -> FailureCauses {
    let mut c = FailureCauses {
        by_hit: vec![0; hits],
        ..FailureCauses::default()
    };
    let (mut at_fail, mut n_fail, mut rest, mut n_rest) = (0.0, 0usize, 0.0, 0usize);
    let err = |e: &Episode, h: usize| -> Option<f64> {
        Some((e.predicted.get(h)? - e.samples.get(h)?.v_out).norm())
    };
    for e in o.per_seed.iter().flatten() {
        c.episodes += 1;
        let Some((cause, h)) = e.failure else {
            for h in 0..e.samples.len() {
                if let Some(x) = err(e, h) {
                    rest += x;
                    n_rest += 1;
                }
            }
            continue;
        };
        if let Some(slot) = c.by_hit.get_mut(h) {
            *slot += 1;
        }
        c.unsolved += usize::from(e.solved.get(h) == Some(&false));
        if let Some(x) = err(e, h) {
            at_fail += x;
            n_fail += 1;
        }
        match cause {
            Failure::WeakRebound => c.weak += 1,
            Failure::OutOfReach => {
                let at = if h == 0 {
                    Vector2::zeros()
                } else {
                    e.landings
                        .get(h - 1)
                        .copied()
                        .unwrap_or_else(Vector2::zeros)
                };
                let expected = e.predicted.get(h).and_then(|v| physics.lost(at, *v));
                if expected.is_some() {
                    c.planned += 1;
                } else {
                    c.model_error += 1;
                }
            }
        }
    }
    c.error_at_failure = (n_fail > 0).then(|| at_fail / n_fail as f64);
    c.error_elsewhere = (n_rest > 0).then(|| rest / n_rest as f64);
    c
}

/// Table 1 as Markdown.
pub fn rows_markdown(rows: &[ModelRow]) -> String {
    let mut s = String::from(
        "| model | seeds | failure %, mean ± sd (range) | landing error, m | paper's mean error (over time), m |\n|---|---|---|---|---|\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} |",
            r.name,
            r.seeds,
            spread_cell(r.failure, 1),
            spread_cell(r.landing_error, 3),
            spread_cell(r.time_error, 3)
        );
    }
    s
}

/// A p-value at three decimals, or "p < 0.001".
fn p_cell(p: f64) -> String {
    if p < 0.001 {
        "p < 0.001".into()
    } else {
        format!("p = {p:.3}")
    }
}

fn paired_cell(p: Option<Paired>, precision: usize) -> String {
    p.map_or("—".into(), |p| {
        format!(
            "{:+.precision$} ({:+.precision$} to {:+.precision$}), {}",
            p.mean,
            p.ci.0,
            p.ci.1,
            p_cell(p.p)
        )
    })
}

/// A seed-level cell; it names how many seeds it rests on where some had no tasks.
fn seeds_cell(o: Option<stats::OverSeeds>, precision: usize, seeds: usize) -> String {
    o.map_or("— (fewer than two seeds with tasks to compare)".into(), |o| {
        let of = match o.seeds < seeds {
            true => format!(", {} of {seeds} seeds", o.seeds),
            false => String::new(),
        };
        format!(
            "{:+.precision$} (t {:+.precision$} to {:+.precision$}; seed × task {:+.precision$} to {:+.precision$}), {}{of}",
            o.mean,
            o.t_ci.0,
            o.t_ci.1,
            o.boot_ci.0,
            o.boot_ci.1,
            p_cell(o.p)
        )
    })
}

/// Whether an interval excludes zero at p < 0.05.
pub fn verdict(p: Option<Paired>) -> &'static str {
    match p {
        Some(p) if p.p < 0.05 && (p.ci.0 > 0.0 || p.ci.1 < 0.0) => "real",
        Some(_) => "noise",
        None => "—",
    }
}

/// Whether a seed-level comparison excludes zero: "real" when both intervals are clear of
/// it and the exact p is below 0.05; "every seed agrees" when the intervals are clear and
/// p is the smallest `n` seeds allow (2/2ⁿ, 0.0625 for five: too few seeds for 0.05);
/// else "not clear".
pub fn seeds_verdict(o: Option<stats::OverSeeds>) -> &'static str {
    let clear = |(lo, hi): (f64, f64)| lo > 0.0 || hi < 0.0;
    match o {
        Some(o) if clear(o.t_ci) && clear(o.boot_ci) && o.p < 0.05 => "real",
        Some(o)
            if clear(o.t_ci)
                && clear(o.boot_ci)
                && o.p <= 2.0 / (1u64 << o.seeds) as f64 + 1e-12 =>
        {
            "every seed agrees"
        }
        Some(_) => "not clear",
        None => "—",
    }
}

/// The paired comparisons as Markdown.
pub fn comparisons_markdown(c: &[Comparison]) -> String {
    let mut s = String::from(
        "| comparison (b vs a: b − a) | failure, pp, over tasks (95 % CI), sign-flip p | | McNemar p per seed | failure, pp, over seeds (95 % t and seed × task bootstrap CI), exact sign-flip p | landing error, m, over tasks (95 % CI), p | | landing error, m, over seeds | |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for x in c {
        let mc: Vec<String> = x.mcnemar.iter().map(|p| format!("{p:.2}")).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            x.name,
            paired_cell(x.failure, 1),
            verdict(x.failure),
            mc.join(", "),
            seeds_cell(x.failure_seeds, 1, x.mcnemar.len()),
            paired_cell(x.error, 4),
            verdict(x.error),
            seeds_cell(x.error_seeds, 4, x.mcnemar.len()),
            seeds_verdict(x.error_seeds)
        );
    }
    s
}

/// The failure causes as Markdown.
pub fn failures_markdown(
    models: &[Outcomes],
    physics: &lab::ball_paddle::sim::Physics,
    hits: usize,
) -> String {
    let mut s = String::from(
        "| model | episodes | failed | weak rebound | out of reach, model predicted it in reach | out of reach as the model predicted | ‖φ − f‖ at the losing hit, m/s | ‖φ − f‖ at the hits of episodes kept, m/s | losing decision not solved | failures at hit 1, 2, … |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for o in models {
        let c = failures(o, physics, hits);
        let hist: Vec<String> = c.by_hit.iter().map(usize::to_string).collect();
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            o.name,
            c.episodes,
            c.weak + c.model_error + c.planned,
            c.weak,
            c.model_error,
            c.planned,
            c.error_at_failure.map_or("—".into(), |x| format!("{x:.3}")),
            c.error_elsewhere.map_or("—".into(), |x| format!("{x:.3}")),
            c.unsolved,
            hist.join(" ")
        );
    }
    s
}

/// Every episode as CSV (written by the `csv` crate, so a model name's comma is quoted):
/// model, seed, task, failed, cause, hit, errors, obstacle landings.
pub fn episodes_csv(models: &[Outcomes], tasks: &[Task]) -> suffice::Result<String> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let bad = |e: csv::Error| suffice::Error::invalid("episodes.csv", e.to_string());
    w.write_record([
        "model",
        "seed",
        "task",
        "failed",
        "cause",
        "failed_at_hit",
        "landing_error",
        "time_error",
        "obstacle_landings",
    ])
    .map_err(bad)?;
    for o in models {
        for (r, eps) in o.per_seed.iter().enumerate() {
            for (t, (e, task)) in eps.iter().zip(tasks).enumerate() {
                let (cause, hit) = e.failure.map_or(("", String::new()), |(c, h)| {
                    (c.name(), (h + 1).to_string())
                });
                w.write_record([
                    o.name.clone(),
                    r.to_string(),
                    t.to_string(),
                    e.failed.to_string(),
                    cause.to_string(),
                    hit,
                    // A ball lost at its first hit never landed: no error to give.
                    match e.errors.is_empty() {
                        true => String::new(),
                        false => e.mean_error().to_string(),
                    },
                    match e.errors.is_empty() {
                        true => String::new(),
                        false => e
                            .mean_error_over_time(Vector2::zeros(), task.goal)
                            .to_string(),
                    },
                    e.obstacle_landings.to_string(),
                ])
                .map_err(bad)?;
            }
        }
    }
    let bytes = w
        .into_inner()
        .map_err(|e| suffice::Error::invalid("episodes.csv", e.to_string()))?;
    String::from_utf8(bytes).map_err(|e| suffice::Error::invalid("episodes.csv", e.to_string()))
}

/// A CSV field: quoted (RFC 4180) where it holds a comma, a quote or a line break, as
/// the model names do ("full, unconstrained").
fn field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// Table 1 as CSV.
pub fn rows_csv(rows: &[ModelRow]) -> String {
    let mut s = String::from(
        "model,seeds,failure_pct_mean,failure_pct_sd,failure_pct_min,failure_pct_max,landing_error_mean,landing_error_sd,time_error_mean,time_error_sd\n",
    );
    for r in rows {
        let f = |v: Option<Spread>| v.map_or(",".to_string(), |s| format!("{},{}", s.mean, s.sd));
        let range = r
            .failure
            .map_or(",".to_string(), |s| format!("{},{}", s.range.0, s.range.1));
        let failure = f(r.failure);
        let _ = writeln!(
            s,
            "{},{},{failure},{range},{},{}",
            field(&r.name),
            r.seeds,
            f(r.landing_error),
            f(r.time_error)
        );
    }
    s
}

/// How small the labels are: the row reading needs ‖f‖ < δ, the per-component one |f_j| < δ.
pub fn labels_markdown(data: &suffice::data::Dataset) -> String {
    let t = data.table(suffice::data::Block::Target);
    let rows = (0..data.len()).map(|i| t.row(i));
    let norms: Vec<f64> = rows
        .clone()
        .map(|r| r.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt())
        .collect();
    let min = norms.iter().copied().fold(f64::INFINITY, f64::min);
    let max = norms.iter().copied().fold(0.0, f64::max);
    let mut s = format!(
        "{} labels; ‖f‖ from {min:.2} to {max:.2} m/s; rows with ‖f‖ < 0.1: {}\n\n| component | \\|f_j\\| < 0.05 | \\|f_j\\| < 0.1 | \\|f_j\\| < 0.2 | smallest \\|f_j\\|, m/s |\n|---|---|---|---|---|\n",
        data.len(),
        norms.iter().filter(|&&n| n < 0.1).count()
    );
    for (j, name) in t.names().iter().enumerate() {
        let a: Vec<f64> = rows.clone().map(|r| (r[j] as f64).abs()).collect();
        let share =
            |d: f64| 100.0 * a.iter().filter(|&&x| x < d).count() as f64 / a.len().max(1) as f64;
        let _ = writeln!(
            s,
            "| {name} | {:.1} % | {:.1} % | {:.1} % | {:.4} |",
            share(0.05),
            share(0.1),
            share(0.2),
            a.iter().copied().fold(f64::INFINITY, f64::min)
        );
    }
    s
}

/// Episodes pooled into one row (over seeds, for Fig. 5 and the levers).
#[derive(Clone, Debug)]
pub struct Row {
    /// Controller's model.
    pub name: String,
    /// Episodes run.
    pub episodes: usize,
    /// Failed episodes.
    pub failures: usize,
    /// Wilson 95 % interval of the failure rate, in %.
    pub failure_ci: (f64, f64),
    /// Mean landing error over the episodes that did not fail, m.
    pub mean_error: f64,
    /// Half-width of its 95 % interval.
    pub error_ci: f64,
    /// Standard deviation of the per-episode mean error.
    pub error_sd: f64,
}

/// Summarises episodes as a table row.
pub fn summarise(name: &str, episodes: &[Episode]) -> Row {
    let n = episodes.len();
    let failures = episodes.iter().filter(|e| e.failed).count();
    let ok: Vec<f64> = episodes
        .iter()
        .filter(|e| !e.failed)
        .map(Episode::mean_error)
        .collect();
    // No episode kept: no mean error to report (NaN, shown as "—" in tables).
    let mean = stats::mean(&ok).unwrap_or(f64::NAN);
    let sd = if ok.is_empty() {
        f64::NAN
    } else {
        stats::sd(&ok)
    };
    let k = ok.len().max(1) as f64;
    let (lo, hi) = stats::wilson(failures, n);
    Row {
        name: name.to_string(),
        episodes: n,
        failures,
        failure_ci: (100.0 * lo, 100.0 * hi),
        mean_error: mean,
        error_ci: 1.96 * sd / k.sqrt(),
        error_sd: sd,
    }
}
