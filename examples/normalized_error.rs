//! The paper's normalized-error example (Eq. 5) on generated data.
//!
//! Labels span four orders of magnitude, a third of them below δ = 0.1. Two copies of the
//! paper's network are trained from the same seed: one unconstrained (Eq. 1,
//! `min E‖φ − f‖`), one sufficiently accurate (Eq. 5,
//! `min E[‖φ − f‖/‖f‖ · I_K]  s.t.  E[‖φ − f‖ · I_K^C] ≤ ε`, `K = {‖f‖ ≥ δ}`, δ = ε = 0.1).
//! The error distribution per label-magnitude bin is printed for both, on held-out data.
//!
//! Run: `cargo run --release --example normalized_error [-- --quick]`

use candle_core::Device;
use candle_nn::VarMap;
use std::f64::consts::PI;
use suffice::prelude::*;
use suffice::solver::{CsvLog, Progress};

/// What one run of the example does.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Samples generated (a fifth are held out).
    pub samples: usize,
    /// Solver steps per model.
    pub steps: u64,
    /// Mini-batch size.
    pub batch: usize,
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// δ of `K = {‖f‖ ≥ δ}`.
    pub delta: f64,
    /// ε of the constraint.
    pub epsilon: f64,
    /// Dual step size.
    pub dual_lr: f64,
    /// Seed of data, initialisation and batches.
    pub seed: u64,
    /// Where histories and per-sample errors are written (none when `None`).
    pub out: Option<std::path::PathBuf>,
    /// Print progress lines.
    pub verbose: bool,
}

impl Settings {
    /// The example as documented.
    pub fn full() -> Self {
        Settings {
            samples: 20_000,
            steps: 6_000,
            batch: 256,
            hidden: vec![128, 128],
            delta: 0.1,
            epsilon: 0.1,
            dual_lr: 0.05,
            seed: 7,
            out: Some("target/suffice/normalized_error".into()),
            verbose: true,
        }
    }

    /// A small run of the same pipeline, for tests.
    pub fn quick() -> Self {
        Settings {
            samples: 4_000,
            steps: 800,
            hidden: vec![64, 64],
            out: None,
            verbose: false,
            ..Self::full()
        }
    }
}

/// `f(s, a)`: a smooth 3-vector whose norm is `10^(1.5 s0 + 0.5 a − 0.5)`, from 0.003 to 30.
pub fn truth(s: [f64; 2], a: f64) -> [f32; 3] {
    let magnitude = 10f64.powf(1.5 * s[0] + 0.5 * a - 0.5);
    let d = [
        (PI * s[1]).cos() + 0.5 * a,
        (PI * s[1]).sin() - 0.3 * s[0],
        0.8 * a * s[0] + 0.2,
    ];
    let n = d.iter().map(|v| v * v).sum::<f64>().sqrt();
    [
        (magnitude * d[0] / n) as f32,
        (magnitude * d[1] / n) as f32,
        (magnitude * d[2] / n) as f32,
    ]
}

/// The generated data set: states in `[−1, 1]²`, actions in `[−1, 1]`.
pub fn generate(n: usize, seed: u64) -> Result<Dataset> {
    let mut rng = Rng::seed_from(seed);
    let (mut s, mut a, mut f) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for _ in 0..n {
        let st = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)];
        let ac = rng.uniform(-1.0, 1.0);
        s.push([st[0] as f32, st[1] as f32]);
        a.push([ac as f32]);
        f.push(truth(st, ac));
    }
    Dataset::from_rows(&s, &a, &f)
}

/// The sufficiently accurate problem of Eq. 5.
pub fn eq5(delta: f64, epsilon: f64) -> Result<ConstrainedProblem> {
    let k = norm_at_least(Block::Target, delta)?;
    ConstrainedProblem::builder()
        .objective(NormalizedError::new(), k)
        .constraint("small_label_error", ErrorNorm, k.not(), epsilon)
        .build()
}

/// One trained model's numbers.
#[derive(Clone, Debug)]
pub struct Trained {
    /// The training report.
    pub report: Report,
    /// Per held-out sample: `(‖f‖, ‖φ − f‖)`.
    pub errors: Vec<(f64, f64)>,
    /// `E[‖φ − f‖ · I_K^C]` on held-out data: the constraint of Eq. 5.
    pub held_out_constraint: f64,
    /// `E[‖φ − f‖/‖f‖ · I_K]` on held-out data: the objective of Eq. 5.
    pub held_out_objective: f64,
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
}

