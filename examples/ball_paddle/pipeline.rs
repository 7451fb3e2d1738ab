//! The whole experiment as one function, writing everything to one folder.

use crate::diagnostics::{self, Roughness, SpinStudy};
use crate::experiments::{self, Settings, Trained};
use crate::plots;
use crate::table::{self, Comparison, ModelRow, Row};
use crate::table1::{self, Acting};
use crate::variants::{Kind, Reading, Variant};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::episodes::{Episode, Runner};
use lab::ball_paddle::model::PaddleModel;
use lab::ball_paddle::sim::Physics;
use lab::ball_paddle::tasks::Task;
use lab::stats::{self, Paired};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use suffice::Result;
use suffice::io::write_atomic;

/// One point of the Fig. 5 sweep.
#[derive(Clone, Debug)]
pub struct SweepPoint {
    /// Roll error of the analytic base, rad.
    pub roll_error: f64,
    /// The analytic controller on the sweep tasks.
    pub analytic: Row,
    /// The constrained residual models, all seeds pooled.
    pub residual: Row,
    /// The residual models' mean error per seed.
    pub residual_per_seed: Vec<f64>,
    /// Per task, analytic minus residual (seed-averaged) landing error.
    pub gap: Option<Paired>,
}

/// What the pipeline measured.
pub struct Summary {
    /// Which solver decided, and how many of Table 1's decisions it solved.
    pub controller: String,
    /// Table 1 rows (the analytic controller first).
    pub table: Vec<ModelRow>,
    /// Paired comparisons, constrained against unconstrained.
    pub comparisons: Vec<Comparison>,
    /// Whether each constrained training's constraint acted.
    pub acting: Vec<Acting>,
    /// Fig. 5.
    pub sweep: Vec<SweepPoint>,
    /// The models' landing points and gradients against the simulator's.
    pub roughness: Vec<Roughness>,
    /// What the ball's spin explains of the model error.
    pub spin: SpinStudy,
    /// Samples collected.
    pub samples: usize,
    /// Wall time, s.
    pub seconds: f64,
    /// Where the outputs are.
    pub out: std::path::PathBuf,
}

/// Values side by side; "—" for one that is not a number (a value over an empty region).
fn list(v: &[f64], precision: usize) -> String {
    let s: Vec<String> = v
        .iter()
        .map(|x| match x.is_finite() {
            true => format!("{x:.precision$}"),
            false => "—".into(),
        })
        .collect();
    s.join(", ")
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.controller)?;
        f.write_str(&table::rows_markdown(&self.table))?;
        writeln!(f)?;
        f.write_str(&table::comparisons_markdown(&self.comparisons))?;
        writeln!(f, "\nconstraint activity (per seed):")?;
        for a in &self.acting {
            writeln!(
                f,
                "  {}: steps with λ > {} {}; final λ {}; largest penalty share of the gradient {}; value {}",
                a.name,
                table1::LAMBDA_THRESHOLD,
                list(&a.active_share, 2),
                list(&a.final_lambda, 3),
                list(&a.peak_share, 3),
                list(&a.value, 4)
            )?;
        }
        writeln!(f, "\nroll error sweep (landing error, m):")?;
        for p in &self.sweep {
            writeln!(
                f,
                "  {:.2} rad: analytic {:.3} ± {:.3} ({} failed); residual {:.3} ± {:.3} over seeds {} ({} failed); gap {}",
                p.roll_error,
                p.analytic.mean_error,
                p.analytic.error_sd,
                p.analytic.failures,
                p.residual.mean_error,
                stats::sd(&p.residual_per_seed),
                list(&p.residual_per_seed, 3),
                p.residual.failures,
                p.gap.map_or("—".into(), |g| format!(
                    "{:+.3} ({:+.3} to {:+.3})",
                    g.mean, g.ci.0, g.ci.1
                ))
            )?;
        }
        writeln!(f)?;
        f.write_str(&diagnostics::roughness_markdown(
            &self.roughness,
            ROUGHNESS_PAIRS,
        ))?;
        writeln!(f)?;
        f.write_str(&self.spin.markdown())?;
        writeln!(
            f,
            "{} samples; {:.0} s; outputs in {}",
            self.samples,
            self.seconds,
            self.out.display()
        )
    }
}

