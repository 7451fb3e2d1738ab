//! `suffice train`: the run, its observers, its record.

use super::{Cli, Section, json, say, stdout};
use crate::data::Rows;
use crate::prelude::*;
use crate::solver::{CsvLog, RunInfo, Validation};
use crate::spec::Experiment;
use candle_nn::VarMap;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::Path;
use std::process::ExitCode;

/// A progress bar as an observer.
struct Bar(Option<ProgressBar>);

impl Observer for Bar {
    fn start(&mut self, info: &RunInfo) -> Result<()> {
        if let Some(b) = &self.0 {
            b.set_length(info.max_steps);
        }
        Ok(())
    }
    fn observe(&mut self, r: &StepRecord) -> Result<()> {
        if let Some(b) = &self.0 {
            b.set_position(r.step);
            if r.step.is_multiple_of(50) {
                b.set_message(format!("objective {:.4e} λ {:.3?}", r.objective, r.lambda));
            }
        }
        Ok(())
    }
    fn finish(&mut self, _: &Report) -> Result<()> {
        if let Some(b) = &self.0 {
            b.finish_and_clear();
        }
        Ok(())
    }
}

/// How `suffice train` runs a spec: the command line's settings and the ranks.
pub(crate) struct Run<'a> {
    pub(crate) out: Option<&'a Path>,
    pub(crate) checkpoint_every: Option<u64>,
    pub(crate) resume: Option<&'a [Section]>,
    pub(crate) group: &'a super::group::Group,
}

pub(crate) fn train(cli: &Cli, spec: &Path, exp: &Experiment, run: Run<'_>) -> Result<ExitCode> {
    let Run {
        out,
        checkpoint_every,
        resume,
        group,
    } = run;
    let s = exp.spec();
    let out = match out {
        Some(o) => o.to_path_buf(),
        None => exp.output_dir()?,
    };
    // Over ranks, rank 0 holds the folder and writes every output; the others train
    // alike and print nothing.
    let leads = group.leads();
    let quiet = cli.quiet || !leads;
    if group.collective.size() > 1
        && matches!(
            s.data,
            crate::spec::schema::DataSpec::Episodes { in_place: true, .. }
        )
    {
        return Err(Error::invalid(
            "data.in_place",
            "an episode log read in place is made into transition files in the run's folder \
             by one process: under MPI, convert it first (`kind = \"safetensors\"`, \
             `in_place = true` on the converted file) or read it into memory",
        ));
    }
    // Before any training: the device opens (before anything is written), the folder is
    // writable and no other run holds it, the spec fits its data and this machine's memory.
    let dev = exp.device()?;
    let folder = if leads {
        let folder = crate::io::RunFolder::lock(&out)?;
        folder.check_outputs(
            &[
                "checkpoint.safetensors",
                "metrics.csv",
                "report.json",
                "report.txt",
                "training.png",
                "best.safetensors",
            ],
            &["checkpoint.safetensors", "metrics.csv"],
        )?;
        Some(folder)
    } else {
        None
    };
    catch_signals()?;
    let at = |name: &str| out.join(name);
    let crate::spec::RunData {
        train: train_set,
        held_out,
        episodes,
    } = exp.load_source_checked(&out)?;
    // The test file is read before training, so a bad one fails before any work.
    let test_set = exp.load_test()?;
    let fingerprint = exp.fingerprint(&train_set)?;
    let varmap = VarMap::new();
    let model = exp.build_model(&train_set, &varmap, &dev)?;
    let mut learning =
        ModelLearning::from_varmap(exp.problem().clone(), model, &varmap, train_set)?
            .batch_size(s.solver.batch_size)
            .seed(s.solver.seed)
            .device(&dev)
            .collective(group.collective.clone());
    if s.solver.validation.is_some() {
        learning = learning.validation(held_out.clone());
    }
    let mut learning = learning.build()?;
    let mut solver = exp.solver().build()?;
    let checkpoint = at("checkpoint.safetensors");
    let resumed = resume.is_some() && checkpoint.exists();
    let mut stored_validation = None;
    if let Some(allowed) = resume.filter(|_| resumed) {
        let expected = allowed
            .iter()
            .fold(fingerprint.clone(), |fp, s| fp.without(s.key()));
        crate::solver::checkpoint::resume(
            &checkpoint,
            &varmap,
            &mut solver,
            &mut learning,
            &expected,
        )?;
        stored_validation = crate::solver::checkpoint::stored_validation(&checkpoint, &expected)?;
    }
    let mut history = History::default();
    // The log is rewritten with every checkpoint (and before it), so a resumed run finds
    // every row up to its checkpoint.
    let mut metrics = CsvLog::new(at("metrics.csv")).every(checkpoint_every.unwrap_or(1000));
    if resumed && s.outputs.metrics {
        // The steps before the checkpoint, from the log: the plot and the diagnosis of
        // the resumed run cover the whole run, as an uninterrupted one's do.
        metrics = metrics.resume_from(solver.steps())?;
        history.records = metrics.records().to_vec();
    }
    let earlier = history.records.clone();
    let best = at("best.safetensors");
    if !resumed && leads {
        // A fresh run: an earlier run's best model would pass for this one's.
        if best.exists() {
            std::fs::remove_file(&best).map_err(|e| Error::io(&best, e))?;
        }
    }
    let validation = match &s.solver.validation {
        Some(v) => {
            let mut plan = Validation::every(v.every);
            if let Some(p) = v.patience {
                plan = plan.patience(p);
            }
            if v.keep_best {
                plan = plan.keep_best(&best, &varmap);
            }
            match stored_validation {
                Some(state) => plan = plan.resume(state),
                None if resumed && !quiet => eprintln!(
                    "note: the checkpoint's run did not validate; validation starts at step {}",
                    solver.steps()
                ),
                None => {}
            }
            Some(plan)
        }
        None => None,
    };
    let mut bar = progress_bar(quiet || cli.json);
    let mut trainer = Trainer::new(&mut learning, &mut solver)
        .earlier(earlier)
        .fingerprint(fingerprint)
        .feasibility(s.solver.feasibility)
        .duality_gap(s.solver.gap_steps)
        .observe(&mut history)
        .observe(&mut bar);
    if s.outputs.metrics && leads {
        trainer = trainer.observe(&mut metrics);
    }
    if let Some(plan) = validation {
        trainer = trainer.validate(plan);
    }
    if s.outputs.checkpoint {
        trainer =
            trainer.checkpoint_every(checkpoint_every.unwrap_or(u64::MAX), &checkpoint, &varmap);
    }
    trainer = match (s.solver.steps, s.solver.epochs) {
        (Some(n), _) => trainer.max_steps(n),
        (None, Some(e)) => trainer.max_epochs(e),
        (None, None) => trainer.max_steps(1),
    };
    let report = trainer.stop_when(&STOP).run()?;
    let Some(folder) = folder else {
        return Ok(exit_code(&report));
    };
    let held = (!held_out.is_empty())
        .then(|| exp.evaluate(learning.model(), &held_out, &dev))
        .transpose()?;
    let test = test_set
        .as_ref()
        .map(|t| exp.evaluate(learning.model(), t, &dev))
        .transpose()?;
    let mut doc = serde_json::json!({ "spec": spec, "out": out, "report": report });
    let mut text = report.to_string();
    if let Some(e) = episodes {
        doc["episodes"] = serde_json::json!(e);
        text = format!("data: {e}\n{text}");
    }
    for (key, title, scores) in [("held_out", "held-out", &held), ("test", "test", &test)] {
        if let Some(scores) = scores {
            doc[key] = serde_json::json!({
                "rows": scores.rows,
                "all_met": scores.all_met(),
                "unmeasured": scores.unmeasured(),
                "terms": scores.terms,
            });
            text.push_str(&format!("\n{title} rows ({}):\n{scores}", scores.rows));
        }
    }
    write_record(&folder, &doc, &text, s.outputs.plot.then_some(&history))?;
    if cli.json {
        json(&doc)?;
    } else if !cli.quiet {
        stdout(format_args!("{text}"))?;
        say!("outputs in {}", out.display())?;
    }
    if report.stop == crate::solver::StopReason::Interrupted {
        eprintln!(
            "interrupted at step {}: {} the log and the report are written; `--resume` continues the run",
            report.steps,
            if s.outputs.checkpoint {
                "the checkpoint,"
            } else {
                "(no checkpoint: outputs.checkpoint is off)"
            }
        );
    }
    Ok(exit_code(&report))
}

