//! `suffice train`: [`Experiment::run`] with a progress bar, signals and printing.

use super::bar::progress_bar;
use super::{Cli, json, say, stdout};
use crate::prelude::*;
use crate::run::{RunOptions, Section};
use crate::spec::Experiment;
use std::path::Path;
use std::process::ExitCode;

/// How `suffice train` runs a spec: the command line's settings and the ranks.
pub(crate) struct Run<'a> {
    pub(crate) out: Option<&'a Path>,
    pub(crate) checkpoint_every: Option<u64>,
    pub(crate) resume: Option<&'a [Section]>,
    pub(crate) group: &'a super::group::Group,
}

/// Runs the spec through [`Experiment::run`] with a progress bar and the signals caught,
/// and prints what it recorded.
pub(crate) fn train(cli: &Cli, exp: &Experiment, run: Run<'_>) -> Result<ExitCode> {
    let quiet = cli.quiet || !run.group.leads();
    catch_signals()?;
    let mut bar = progress_bar(quiet || cli.json);
    let mut options = RunOptions::default()
        .collective(run.group.collective.clone())
        .stop_when(&STOP)
        .observe(&mut bar);
    if let Some(o) = run.out {
        options = options.out(o);
    }
    if let Some(n) = run.checkpoint_every {
        options = options.checkpoint_every(n);
    }
    if let Some(allowed) = run.resume {
        options = options.resume(allowed);
    }
    let record = exp.run(options)?;
    if !quiet {
        for note in &record.notes {
            eprintln!("note: {note}");
        }
    }
    if !record.written {
        return Ok(exit_code(&record.report));
    }
    if cli.json {
        json(&record.json())?;
    } else if !cli.quiet {
        stdout(format_args!("{}", record.text()))?;
        say!("outputs in {}", record.out.display())?;
    }
    if record.interrupted() {
        eprintln!(
            "interrupted at step {}: {} the log and the report are written; `--resume` continues the run",
            record.report.steps,
            if record.checkpoint.is_some() {
                "the checkpoint,"
            } else {
                "(no checkpoint: outputs.checkpoint is off)"
            }
        );
    }
    Ok(exit_code(&record.report))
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

/// `suffice train SPEC --seeds A..B`: the command line's settings for [`crate::run::sweep`].
pub(crate) struct Sweep<'a> {
    pub(crate) spec: &'a Path,
    pub(crate) data: Option<&'a Path>,
    pub(crate) device: Option<crate::device::DeviceSpec>,
    pub(crate) set: &'a [String],
    pub(crate) seeds: &'a [u64],
    pub(crate) out: Option<&'a Path>,
    pub(crate) resume: Option<&'a [Section]>,
}

/// Runs the spec once per seed with a progress bar per run, then prints the table over
/// seeds. 0 when every seed's run met every constraint on its training rows, 3 if not.
pub(crate) fn sweep(cli: &Cli, s: Sweep<'_>, registry: &crate::spec::Registry) -> Result<ExitCode> {
    if super::group::launched_by_mpi() {
        return Err(Error::invalid(
            "--seeds",
            "a sweep runs its seeds one after another in one process; launch it without mpirun",
        ));
    }
    let quiet = cli.quiet || cli.json;
    catch_signals()?;
    let overrides = s
        .set
        .iter()
        .map(|o| crate::spec::parse_override(o))
        .collect::<Result<Vec<_>>>()?;
    let mut bar = progress_bar(quiet);
    let mut announce = |seed: u64, i: usize, n: usize| {
        if !quiet {
            eprintln!("seed {seed} ({} of {n})", i + 1);
        }
    };
    let prepare = |e: &mut Experiment| -> Result<()> {
        if let Some(d) = s.data {
            e.set_data_path(d)?;
        }
        if let Some(d) = s.device {
            e.set_device(d);
        }
        Ok(())
    };
    let options = crate::run::SweepOptions {
        out: s.out.map(Path::to_path_buf),
        resume: s.resume.map(<[Section]>::to_vec),
        stop: Some(&STOP),
        on_seed: Some(&mut announce),
        observer: Some(&mut bar),
        prepare: Some(&prepare),
    };
    let record = crate::run::sweep(s.spec, registry, &overrides, s.seeds, options)?;
    if cli.json {
        json(&serde_json::json!(record))?;
    } else if !cli.quiet {
        stdout(format_args!("{record}"))?;
        say!("outputs in {}", record.out.display())?;
    }
    Ok(if record.runs.iter().all(|r| r.feasible) {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}