/// The roughness rows compared, `(b, a)`: each family's constrained models against its
/// unconstrained one (rows 0 and 1 are the simulator and the analytic model).
const ROUGHNESS_PAIRS: &[(usize, usize)] = &[(3, 2), (4, 2), (6, 5)];

fn stage(verbose: bool, started: &Instant, what: &str) {
    if verbose {
        eprintln!("[{:>6.1}s] {what}", started.elapsed().as_secs_f64());
    }
}

/// Writes a model's weights and training history.
pub fn save_model(out: &Path, t: &Trained, file: &str) -> Result<()> {
    write_atomic(
        &out.join(format!("history_{file}.csv")),
        t.history.to_csv().as_bytes(),
    )?;
    let tmp = out.join(format!(".{file}.safetensors.tmp"));
    t.varmap.save(&tmp)?;
    std::fs::rename(&tmp, out.join(format!("model_{file}.safetensors")))
        .map_err(|e| suffice::Error::io(out, e))
}

/// Runs everything; `verbose` prints progress to stderr.
// Long on purpose: the stages of Section V in the order they run and write, read top to bottom.
pub fn run(s: &Settings, out: &Path, verbose: bool) -> Result<Summary> {
    let started = Instant::now();
    let physics = Physics::default();
    let solver = s.solver()?;
    // Created, checked writable and locked before hours of work: two runs never share it.
    let _folder = suffice::io::RunFolder::lock(out)?;

    stage(
        verbose,
        &started,
        &format!(
            "collecting {} simulated minutes with the faulty analytic model",
            s.minutes
        ),
    );
    let collected = experiments::collect(&physics, s, |p| {
        if verbose {
            eprint!("\r  {:>3.0}%", 100.0 * p);
        }
    })?;
    if verbose {
        eprintln!();
    }
    let (episodes, failures) = (collected.episodes, collected.failures);
    let meta = HashMap::from([
        ("roll_error".to_string(), s.roll_error.to_string()),
        ("minutes".to_string(), s.minutes.to_string()),
        ("episodes".to_string(), episodes.to_string()),
        ("failed_episodes".to_string(), failures.to_string()),
    ]);
    collected
        .data
        .save_safetensors(out.join("dataset.safetensors"), &meta)?;
    write_atomic(
        &out.join("dataset_tasks.csv"),
        collected.tasks_csv.as_bytes(),
    )?;
    // Training reads the file, as a separate training step would.
    let (data, _) = suffice::data::Dataset::from_safetensors(out.join("dataset.safetensors"))?;
    let (train_set, held_out) = data.split(0.1, s.seed)?;
    stage(
        verbose,
        &started,
        &format!(
            "{} samples from {episodes} episodes ({failures} failed)",
            data.len()
        ),
    );

    write_atomic(
        &out.join("labels.md"),
        table::labels_markdown(&data).as_bytes(),
    )?;
    let base = Analytic {
        alpha: physics.restitution,
        roll_error: s.roll_error,
    };
    let tasks = Task::list(s.eval_tasks, s.seed ^ 0x7AB1E);
    let runner = Runner::evaluation(&physics, s.controller(&solver)?, s.hits);
    stage(
        verbose,
        &started,
        &format!(
            "Table 1: the analytic controller, then {} models × {} seeds ({} steps each), each controller on {} tasks",
            crate::variants::VARIANTS.len(),
            s.seeds,
            s.train_steps,
            tasks.len()
        ),
    );
    let t1 = table1::run(
        &crate::variants::VARIANTS,
        s,
        base,
        &train_set,
        &tasks,
        &runner,
        verbose,
    )?;
    table1::write(&t1, out, &tasks, &physics, s)?;
    let model = |k, r| t1.model(Variant::new(k, r));

    // Fig. 3: one task, the faulty analytic model against the constrained residual model.
    let traj_runner = Runner {
        trajectories: true,
        ..runner
    };
    let one = &tasks[..1];
    let residual_components = model(Kind::Residual, Reading::Components)?;
    let traj_analytic = traj_runner.run(&PaddleModel::analytic(base), one)?;
    let traj_residual = traj_runner.run(&residual_components.frozen()?, one)?;

    let sweep = sweep(s, &runner, &physics, &train_set, verbose, &started)?;
    let mut csv = String::from(
        "roll_error,analytic_mean,analytic_sd,analytic_failures,residual_mean,residual_sd,residual_failures,residual_seed_sd,gap_mean,gap_lo,gap_hi,gap_p\n",
    );
    for p in &sweep {
        let gap = p.gap.map_or(",,,".to_string(), |g| {
            format!("{},{},{},{}", g.mean, g.ci.0, g.ci.1, g.p)
        });
        let _ = writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{gap}",
            p.roll_error,
            p.analytic.mean_error,
            p.analytic.error_sd,
            p.analytic.failures,
            p.residual.mean_error,
            p.residual.error_sd,
            p.residual.failures,
            stats::sd(&p.residual_per_seed)
        );
    }
    write_atomic(&out.join("sweep.csv"), csv.as_bytes())?;

    stage(verbose, &started, "gradients along lines in action space");
    let probe: Vec<(String, Vec<&Trained>)> = [
        (Kind::Full, Reading::Unconstrained),
        (Kind::Full, Reading::Rows),
        (Kind::Full, Reading::Components),
        (Kind::Residual, Reading::Unconstrained),
        (Kind::Residual, Reading::Components),
    ]
    .iter()
    .map(|&(k, r)| Ok((Variant::new(k, r).name(), t1.seeds(Variant::new(k, r))?)))
    .collect::<Result<_>>()?;
    let roughness = diagnostics::roughness(&physics, &probe, &base, &held_out, s.seed)?;
    write_atomic(
        &out.join("roughness.md"),
        diagnostics::roughness_markdown(&roughness, ROUGHNESS_PAIRS).as_bytes(),
    )?;
    stage(verbose, &started, "what the ball's spin explains");
    let spin = diagnostics::spin_study(&collected, s)?;
    write_atomic(&out.join("spin.md"), spin.markdown().as_bytes())?;

    stage(verbose, &started, "figures");
    let full_unc = model(Kind::Full, Reading::Unconstrained)?;
    let full_components = model(Kind::Full, Reading::Components)?;
    let errors_unc = full_unc.component_errors(&held_out)?;
    let errors_con = full_components.component_errors(&held_out)?;
    let mut csv = String::from("label_abs,error_unconstrained,error_components\n");
    for ((n, u), (_, c)) in errors_unc.iter().zip(&errors_con) {
        let _ = writeln!(csv, "{n},{u},{c}");
    }
    write_atomic(&out.join("fig4_errors.csv"), csv.as_bytes())?;
    let trajectories: [(&str, &Episode); 2] = [
        ("analytic (0.1 rad off)", &traj_analytic[0]),
        ("constrained residual", &traj_residual[0]),
    ];
    let mut csv = String::from("model,t,x,y,z\n");
    for (name, e) in &trajectories {
        for (t, p) in &e.trajectory {
            let _ = writeln!(csv, "{name},{t},{},{},{}", p.x, p.y, p.z);
        }
    }
    write_atomic(&out.join("fig3_trajectory.csv"), csv.as_bytes())?;
    let eps = |p: &suffice::prelude::ConstrainedProblem| {
        p.constraints().first().map_or(0.0, |c| c.epsilon)
    };
    plots::training_curves(
        &out.join("fig2_training"),
        &full_components.history,
        eps(&s.components),
        "Fig. 2: constrained full model, Eq. 5 per component (scaled)",
    )?;
    plots::training_curves(
        &out.join("fig2_training_rows"),
        &model(Kind::Full, Reading::Rows)?.history,
        eps(&s.problem),
        "Fig. 2 (row reading): K^C is empty, λ stays 0 (scaled)",
    )?;
    plots::trajectory(&out.join("fig3_trajectory"), &trajectories, &one[0])?;
    plots::errors_vs_magnitude(&out.join("fig4_errors"), &errors_unc, &errors_con)?;
    let points: Vec<(f64, Row, Row)> = sweep
        .iter()
        .map(|p| (p.roll_error, p.analytic.clone(), p.residual.clone()))
        .collect();
    plots::sweep(&out.join("fig5_sweep"), &points)?;
    let seconds = started.elapsed().as_secs_f64();
    stage(verbose, &started, "done");
    Ok(Summary {
        controller: t1.controller,
        table: t1.rows,
        comparisons: t1.comparisons,
        acting: t1.acting,
        sweep,
        roughness,
        spin,
        samples: data.len(),
        seconds,
        out: out.to_path_buf(),
    })
}

