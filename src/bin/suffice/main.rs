//! `suffice`: check, train and evaluate constrained-learning runs declared in TOML specs.

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use candle_nn::VarMap;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use suffice::device::DeviceSpec;
use suffice::prelude::*;
use suffice::problem::{Sense, Totals};
use suffice::solver::sig;
use suffice::solver::{CsvLog, RunInfo};
use suffice::spec::{Experiment, Registry};

#[derive(Parser)]
#[command(
    name = "suffice",
    version,
    about = "Sufficiently accurate model learning from TOML specs"
)]
struct Cli {
    /// Print nothing but errors (and the JSON, with --json).
    #[arg(long, global = true)]
    quiet: bool,
    /// Print results as JSON on stdout.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate specs: schema, values, registered names.
    Check {
        /// Spec files.
        #[arg(required = true)]
        specs: Vec<PathBuf>,
        /// Read the data from this file instead of the spec's (outside its folder, too).
        #[arg(long, value_name = "PATH")]
        data: Option<PathBuf>,
    },
    /// Train the spec's model on its data; write checkpoint, metrics, report and plot.
    Train {
        /// The spec.
        spec: PathBuf,
        /// Output folder (default: the spec's `outputs.dir/<name>`, relative to the spec).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Write the checkpoint every N steps (default: only at the end).
        #[arg(long, value_name = "N")]
        checkpoint_every: Option<u64>,
        /// Continue from the output folder's checkpoint, if there is one.
        #[arg(long)]
        resume: bool,
        /// With --resume: continue although this part of the run differs from the
        /// checkpoint's (repeat for several). Bit-exact resumption no longer holds.
        #[arg(long, value_enum, value_name = "SECTION", requires = "resume")]
        allow_changed: Vec<Section>,
        /// Read the data from this file instead of the spec's (outside its folder, too).
        #[arg(long, value_name = "PATH")]
        data: Option<PathBuf>,
        /// Train here instead of on the spec's `device`: cpu, cuda:N or metal.
        #[arg(long, value_name = "DEVICE")]
        device: Option<DeviceSpec>,
    },
    /// Report errors per region of a trained model on the spec's data.
    Eval {
        /// The spec.
        spec: PathBuf,
        /// A checkpoint written by `suffice train`.
        #[arg(long)]
        checkpoint: PathBuf,
        /// Read the data from this file instead of the spec's (outside its folder, too).
        #[arg(long, value_name = "PATH")]
        data: Option<PathBuf>,
        /// Evaluate here instead of on the spec's `device`: cpu, cuda:N or metal.
        #[arg(long, value_name = "DEVICE")]
        device: Option<DeviceSpec>,
    },
}

/// Writes to standard output; a closed pipe or a full disk is an error, not a panic.
fn stdout(text: std::fmt::Arguments) -> Result<()> {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    stdout
        .write_fmt(text)
        .and_then(|()| stdout.flush())
        .map_err(|e| Error::io("<standard output>", e))
}

/// `println!` through [`stdout`].
macro_rules! say {
    ($($t:tt)*) => {
        stdout(format_args!("{}\n", format_args!($($t)*)))
    };
}

/// A part of a run that `--resume --allow-changed` may let differ from the checkpoint's.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
enum Section {
    /// The problem: objective, constraints, tolerances, regions.
    Problem,
    /// The solver settings that shape the iterates (optimiser, dual rule, batch size, …).
    Solver,
    /// The training rows' content.
    Data,
    /// The held-out fraction and the seed of the split.
    Split,
    /// The device (another one computes other bits).
    Device,
}