fn train(
    name: &str,
    problem: ConstrainedProblem,
    train: &Dataset,
    held_out: &Dataset,
    s: &Settings,
) -> Result<Trained> {
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let cfg = MlpConfig {
        input: 3,
        hidden: s.hidden.clone(),
        output: 3,
        activation: Activation::Prelu,
    };
    let model = Mlp::seeded(&cfg, &varmap, "net", s.seed, &dev)?;
    let mut learning = ModelLearning::new(
        problem,
        model,
        varmap.all_vars(),
        train.clone(),
        s.batch,
        s.seed,
        &dev,
    )?;
    let mut solver = PrimalDualConfig {
        primal: PrimalConfig::adam(1e-3),
        dual: DualConfig::GradientAscent { lr: s.dual_lr },
        ..Default::default()
    }
    .build()?;
    let mut history = History::default();
    let mut progress = Progress::every(s.steps.div_ceil(10).max(1), format!("[{name}]"));
    let mut trainer = Trainer::new(&mut learning, &mut solver)
        .max_steps(s.steps)
        .observe(&mut history);
    if s.verbose {
        trainer = trainer.observe(&mut progress);
    }
    let mut log = s
        .out
        .as_ref()
        .map(|o| CsvLog::new(o.join(format!("history_{name}.csv"))));
    if let Some(log) = log.as_mut() {
        trainer = trainer.observe(log);
    }
    let report = trainer.run()?;

    let pred = learning.predict(held_out)?;
    let target = held_out.table(Block::Target);
    let errors = (0..held_out.len())
        .map(|i| {
            let f = target.row(i);
            let p = &pred[3 * i..3 * i + 3];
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
        eq5(s.delta, s.epsilon)?,
        learning.into_model(),
        varmap.all_vars(),
        held_out.clone(),
        s.batch,
        0,
        &dev,
    )?;
    let (held_out_objective, c) = scorer.evaluate_on(held_out)?;
    Ok(Trained {
        report,
        errors,
        held_out_constraint: c[0],
        held_out_objective,
        history,
    })
}

/// Generates the data and trains both models.
pub fn run(s: &Settings) -> Result<Outcome> {
    let data = generate(s.samples, s.seed)?;
    let (train_set, held_out) = data.split(0.2, s.seed)?;
    let unconstrained = train(
        "unconstrained",
        ConstrainedProblem::unconstrained(ErrorNorm, everywhere()),
        &train_set,
        &held_out,
        s,
    )?;
    let constrained = train(
        "constrained",
        eq5(s.delta, s.epsilon)?,
        &train_set,
        &held_out,
        s,
    )?;
    let tight = train(
        "tight",
        eq5(s.delta, s.epsilon / 10.0)?,
        &train_set,
        &held_out,
        s,
    )?;
    if let Some(out) = &s.out {
        let mut csv =
            String::from("label_norm,error_unconstrained,error_constrained,error_tight\n");
        for (((n, eu), (_, ec)), (_, et)) in unconstrained
            .errors
            .iter()
            .zip(&constrained.errors)
            .zip(&tight.errors)
        {
            csv.push_str(&format!("{n},{eu},{ec},{et}\n"));
        }
        suffice::io::write_atomic(&out.join("held_out_errors.csv"), csv.as_bytes())?;
    }
    Ok(Outcome {
        unconstrained,
        constrained,
        tight,
    })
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

fn print(o: &Outcome, s: &Settings) {
    let models = [
        ("unconstrained (Eq. 1)".to_string(), &o.unconstrained, None),
        (
            format!("Eq. 5, ε = {}", s.epsilon),
            &o.constrained,
            Some(s.epsilon),
        ),
        (
            format!("Eq. 5, ε = {}", s.epsilon / 10.0),
            &o.tight,
            Some(s.epsilon / 10.0),
        ),
    ];
    println!(
        "held-out error per label-magnitude bin (δ = {}); err = ‖φ − f‖, rel = err/‖f‖",
        s.delta
    );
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
            "{name:>22}: held-out objective E[rel·I_K] = {:.4}, constraint E[err·I_K^C] = {:.4}{}, final λ = [{}]",
            t.held_out_objective,
            t.held_out_constraint,
            eps.map_or(String::new(), |e| format!(" (ε = {e})")),
            lambda.join(", ")
        );
    }
}

fn main() -> Result<()> {
    let quick = std::env::args().any(|a| a == "--quick");
    let s = if quick {
        Settings {
            verbose: true,
            ..Settings::quick()
        }
    } else {
        Settings::full()
    };
    let started = std::time::Instant::now();
    let outcome = run(&s)?;
    print(&outcome, &s);
    println!("{:.1}s", started.elapsed().as_secs_f64());
    if let Some(out) = &s.out {
        println!("histories and per-sample errors in {}", out.display());
    }
    Ok(())
}