/// Fig. 5: per roll error, the analytic controller and constrained residual models over
/// every training seed, on the same sweep tasks.
fn sweep(
    s: &Settings,
    runner: &Runner,
    physics: &Physics,
    train_set: &suffice::data::Dataset,
    verbose: bool,
    started: &Instant,
) -> Result<Vec<SweepPoint>> {
    let sweep_tasks = Task::list(s.sweep_tasks, s.seed ^ 0x5EE9);
    stage(
        verbose,
        started,
        &format!(
            "Fig. 5: {} roll errors × {} seeds, {} tasks each",
            s.sweep_errors.len(),
            s.sweep_seeds,
            sweep_tasks.len()
        ),
    );
    let base = |err: f64| Analytic {
        alpha: physics.restitution,
        roll_error: err,
    };
    let jobs: Vec<(f64, usize)> = s
        .sweep_errors
        .iter()
        .flat_map(|&e| (0..s.sweep_seeds).map(move |r| (e, r)))
        .collect();
    let mut runs = lab::jobs::parallel(&jobs, verbose, |&(err, r)| {
        let t = experiments::train(
            "residual",
            Kind::Residual,
            s.components.clone(),
            base(err),
            train_set,
            s,
            experiments::training_seed(s, r),
        )?;
        runner.run(&t.frozen()?, &sweep_tasks)
    })?
    .into_iter();
    let mut points = Vec::new();
    for &err in &s.sweep_errors {
        let analytic_eps = runner.run(&PaddleModel::analytic(base(err)), &sweep_tasks)?;
        let mut pooled = Vec::new();
        let mut per_seed = Vec::new();
        let mut per_task: Vec<Vec<f64>> = vec![Vec::new(); sweep_tasks.len()];
        for eps in runs.by_ref().take(s.sweep_seeds) {
            per_seed.push(table::summarise("residual", &eps).mean_error);
            for (k, e) in eps.iter().enumerate() {
                if !e.failed {
                    per_task[k].push(e.mean_error());
                }
            }
            pooled.extend(eps);
        }
        let gaps: Vec<f64> = analytic_eps
            .iter()
            .zip(&per_task)
            .filter(|(a, r)| !a.failed && !r.is_empty())
            .filter_map(|(a, r)| Some(a.mean_error() - stats::mean(r)?))
            .collect();
        points.push(SweepPoint {
            roll_error: err,
            analytic: table::summarise("analytic", &analytic_eps),
            residual: table::summarise("residual", &pooled),
            residual_per_seed: per_seed,
            gap: stats::paired(&gaps, s.seed ^ err.to_bits()),
        });
    }
    Ok(points)
}