impl Section {
    fn key(self) -> &'static str {
        match self {
            Section::Problem => "problem",
            Section::Solver => "solver",
            Section::Data => "data",
            Section::Split => "split",
            Section::Device => "device",
        }
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let registry = Registry::default();
    let result = match &cli.command {
        Command::Check { specs, data } => check(&cli, specs, data.as_deref(), &registry),
        Command::Train {
            spec,
            out,
            checkpoint_every,
            resume,
            allow_changed,
            data,
            device,
        } => load(spec, data.as_deref(), *device, &registry).and_then(|(spec, exp)| {
            let resume = resume.then_some(allow_changed.as_slice());
            train(&cli, &spec, &exp, out.as_deref(), *checkpoint_every, resume)
        }),
        Command::Eval {
            spec,
            checkpoint,
            data,
            device,
        } => load(spec, data.as_deref(), *device, &registry)
            .and_then(|(spec, exp)| eval(&cli, &spec, &exp, checkpoint)),
    };
    match result {
        Ok(code) => code,
        // A reader that stopped reading (`| head`): end quietly, as a Unix tool killed by
        // SIGPIPE would (128 + 13).
        Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::BrokenPipe => {
            ExitCode::from(141)
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}

/// A spec, with the data file the command line names instead of its own.
fn load(
    spec: &Path,
    data: Option<&Path>,
    device: Option<DeviceSpec>,
    registry: &Registry,
) -> Result<(PathBuf, Experiment)> {
    let mut exp = Experiment::load(spec, registry)?;
    if let Some(d) = data {
        exp.set_data_path(d)?;
    }
    if let Some(d) = device {
        exp.set_device(d);
    }
    Ok((spec.to_path_buf(), exp))
}

fn json(v: &serde_json::Value) -> Result<()> {
    say!(
        "{}",
        serde_json::to_string_pretty(v).unwrap_or_else(|_| "null".into())
    )
}

fn check(
    cli: &Cli,
    specs: &[PathBuf],
    data: Option<&Path>,
    registry: &Registry,
) -> Result<ExitCode> {
    let mut results = Vec::new();
    let mut failed = 0;
    for path in specs {
        let checked = load(path, data, None, registry).and_then(|(_, exp)| {
            exp.output_dir()?;
            exp.device()?;
            exp.preflight().map(|pre| (exp, pre))
        });
        match checked {
            Ok((exp, pre)) => {
                let p = exp.problem();
                let found = pre.data_found;
                let note = match (&pre.data_path, found) {
                    (Some(d), false) => format!(
                        "; data {} not found, columns and widths not checked",
                        d.display()
                    ),
                    _ => format!("; {pre}"),
                };
                if !cli.quiet && !cli.json {
                    say!(
                        "ok    {} ({} constraints, {} pointwise{note})",
                        path.display(),
                        p.constraints().len(),
                        p.pointwise().len()
                    )?;
                }
                results.push(serde_json::json!({
                    "spec": path,
                    "ok": true,
                    "data_found": found,
                    "rows": pre.rows,
                    "parameters": found.then_some(pre.parameters),
                    "bytes": found.then_some(pre.bytes),
                }));
            }
            Err(e) => {
                failed += 1;
                if !cli.json {
                    eprintln!("error {e}");
                }
                results
                    .push(serde_json::json!({"spec": path, "ok": false, "error": e.to_string()}));
            }
        }
    }
    if cli.json {
        json(&serde_json::Value::Array(results))?;
    }
    Ok(if failed == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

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

fn train(
    cli: &Cli,
    spec: &Path,
    exp: &Experiment,
    out: Option<&Path>,
    checkpoint_every: Option<u64>,
    resume: Option<&[Section]>,
) -> Result<ExitCode> {
    let s = exp.spec();
    let out = match out {
        Some(o) => o.to_path_buf(),
        None => exp.output_dir()?,
    };
    // Before any training: the device opens (before anything is written), the folder is
    // writable and no other run holds it, the spec fits its data and this machine's memory.
    let dev = exp.device()?;
    let folder = suffice::io::RunFolder::lock(&out)?;
    catch_signals()?;
    folder.check_outputs(
        &[
            "checkpoint.safetensors",
            "metrics.csv",
            "report.json",
            "report.txt",
            "training.png",
        ],
        &["checkpoint.safetensors", "metrics.csv"],
    )?;
    let (train_set, held_out) = exp.load_checked()?;
    let fingerprint = exp.fingerprint(&train_set)?;
    let varmap = VarMap::new();
    let model = exp.build_model(&train_set, &varmap, &dev)?;
    let mut learning = ModelLearning::new(
        exp.problem().clone(),
        model,
        varmap.all_vars(),
        train_set,
        s.solver.batch_size,
        s.solver.seed,
        &dev,
    )?;
    let mut solver = exp.solver().build()?;
    let checkpoint = folder.join("checkpoint.safetensors");
    let resumed = resume.is_some() && checkpoint.exists();
    if let Some(allowed) = resume.filter(|_| resumed) {
        let expected = allowed
            .iter()
            .fold(fingerprint.clone(), |fp, s| fp.without(s.key()));
        suffice::solver::checkpoint::resume(
            &checkpoint,
            &varmap,
            &mut solver,
            &mut learning,
            &expected,
        )?;
    }
    let mut history = History::default();
    // The log is rewritten with every checkpoint (and before it), so a resumed run finds
    // every row up to its checkpoint.
    let mut metrics =
        CsvLog::new(folder.join("metrics.csv")).every(checkpoint_every.unwrap_or(1000));
    if resumed && s.outputs.metrics {
        // The steps before the checkpoint, from the log: the plot and the diagnosis of
        // the resumed run cover the whole run, as an uninterrupted one's do.
        metrics = metrics.resume_from(solver.steps())?;
        history.records = metrics.records().to_vec();
    }
    let earlier = history.records.clone();
    let mut bar = progress_bar(cli);
    let mut trainer = Trainer::new(&mut learning, &mut solver)
        .earlier(earlier)
        .fingerprint(fingerprint)
        .feasibility(s.solver.feasibility)
        .duality_gap(s.solver.gap_steps)
        .observe(&mut history)
        .observe(&mut bar);
    if s.outputs.metrics {
        trainer = trainer.observe(&mut metrics);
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
    let held = (!held_out.is_empty())
        .then(|| learning.evaluate_on(&held_out))
        .transpose()?;
    let mut doc = serde_json::json!({ "spec": spec, "out": out, "report": report });
    if let Some((objective, constraints)) = &held {
        doc["held_out"] = serde_json::json!({ "objective": objective, "constraints": constraints });
    }
    write_record(&folder, &doc, &report, s.outputs.plot.then_some(&history))?;
    if cli.json {
        json(&doc)?;
    } else if !cli.quiet {
        stdout(format_args!("{report}"))?;
        if let Some((objective, constraints)) = held {
            say!("held out: objective {objective:.6}, constraints {constraints:.6?}")?;
        }
        say!("outputs in {}", out.display())?;
    }
    if report.stop == suffice::solver::StopReason::Interrupted {
        eprintln!(
            "interrupted at step {}: {} the log and the report are written; `--resume` continues the run",
            report.steps,
            if s.outputs.checkpoint {
                "the checkpoint,"
            } else {
                "(no checkpoint: outputs.checkpoint is off)"
            }
        );
        return Ok(ExitCode::from(130));
    }
    Ok(if report.feasible() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

/// Set by SIGINT, SIGTERM or SIGHUP: the run stops before its next step and writes its
/// last checkpoint and record. A second signal ends the process at once.
static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

fn catch_signals() -> Result<()> {
    ctrlc::set_handler(|| {
        if STOP.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
    })
    .map_err(|e| Error::invalid("signals", e.to_string()))
}

/// The progress bar of a run, unless the output is quiet or JSON.
fn progress_bar(cli: &Cli) -> Bar {
    Bar((!cli.quiet && !cli.json).then(|| {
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

/// The run's record in its folder: `report.json`, `report.txt` and the training plot.
fn write_record(
    folder: &suffice::io::RunFolder,
    doc: &serde_json::Value,
    report: &suffice::solver::Report,
    history: Option<&History>,
) -> Result<()> {
    let text =
        serde_json::to_string_pretty(doc).map_err(|e| Error::invalid("report", e.to_string()))?;
    suffice::io::write_atomic(&folder.join("report.json"), text.as_bytes())?;
    suffice::io::write_atomic(&folder.join("report.txt"), report.to_string().as_bytes())?;
    if let Some(history) = history {
        suffice::plot::training_curve(
            &folder.join("training.png"),
            history,
            suffice::plot::Style::Panels,
        )?;
    }
    Ok(())
}

fn eval(cli: &Cli, spec: &Path, exp: &Experiment, checkpoint: &Path) -> Result<ExitCode> {
    let dev = exp.device()?;
    // The spec's test file when it has one, else the held-out part, else all the data.
    let (data, split, part) = match exp.load_test()? {
        Some(test) => (test, None, "test"),
        None => {
            let (train_set, held_out) = exp.load_data()?;
            let split = exp.split_fingerprint(Default::default(), &train_set);
            match held_out.is_empty() {
                true => (train_set, Some(split), "training"),
                false => (held_out, Some(split), "held-out"),
            }
        }
    };
    let varmap = VarMap::new();
    let model = exp.build_model(&data, &varmap, &dev)?;
    let stored = suffice::solver::checkpoint::load_weights(
        checkpoint,
        &varmap,
        &exp.model_fingerprint(&data)?,
    )?;
    let part = rows_part(checkpoint, &stored, split, part)?;
    let problem = exp.problem();
    let mut totals = Totals::default();
    for batch in data.chunks(8192, &dev) {
        let batch = batch?;
        let pred = candle_nn::Module::forward(&model, batch.input())?;
        problem.accumulate(&pred, &batch, &mut totals)?;
    }
    let rows = term_rows(exp, &totals, &data, checkpoint)?;
    let met = rows.iter().all(|r| r["satisfied"].as_bool() != Some(false));
    let doc = serde_json::json!({
        "spec": spec,
        "checkpoint": checkpoint,
        "data": part,
        "rows": data.len(),
        "all_met": met,
        "terms": rows,
    });
    if cli.json {
        json(&doc)?;
    } else if !cli.quiet {
        say!("{} {part} rows of {}", data.len(), data.origin())?;
        print_terms(&rows)?;
    }
    // 0: every constraint met; 3: one is not (as `train`); 2: an error.
    Ok(if met {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

/// One row per term of the problem, as `eval` reports them: the objective, every
/// expectation constraint (a rate constraint by its indicator, whose share is the value),
/// and every pointwise constraint (its largest `h`, met when every sample meets ε).
fn term_rows(
    exp: &Experiment,
    totals: &Totals,
    data: &Dataset,
    checkpoint: &Path,
) -> Result<Vec<serde_json::Value>> {
    let problem = exp.problem();
    let (objective, values) = problem.finish(totals);
    let fractions = totals.fractions_in_region();
    let mut rows = Vec::new();
    let terms = std::iter::once(("objective".to_string(), problem.objective(), None)).chain(
        problem.constraints().iter().map(|c| {
            let shown = c.exact.as_ref().unwrap_or(&c.term);
            (c.name.clone(), shown, Some((c.epsilon, c.sense)))
        }),
    );
    let feasibility = exp.spec().solver.feasibility;
    let values = std::iter::once(objective).chain(values);
    for (((name, term, eps), value), (i, &(sum, count))) in
        terms.zip(values).zip(totals.sums().iter().enumerate())
    {
        let mean = (count > 0.0).then(|| sum / count);
        // A number a user reads is right or an error: NaN never becomes `0.000000`.
        if !value.is_finite() || mean.is_some_and(|m| !m.is_finite()) {
            return Err(Error::Checkpoint {
                path: checkpoint.to_path_buf(),
                reason: format!(
                    "the model gives a non-finite `{name}` ({value}) on {} rows of {}",
                    data.len(),
                    data.origin()
                ),
            });
        }
        rows.push(serde_json::json!({
            "term": name,
            "kind": if i == 0 { "objective" } else { "expectation" },
            "function": term.function.describe(),
            "region": term.region.describe(),
            "fraction_in_region": fractions.get(i).copied().unwrap_or(0.0),
            "mean_in_region": mean,
            "value": value,
            "epsilon": eps.map(|e| e.0),
            "sense": eps.map(|e| e.1),
            "satisfied": eps.map(|(e, sense)| feasibility.met(sense, value, e)),
        }));
    }
    for (p, sum) in problem.pointwise().iter().zip(totals.pointwise()) {
        let max = (sum.in_region > 0).then_some(sum.max);
        if max.is_some_and(|m| !m.is_finite()) {
            return Err(Error::Checkpoint {
                path: checkpoint.to_path_buf(),
                reason: format!(
                    "the model gives a non-finite `{}` on {} rows of {}",
                    p.name,
                    data.len(),
                    data.origin()
                ),
            });
        }
        rows.push(serde_json::json!({
            "term": p.name,
            "kind": "pointwise",
            "function": p.term.function.describe(),
            "region": p.term.region.describe(),
            "fraction_in_region": sum.in_region as f64 / totals.rows().max(1) as f64,
            "mean_in_region": null,
            "value": max,
            "violated": sum.violated,
            "in_region": sum.in_region,
            "epsilon": p.epsilon,
            "sense": Sense::AtMost,
            "satisfied": max.is_none_or(|m| feasibility.met(Sense::AtMost, m, p.epsilon)),
        }));
    }
    Ok(rows)
}

/// What the evaluated rows are to the checkpoint's run: `part` as the spec says, checked
/// against the split the checkpoint records. Held-out rows that the run did not hold out
/// are an error; training rows that are not the run's are called so.
fn rows_part(
    checkpoint: &Path,
    stored: &suffice::solver::checkpoint::Fingerprint,
    split: Option<suffice::solver::checkpoint::Fingerprint>,
    part: &'static str,
) -> Result<&'static str> {
    let Some(split) = split else {
        return Ok(part);
    };
    let diff = split.differences(stored);
    match (diff.is_empty(), part) {
        (true, _) => Ok(part),
        (false, "held-out") => Err(Error::Checkpoint {
            path: checkpoint.to_path_buf(),
            reason: format!(
                "this spec's held-out rows are not the ones its run held out: {}",
                diff.join("; ")
            ),
        }),
        (false, _) => Ok("other (not the run's training data)"),
    }
}

/// The evaluation as a table, each column as wide as its widest cell.
fn print_terms(rows: &[serde_json::Value]) -> Result<()> {
    let text = |r: &serde_json::Value, k: &str| r[k].as_str().unwrap_or("").to_string();
    let cells: Vec<[String; 7]> = rows
        .iter()
        .map(|r| {
            let bound = match (r["epsilon"].as_f64(), r["satisfied"].as_bool()) {
                (Some(e), Some(ok)) => {
                    let op = if r["sense"] == "equal" { "=" } else { "≤" };
                    let verdict = if ok { "met" } else { "NOT met" };
                    let every = match (r["violated"].as_u64(), r["in_region"].as_u64()) {
                        (Some(v), Some(n)) => format!(" at every sample ({v} of {n} above)"),
                        _ => String::new(),
                    };
                    format!("{op} {}{every}  {verdict}", sig(e))
                }
                _ => String::new(),
            };
            [
                text(r, "term"),
                text(r, "function"),
                text(r, "region"),
                format!(
                    "{:.1}%",
                    100.0 * r["fraction_in_region"].as_f64().unwrap_or(0.0)
                ),
                r["mean_in_region"].as_f64().map_or_else(|| "—".into(), sig),
                r["value"].as_f64().map_or_else(|| "—".into(), sig),
                bound,
            ]
        })
        .collect();
    let head = [
        "term",
        "function",
        "region",
        "in region",
        "mean there",
        "value",
        "ε",
    ];
    let widths: Vec<usize> = (0..head.len())
        .map(|j| {
            cells
                .iter()
                .map(|c| c[j].chars().count())
                .chain(std::iter::once(head[j].chars().count()))
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |c: &[String]| {
        let parts: Vec<String> = c
            .iter()
            .zip(&widths)
            .enumerate()
            .map(|(j, (v, w))| {
                let pad = " ".repeat(w.saturating_sub(v.chars().count()));
                // Numbers to the right, words to the left.
                if (3..6).contains(&j) {
                    format!("{pad}{v}")
                } else {
                    format!("{v}{pad}")
                }
            })
            .collect();
        say!("{}", parts.join("  ").trim_end())
    };
    line(&head.map(String::from))?;
    for c in &cells {
        line(c)?;
    }
    Ok(())
}