/// 130 interrupted, 0 every constraint met, 3 not.
fn exit_code(report: &Report) -> ExitCode {
    if report.stop == crate::solver::StopReason::Interrupted {
        ExitCode::from(130)
    } else if report.feasible() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    }
}

/// Set by SIGINT, SIGTERM or SIGHUP: the run stops before its next step and writes its
/// last checkpoint and record. A second signal ends the process at once.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Installs the handler once per process (a program may train several specs).
fn catch_signals() -> Result<()> {
    static INSTALLED: std::sync::OnceLock<std::result::Result<(), String>> =
        std::sync::OnceLock::new();
    STOP.store(false, std::sync::atomic::Ordering::SeqCst);
    INSTALLED
        .get_or_init(|| {
            ctrlc::set_handler(|| {
                if STOP.swap(true, std::sync::atomic::Ordering::SeqCst) {
                    std::process::exit(130);
                }
            })
            .map_err(|e| e.to_string())
        })
        .clone()
        .map_err(|e| Error::invalid("signals", e))
}

/// The progress bar of a run, unless `hidden` (quiet or JSON output).
fn progress_bar(hidden: bool) -> Bar {
    Bar((!hidden).then(|| {
        let b = ProgressBar::new(0);
        b.set_style(
            ProgressStyle::with_template(
                "{bar:40} {pos}/{len} steps  {elapsed_precise} eta {eta}  {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    }))
}

/// The run's record in its folder: `report.json`, `report.txt` (the report, then the
/// held-out and test scores) and the training plot.
fn write_record(
    folder: &crate::io::RunFolder,
    doc: &serde_json::Value,
    text: &str,
    history: Option<&History>,
) -> Result<()> {
    let json =
        serde_json::to_string_pretty(doc).map_err(|e| Error::invalid("report", e.to_string()))?;
    crate::io::write_atomic(&folder.join("report.json"), json.as_bytes())?;
    crate::io::write_atomic(&folder.join("report.txt"), text.as_bytes())?;
    if let Some(history) = history {
        crate::plot::training_curve(
            &folder.join("training.png"),
            history,
            crate::plot::Style::Panels,
        )?;
    }
    Ok(())
}
