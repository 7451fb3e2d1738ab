//! The paper's normalized-error example (Eq. 5) on generated data, read from specs.
//!
//! Labels span four orders of magnitude, a third of them below δ = 0.1. Three copies of
//! the paper's network are trained from the same seed, each from its spec in
//! `constraints/`: `unconstrained.toml` (Eq. 1, `min E‖φ − f‖`), `normalized_error.toml`
//! (Eq. 5, `min E[‖φ − f‖/‖f‖ · I_K]  s.t.  E[‖φ − f‖ · I_K^C] ≤ ε`, `K = {‖f‖ ≥ δ}`,
//! δ = ε = 0.1) and `normalized_error_tight.toml` (ε = 0.01). The error distribution per
//! label-magnitude bin is printed for all three, on held-out data; then the held-out
//! numbers of every model over five training seeds, since one seed's comparison is not
//! to be trusted on its own.
//!
//! Run: `cargo run --release --example normalized_error [-- --quick] [--steps N] [--repeats N]`
//! (`--seeds N`: the specs' seed and `N − 1` more, as `--repeats N−1`; `--out DIR`).

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[cfg(test)]
mod tests;

use candle_core::Device;
use clap::Parser;
use lab::train::{Fit, Recipe};
use std::path::{Path, PathBuf};
use suffice::prelude::*;
use suffice::spec::schema::DataSpec;
use suffice::spec::{Experiment, Registry};

/// What one run of the example does: three specs, and overrides that make the same
/// pipeline small.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Eq. 1 baseline spec.
    pub unconstrained: PathBuf,
    /// Eq. 5 spec at the paper's ε.
    pub constrained: PathBuf,
    /// Eq. 5 spec at a tenth of it.
    pub tight: PathBuf,
    /// Eq. 5 with its constraint on every sample (beyond the paper).
    pub pointwise: PathBuf,
    /// Eq. 5 with a rate constraint: at most a share of small labels above τ.
    pub rate: PathBuf,
    /// Override of the number of generated samples.
    pub samples: Option<usize>,
    /// Override of the step count.
    pub steps: Option<u64>,
    /// Override of the hidden widths.
    pub hidden: Option<Vec<usize>>,
    /// Override of every spec's training seed (initial weights and batch order); the
    /// data and its split stay as the specs say.
    pub seed: Option<u64>,
    /// Training seeds after the specs' one to repeat the four models with, for the spread
    /// of the held-out numbers (`main` only).
    pub repeats: u64,
    /// Where histories and per-sample errors are written (none when `None`).
    pub out: Option<PathBuf>,
    /// Print progress lines.
    pub verbose: bool,
}

impl Settings {
    /// The example as the specs say.
    pub fn full() -> Self {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("constraints");
        Settings {
            unconstrained: dir.join("unconstrained.toml"),
            constrained: dir.join("normalized_error.toml"),
            tight: dir.join("normalized_error_tight.toml"),
            pointwise: dir.join("normalized_error_pointwise.toml"),
            rate: dir.join("normalized_error_rate.toml"),
            samples: None,
            steps: None,
            hidden: None,
            seed: None,
            repeats: 4,
            out: Some("target/suffice/normalized_error".into()),
            verbose: true,
        }
    }

    /// A small run of the same pipeline, for tests.
    pub fn quick() -> Self {
        Settings {
            samples: Some(4_000),
            steps: Some(800),
            hidden: Some(vec![64, 64]),
            repeats: 0,
            out: None,
            verbose: false,
            ..Self::full()
        }
    }
}

/// The generated data set: `suffice::data::synthetic::multiscale`, labels from 0.003 to 30.
pub fn generate(n: usize, seed: u64) -> Result<Dataset> {
    suffice::data::synthetic::multiscale(n, seed)
}

/// One trained model's numbers.
#[derive(Clone, Debug)]
pub struct Trained {
    /// The tolerance of its constraint, if it has one.
    pub epsilon: Option<f64>,
    /// The training report.
    pub report: Report,
    /// Per held-out sample: `(‖f‖, ‖φ − f‖)`.
    pub errors: Vec<(f64, f64)>,
    /// `E[‖φ − f‖ · I_K^C]` on held-out data: the constraint of Eq. 5.
    pub held_out_constraint: f64,
    /// `E[‖φ − f‖/‖f‖ · I_K]` on held-out data: the objective of Eq. 5.
    pub held_out_objective: f64,
    /// The same on the training data (all of it, not a batch).
    pub train_objective: f64,
    /// The training history.
    pub history: History,
}

