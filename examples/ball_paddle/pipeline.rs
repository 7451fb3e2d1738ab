//! The whole experiment as one function, writing everything to one folder.

use crate::analytic::Analytic;
use crate::episodes::{Episode, Runner};
use crate::experiments::{self, Kind, Row, Settings, Trained};
use crate::plots;
use crate::sim::Physics;
use crate::tasks::Task;
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;
use suffice::Result;
use suffice::io::write_atomic;

/// What the pipeline measured.
pub struct Summary {
    /// Table 1 rows.
    pub table: Vec<Row>,
    /// Fig. 5: `(roll error, analytic row, residual row)`.
    pub sweep: Vec<(f64, Row, Row)>,
    /// Samples collected.
    pub samples: usize,
    /// Wall time, s.
    pub seconds: f64,
    /// Where the outputs are.
    pub out: std::path::PathBuf,
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&table_markdown(&self.table))?;
        writeln!(f, "\nroll error sweep (mean error ± sd, m):")?;
        for (e, a, r) in &self.sweep {
            writeln!(
                f,
                "  {e:.2} rad: analytic {:.4} ± {:.4} ({} failed), constrained residual {:.4} ± {:.4} ({} failed)",
                a.mean_error, a.error_sd, a.failures, r.mean_error, r.error_sd, r.failures
            )?;
        }
        writeln!(
            f,
            "{} samples; {:.0} s; outputs in {}",
            self.samples,
            self.seconds,
            self.out.display()
        )
    }
}

/// Table 1 as Markdown.
pub fn table_markdown(rows: &[Row]) -> String {
    let mut s =
        String::from("| model | failure % (95 % CI) | mean error, m (95 % CI) |\n|---|---|---|\n");
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {:.1} ({:.1}–{:.1}) | {:.4} ± {:.4} |",
            r.name,
            100.0 * r.failures as f64 / r.episodes.max(1) as f64,
            r.failure_ci.0,
            r.failure_ci.1,
            r.mean_error,
            r.error_ci
        );
    }
    s
}

fn stage(verbose: bool, started: &Instant, what: &str) {
    if verbose {
        eprintln!("[{:>6.1}s] {what}", started.elapsed().as_secs_f64());
    }
}

fn rows_csv(rows: &[Row]) -> String {
    let mut s = String::from(
        "model,episodes,failures,failure_pct,failure_ci_lo,failure_ci_hi,mean_error,error_ci,error_sd\n",
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{}",
            r.name,
            r.episodes,
            r.failures,
            100.0 * r.failures as f64 / r.episodes.max(1) as f64,
            r.failure_ci.0,
            r.failure_ci.1,
            r.mean_error,
            r.error_ci,
            r.error_sd
        );
    }
    s
}

/// Runs everything; `verbose` prints progress to stderr.
pub fn run(s: &Settings, out: &Path, verbose: bool) -> Result<Summary> {
    let started = Instant::now();
    let physics = Physics::default();
    let solver = s.solver()?;
    std::fs::create_dir_all(out).map_err(|e| suffice::Error::io(out, e))?;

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

    let base = Analytic {
        alpha: physics.restitution,
        roll_error: s.roll_error,
    };
    let mut models: Vec<Trained> = Vec::new();
    for (name, kind, constrained) in [
        ("full, unconstrained", Kind::Full, false),
        ("full, constrained", Kind::Full, true),
        ("residual, unconstrained", Kind::Residual, false),
        ("residual, constrained", Kind::Residual, true),
    ] {
        stage(
            verbose,
            &started,
            &format!("training {name} ({} steps)", s.train_steps),
        );
        let t = experiments::train(name, kind, constrained, base, &train_set, s)?;
        let file = name.replace(", ", "_");
        write_atomic(
            &out.join(format!("history_{file}.csv")),
            t.history.to_csv().as_bytes(),
        )?;
        let tmp = out.join(format!(".{file}.safetensors.tmp"));
        t.varmap.save(&tmp)?;
        std::fs::rename(&tmp, out.join(format!("model_{file}.safetensors")))
            .map_err(|e| suffice::Error::io(out, e))?;
        models.push(t);
    }

    let tasks = Task::list(s.eval_tasks, s.seed ^ 0x7AB1E);
    let runner = Runner {
        physics: &physics,
        solver: &solver,
        hits: s.hits,
        noise: None,
        trajectories: false,
    };
    let mut table = Vec::new();
    stage(
        verbose,
        &started,
        &format!(
            "Table 1: {} tasks × {} hits, analytic controller",
            tasks.len(),
            s.hits
        ),
    );
    table.push(experiments::summarise(
        "analytic (roll off by 0.1 rad)",
        &runner.run(&base, &tasks)?,
    ));
    for m in &models {
        stage(verbose, &started, &format!("Table 1: {}", m.name));
        let model = m.frozen()?;
        table.push(experiments::summarise(
            &m.name,
            &runner.run(model.as_ref(), &tasks)?,
        ));
    }
    write_atomic(&out.join("table1.csv"), rows_csv(&table).as_bytes())?;
    write_atomic(&out.join("table1.md"), table_markdown(&table).as_bytes())?;

    // Fig. 3: one task, the faulty analytic model against the constrained residual model.
    let traj_runner = Runner {
        trajectories: true,
        ..runner
    };
    let one = &tasks[..1];
    let traj_analytic = traj_runner.run(&base, one)?;
    let traj_residual = traj_runner.run(models[3].frozen()?.as_ref(), one)?;

    let sweep_tasks = Task::list(s.sweep_tasks, s.seed ^ 0x5EE9);
    let mut sweep = Vec::new();
    for &err in &s.sweep_errors {
        stage(verbose, &started, &format!("Fig. 5: roll error {err} rad"));
        let b = Analytic {
            alpha: physics.restitution,
            roll_error: err,
        };
        let analytic = experiments::summarise("analytic", &runner.run(&b, &sweep_tasks)?);
        let r = experiments::train("residual", Kind::Residual, true, b, &train_set, s)?;
        let residual =
            experiments::summarise("residual", &runner.run(r.frozen()?.as_ref(), &sweep_tasks)?);
        sweep.push((err, analytic, residual));
    }
    let mut csv = String::from(
        "roll_error,analytic_mean,analytic_sd,analytic_failures,residual_mean,residual_sd,residual_failures\n",
    );
    for (e, a, r) in &sweep {
        let _ = writeln!(
            csv,
            "{e},{},{},{},{},{},{}",
            a.mean_error, a.error_sd, a.failures, r.mean_error, r.error_sd, r.failures
        );
    }
    write_atomic(&out.join("sweep.csv"), csv.as_bytes())?;

    stage(verbose, &started, "figures");
    let errors_unc = models[0].errors(&held_out)?;
    let errors_con = models[1].errors(&held_out)?;
    let mut csv = String::from("label_norm,error_unconstrained,error_constrained\n");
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
    plots::training_curves(
        &out.join("fig2_training"),
        &models[1].history,
        s.problem.constraints().first().map_or(0.0, |c| c.epsilon),
    )?;
    plots::trajectory(&out.join("fig3_trajectory"), &trajectories, &one[0])?;
    plots::errors_vs_magnitude(&out.join("fig4_errors"), &errors_unc, &errors_con)?;
    plots::sweep(&out.join("fig5_sweep"), &sweep)?;
    let seconds = started.elapsed().as_secs_f64();
    stage(verbose, &started, "done");
    Ok(Summary {
        table,
        sweep,
        samples: data.len(),
        seconds,
        out: out.to_path_buf(),
    })
}