/// The example's result.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Trained with Eq. 1.
    pub unconstrained: Trained,
    /// Trained with Eq. 5 at the paper's ε.
    pub constrained: Trained,
    /// Trained with Eq. 5 at a tenth of the paper's ε, where the constraint binds.
    pub tight: Trained,
    /// Trained with the constraint of Eq. 5 on every sample of `K^C`.
    pub pointwise: Trained,
    /// Trained with `P(‖φ − f‖ > 0.1 | K^C) ≤ 0.05`.
    pub rate: Trained,
}

fn train(
    name: &str,
    exp: &Experiment,
    score: &ConstrainedProblem,
    data: (&Dataset, &Dataset),
    s: &Settings,
) -> Result<Trained> {
    let (train, held_out) = data;
    let spec = exp.spec();
    let mut config = exp.mlp_config(train);
    if let Some(h) = &s.hidden {
        config.hidden = h.clone();
    }
    let recipe = Recipe {
        config,
        solver: exp.solver(),
        batch: spec.solver.batch_size,
        steps: s.steps.or(spec.solver.steps).unwrap_or(1000),
        progress: s.verbose.then(|| (10, format!("[{name}]"))),
        log: s
            .out
            .as_ref()
            .map(|o| o.join(format!("history_{name}.csv"))),
        probe: None,
    };
    let seed = s.seed.unwrap_or(spec.solver.seed);
    let Fit {
        learning,
        varmap,
        report,
        history,
        shares: _,
    } = recipe.fit(exp.problem().clone(), train, seed, |net| net)?;
    let pred = learning.predict(held_out)?;
    let target = held_out.table(Block::Target);
    let d = target.dim();
    let errors = (0..held_out.len())
        .map(|i| {
            let f = target.row(i);
            let p = &pred[d * i..d * (i + 1)];
            let norm = f.iter().map(|v| (*v as f64).powi(2)).sum::<f64>().sqrt();
            let err = f
                .iter()
                .zip(p)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                .sqrt();
            (norm, err)
        })
        .collect();
    // Score every model on the Eq. 5 quantities, whatever it was trained for.
    let scorer = ModelLearning::new(
        score.clone(),
        learning.into_model(),
        varmap.all_vars(),
        held_out.clone(),
        1,
        0,
        &Device::Cpu,
    )?;
    let (held_out_objective, c) = scorer.evaluate_on(held_out)?;
    let (train_objective, _) = scorer.evaluate_on(train)?;
    Ok(Trained {
        epsilon: exp
            .problem()
            .constraints()
            .first()
            .map(|c| c.epsilon)
            .or_else(|| exp.problem().pointwise().first().map(|p| p.epsilon)),
        report,
        errors,
        held_out_constraint: c[0],
        held_out_objective,
        train_objective,
        history,
    })
}

/// Loads the specs, makes the data and trains the three models.
pub fn run(s: &Settings) -> Result<Outcome> {
    let registry = Registry::default();
    let unc = Experiment::load(&s.unconstrained, &registry)?;
    let con = Experiment::load(&s.constrained, &registry)?;
    let tight = Experiment::load(&s.tight, &registry)?;
    let (train_set, held_out) = match (s.samples, &con.spec().data) {
        (Some(n), DataSpec::Generated { seed, held_out, .. }) => {
            generate(n, *seed)?.split(*held_out, con.spec().solver.seed)?
        }
        _ => con.load_data()?,
    };
    // Every model is scored on the Eq. 5 quantities of the paper's spec.
    let score = con.problem();
    let data = (&train_set, &held_out);
    let unconstrained = train("unconstrained", &unc, score, data, s)?;
    let constrained = train("constrained", &con, score, data, s)?;
    let tight = train("tight", &tight, score, data, s)?;
    let pw = Experiment::load(&s.pointwise, &registry)?;
    let pointwise = train("pointwise", &pw, score, data, s)?;
    let rate = train(
        "rate",
        &Experiment::load(&s.rate, &registry)?,
        score,
        data,
        s,
    )?;
    if let Some(out) = &s.out {
        let mut csv = String::from(
            "label_norm,error_unconstrained,error_constrained,error_tight,error_pointwise,error_rate\n",
        );
        for i in 0..unconstrained.errors.len() {
            let (n, eu) = unconstrained.errors[i];
            let (ec, et, ep, er) = (
                constrained.errors[i].1,
                tight.errors[i].1,
                pointwise.errors[i].1,
                rate.errors[i].1,
            );
            csv.push_str(&format!("{n},{eu},{ec},{et},{ep},{er}\n"));
        }
        suffice::io::write_atomic(&out.join("held_out_errors.csv"), csv.as_bytes())?;
    }
    Ok(Outcome {
        unconstrained,
        constrained,
        tight,
        pointwise,
        rate,
    })
}

/// Held-out samples with `‖f‖ < δ` and how many of them have `‖φ − f‖ > ε`.
pub fn small_label_violations(errors: &[(f64, f64)], delta: f64, epsilon: f64) -> (usize, usize) {
    let small: Vec<f64> = errors
        .iter()
        .filter(|(n, _)| *n < delta)
        .map(|e| e.1)
        .collect();
    (small.len(), small.iter().filter(|&&e| e > epsilon).count())
}

/// Per label-magnitude decade: `(lower edge, count, mean ‖φ − f‖, mean ‖φ − f‖/‖f‖, 90th pct ‖φ − f‖)`.
pub fn bins(errors: &[(f64, f64)]) -> Vec<(f64, usize, f64, f64, f64)> {
    let mut out = Vec::new();
    for e in -3..2 {
        let lo = 10f64.powi(e);
        let mut errs: Vec<(f64, f64)> = errors
            .iter()
            .filter(|(n, _)| *n >= lo && *n < lo * 10.0)
            .copied()
            .collect();
        if errs.is_empty() {
            continue;
        }
        errs.sort_by(|a, b| a.1.total_cmp(&b.1));
        let k = errs.len() as f64;
        let mean = errs.iter().map(|e| e.1).sum::<f64>() / k;
        let rel = errs.iter().map(|e| e.1 / e.0).sum::<f64>() / k;
        let p90 = errs[((0.9 * k) as usize).min(errs.len() - 1)].1;
        out.push((lo, errs.len(), mean, rel, p90));
    }
    out
}

fn print(o: &Outcome) {
    let eps = |t: &Trained| {
        t.epsilon
            .map_or("Eq. 1".to_string(), |e| format!("Eq. 5, ε = {e}"))
    };
    let models = [
        (
            format!("unconstrained ({})", eps(&o.unconstrained)),
            &o.unconstrained,
            o.unconstrained.epsilon,
        ),
        (eps(&o.constrained), &o.constrained, o.constrained.epsilon),
        (eps(&o.tight), &o.tight, o.tight.epsilon),
        (
            format!("pointwise, ε = {}", o.pointwise.epsilon.unwrap_or(0.0)),
            &o.pointwise,
            o.pointwise.epsilon,
        ),
        (
            format!("rate, ≤ {} above 0.1", o.rate.epsilon.unwrap_or(0.0)),
            &o.rate,
            None,
        ),
    ];
    println!("held-out error per label-magnitude bin; err = ‖φ − f‖, rel = err/‖f‖");
    let mut head = format!("{:>14} {:>5}", "", "");
    let mut cols = format!("{:>14} {:>5}", "‖f‖ in", "n");
    for (name, _, _) in &models {
        head.push_str(&format!(" | {name:>24}"));
        cols.push_str(&format!(" | {:>7} {:>7} {:>8}", "err", "rel", "p90 err"));
    }
    println!("{head}\n{cols}");
    let per_model: Vec<_> = models.iter().map(|(_, t, _)| bins(&t.errors)).collect();
    for (k, b) in per_model[0].iter().enumerate() {
        let mut line = format!("[{:>5.0e}, {:>5.0e}) {:>5}", b.0, b.0 * 10.0, b.1);
        for m in &per_model {
            line.push_str(&format!(
                " | {:>7.4} {:>7.3} {:>8.4}",
                m[k].2, m[k].3, m[k].4
            ));
        }
        println!("{line}");
    }
    for (name, t, eps) in &models {
        let lambda: Vec<String> = t
            .report
            .constraints
            .iter()
            .map(|c| format!("{:.3}", c.lambda))
            .collect();
        println!(
            "{name:>22}: held-out objective E[rel·I_K] = {:.4} (training data {:.4}), constraint E[err·I_K^C] = {:.4}{}, final λ = [{}]",
            t.held_out_objective,
            t.train_objective,
            t.held_out_constraint,
            eps.map_or(String::new(), |e| format!(" (ε = {e})")),
            lambda.join(", ")
        );
    }
}

fn print_violations(o: &Outcome) {
    for (name, t) in [
        ("unconstrained", &o.unconstrained),
        ("Eq. 5", &o.constrained),
        ("Eq. 5 tight", &o.tight),
        ("pointwise", &o.pointwise),
        ("rate", &o.rate),
    ] {
        let (n, v) = small_label_violations(&t.errors, 0.1, 0.1);
        println!("{name:>22}: {v} of {n} held-out labels with ‖f‖ < 0.1 have an error above 0.1");
    }
}

/// One of an outcome's four models.
type Pick = fn(&Outcome) -> &Trained;

/// The four models again from `repeats` further training seeds: per model, the held-out
/// objective and constraint and the small-label violations of every seed (the specs'
/// seed first).
fn spread(s: &Settings, first: &Outcome) -> Result<()> {
    let base = Experiment::load(&s.constrained, &Registry::default())?
        .spec()
        .solver
        .seed;
    let mut all = vec![first.clone()];
    for k in 1..=s.repeats {
        let quiet = Settings {
            seed: Some(base + k),
            out: None,
            verbose: false,
            ..s.clone()
        };
        all.push(run(&quiet)?);
    }
    let stats = |v: Vec<f64>| {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
                (a.min(x), b.max(x))
            });
        format!("{mean:.4} ± {sd:.4} ({lo:.4}–{hi:.4})")
    };
    println!(
        "over {} training seeds ({base}–{}): mean ± sd (min–max)",
        all.len(),
        base + s.repeats
    );
    let pick: [(&str, Pick); 5] = [
        ("unconstrained (Eq. 1)", |o| &o.unconstrained),
        ("Eq. 5, ε = 0.1", |o| &o.constrained),
        ("Eq. 5, ε = 0.01", |o| &o.tight),
        ("pointwise, ε = 0.1", |o| &o.pointwise),
        ("rate, ≤ 5 % above 0.1", |o| &o.rate),
    ];
    for (name, get) in pick {
        let obj = stats(all.iter().map(|o| get(o).held_out_objective).collect());
        let con = stats(all.iter().map(|o| get(o).held_out_constraint).collect());
        let viol: Vec<String> = all
            .iter()
            .map(|o| {
                small_label_violations(&get(o).errors, 0.1, 0.1)
                    .1
                    .to_string()
            })
            .collect();
        let share = stats(all.iter().map(|o| share_above(get(o))).collect());
        println!(
            "{name:>22}: objective {obj}, constraint {con}, share of small labels above 0.1 {share} (counts {})",
            viol.join(" / ")
        );
    }
    // Paired over the seeds (same data, same initial weights): the rate form against
    // the expectation and the pointwise forms.
    for (name, get) in [("Eq. 5, ε = 0.1", pick[1].1), ("pointwise", pick[3].1)] {
        let d_share: Vec<f64> = all
            .iter()
            .map(|o| share_above(&o.rate) - share_above(get(o)))
            .collect();
        let d_obj: Vec<f64> = all
            .iter()
            .map(|o| o.rate.held_out_objective - get(o).held_out_objective)
            .collect();
        let below = d_share.iter().filter(|d| **d < 0.0).count();
        println!(
            "rate − {name}: share {} (lower on {below} of {} seeds), objective {}",
            stats(d_share.clone()),
            d_share.len(),
            stats(d_obj)
        );
    }
    Ok(())
}

/// The share of held-out small labels (`‖f‖ < 0.1`) whose error exceeds 0.1.
pub fn share_above(t: &Trained) -> f64 {
    let (n, v) = small_label_violations(&t.errors, 0.1, 0.1);
    v as f64 / n.max(1) as f64
}

/// The paper's normalized-error example (Eq. 5) on generated data, read from specs.
#[derive(Parser)]
struct Args {
    #[command(flatten)]
    common: lab::args::Common,
    /// Solver steps, instead of the specs'.
    #[arg(long, value_name = "N")]
    steps: Option<u64>,
    /// Training seeds after the specs' one (the spread over seeds).
    #[arg(long, value_name = "N", conflicts_with = "seeds")]
    repeats: Option<u64>,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let s = if args.common.quick {
        Settings {
            verbose: true,
            ..Settings::quick()
        }
    } else {
        Settings::full()
    };
    let repeats = args.repeats.or(args.common.seeds.map(|n| n - 1));
    let s = Settings {
        steps: args.steps.or(s.steps),
        repeats: repeats.unwrap_or(s.repeats),
        out: args.common.out.clone().or(s.out),
        ..s
    };
    let started = std::time::Instant::now();
    let outcome = run(&s)?;
    print(&outcome);
    print_violations(&outcome);
    spread(&s, &outcome)?;
    println!("{:.1}s", started.elapsed().as_secs_f64());
    if let Some(out) = &s.out {
        println!("histories and per-sample errors in {}", out.display());
    }
    Ok(())
}
