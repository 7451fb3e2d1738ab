//! The `suffice` command line as library functions: `check`, `train` and `eval` of TOML
//! specs, with the names the specs use resolved through a [`Registry`] the program fills.
//! A program with its own models, regions or functions is then a few lines:
//!
//! ```no_run
//! use suffice::spec::Registry;
//!
//! fn main() -> std::process::ExitCode {
//!     let mut registry = Registry::default();
//!     // h = 2 |f̂ − f| per component, by the name a spec's `kind = "custom"` gives.
//!     registry.register_function("twice_abs", |pred: &candle_core::Tensor, batch: &suffice::data::Batch| {
//!         Ok(((pred - batch.target())?.abs()? * 2.0)?)
//!     });
//!     suffice::cli::main_with(registry)
//! }
//! ```

mod bar;
mod eval;
mod group;
mod train;

use crate::device::DeviceSpec;
use crate::prelude::*;
use crate::run::Section;
use crate::spec::{Experiment, Registry};
use clap::{Parser, Subcommand};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "suffice",
    version,
    about = "Sufficiently accurate model learning from TOML specs"
)]
pub(crate) struct Cli {
    /// Print nothing but errors (and the JSON, with --json).
    #[arg(long, global = true)]
    pub(crate) quiet: bool,
    /// Print results as JSON on stdout.
    #[arg(long, global = true)]
    pub(crate) json: bool,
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
        /// Set a value of the spec: `--set solver.steps=800` (repeatable; the value in
        /// TOML, a bare word as a string).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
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
        /// Under an MPI launcher (`mpirun -np N suffice train …`, a build with the `mpi`
        /// feature): how long a rank waits for the others at a step before the run ends
        /// with an error.
        #[arg(long, value_name = "SECONDS", default_value_t = 300.0)]
        collective_timeout: f64,
        /// Set a value of the spec: `--set solver.seed=4 --set name=seed-4` (repeatable;
        /// the value in TOML, a bare word as a string).
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
        /// Train with this seed (`solver.seed`: initial weights, batches, the held-out
        /// split) into `outputs.dir/<name>-seed-N` unless `--out` is given.
        #[arg(long, value_name = "N", conflicts_with = "seeds")]
        seed: Option<u64>,
        /// Train once per seed, `A..B` (B excluded) or `A..=B`, each into `seed-N/` of one
        /// folder (`outputs.dir/<name>-seeds-A-L`, L the last seed, unless `--out`), with
        /// a table over seeds in `sweep.txt` (`sweep.csv`: every seed's values).
        #[arg(long, value_name = "A..B", value_parser = parse_seeds, conflicts_with = "checkpoint_every")]
        seeds: Option<Seeds>,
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
        /// Set a value of the spec, as `train --set` did.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        set: Vec<String>,
    },
}

/// Writes to standard output; a closed pipe or a full disk is an error, not a panic.
pub(crate) fn stdout(text: std::fmt::Arguments) -> Result<()> {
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
        $crate::cli::stdout(format_args!("{}\n", format_args!($($t)*)))
    };
}
pub(crate) use say;

/// Runs the command line on this process's arguments with the names in `registry`;
/// the exit code: 0 done (every constraint met), 1 a spec failed `check`, 2 an error,
/// 3 trained or evaluated but a constraint is not met, 130 interrupted.
pub fn main_with(registry: Registry) -> ExitCode {
    run(registry, std::env::args_os())
}

/// [`main_with`] on the given arguments (the first is the program's name).
pub fn run<I, T>(registry: Registry, args: I) -> ExitCode
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(e) => {
            // Help and version go to stdout with code 0; usage errors to stderr with 2.
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    let result = match &cli.command {
        Command::Check { specs, data, set } => check(&cli, specs, data.as_deref(), set, &registry),
        Command::Train {
            spec,
            out,
            checkpoint_every,
            resume,
            allow_changed,
            data,
            device,
            collective_timeout,
            set,
            seed,
            seeds: Some(seeds),
        } => {
            let _ = (seed, checkpoint_every, collective_timeout);
            let sweep = train::Sweep {
                spec,
                data: data.as_deref(),
                device: *device,
                set,
                seeds: &seeds.0,
                out: out.as_deref(),
                resume: resume.then_some(allow_changed.as_slice()),
            };
            train::sweep(&cli, sweep, &registry)
        }
        Command::Train {
            spec,
            out,
            checkpoint_every,
            resume,
            allow_changed,
            data,
            device,
            collective_timeout,
            set,
            seed,
            seeds: None,
        } => load_seeded(spec, data.as_deref(), *device, set, *seed, &registry).and_then(
            |(_, exp, seeded_out)| {
                let out = out.clone().or(seeded_out);
                let resume = resume.then_some(allow_changed.as_slice());
                let group = group::Group::launch(*collective_timeout)?;
                let run = train::Run {
                    out: out.as_deref(),
                    checkpoint_every: *checkpoint_every,
                    resume,
                    group: &group,
                };
                let result = train::train(&cli, &exp, run);
                group.finish(result)
            },
        ),
        Command::Eval {
            spec,
            checkpoint,
            data,
            device,
            set,
        } => load(spec, data.as_deref(), *device, set, &registry)
            .and_then(|(spec, exp)| eval::eval(&cli, &spec, &exp, checkpoint)),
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

/// [`load`] with `--seed N` applied: the seed set, and the folder `<name>-seed-N` beside
/// the spec's own.
fn load_seeded(
    spec: &Path,
    data: Option<&Path>,
    device: Option<DeviceSpec>,
    set: &[String],
    seed: Option<u64>,
    registry: &Registry,
) -> Result<(PathBuf, Experiment, Option<PathBuf>)> {
    let Some(seed) = seed else {
        let (p, e) = load(spec, data, device, set, registry)?;
        return Ok((p, e, None));
    };
    let mut set = set.to_vec();
    set.push(format!("solver.seed={seed}"));
    let (p, e) = load(spec, data, device, &set, registry)?;
    let own = e.output_dir()?;
    let name = own.file_name().map(|n| n.to_string_lossy().into_owned());
    let out = own.with_file_name(format!("{}-seed-{seed}", name.unwrap_or_default()));
    Ok((p, e, Some(out)))
}

/// The seeds of `--seeds`.
#[derive(Clone, Debug)]
pub(crate) struct Seeds(Vec<u64>);

/// `A..B` (B excluded) or `A..=B` as the seeds in it.
fn parse_seeds(arg: &str) -> std::result::Result<Seeds, String> {
    let (a, b, inclusive) = match (arg.split_once("..="), arg.split_once("..")) {
        (Some((a, b)), _) => (a, b, true),
        (None, Some((a, b))) => (a, b, false),
        _ => return Err(format!("expected A..B or A..=B, got `{arg}`")),
    };
    let num = |s: &str| {
        s.trim()
            .parse::<u64>()
            .map_err(|_| format!("`{s}` in `{arg}` is not a seed (a whole number ≥ 0)"))
    };
    let (a, b) = (num(a)?, num(b)?);
    let seeds: Vec<u64> = if inclusive {
        (a..=b).collect()
    } else {
        (a..b).collect()
    };
    match seeds.len() {
        0 => Err(format!("`{arg}` holds no seed")),
        n if n > 10_000 => Err(format!(
            "`{arg}` holds {n} seeds; a sweep takes at most 10000"
        )),
        _ => Ok(Seeds(seeds)),
    }
}

/// A spec, with the data file the command line names instead of its own.
fn load(
    spec: &Path,
    data: Option<&Path>,
    device: Option<DeviceSpec>,
    set: &[String],
    registry: &Registry,
) -> Result<(PathBuf, Experiment)> {
    let overrides = set
        .iter()
        .map(|s| crate::spec::parse_override(s))
        .collect::<Result<Vec<_>>>()?;
    let mut exp = Experiment::load_with(spec, registry, &overrides)?;
    if let Some(d) = data {
        exp.set_data_path(d)?;
    }
    if let Some(d) = device {
        exp.set_device(d);
    }
    Ok((spec.to_path_buf(), exp))
}

pub(crate) fn json(v: &serde_json::Value) -> Result<()> {
    say!(
        "{}",
        serde_json::to_string_pretty(v).unwrap_or_else(|_| "null".into())
    )
}

fn check(
    cli: &Cli,
    specs: &[PathBuf],
    data: Option<&Path>,
    set: &[String],
    registry: &Registry,
) -> Result<ExitCode> {
    let mut results = Vec::new();
    let mut failed = 0;
    for path in specs {
        let checked = load(path, data, None, set, registry).and_then(|(_, exp)| {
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
                for far in &pre.far_above_epsilon {
                    eprintln!(
                        "warning: {}: on the first {} rows, {far}",
                        path.display(),
                        pre.rows_read
                    );
                }
                for name in &pre.empty_in_first_rows {
                    eprintln!(
                        "warning: {}: no row of the first {} lies in the region of `{name}` \
                         (train refuses a region no training row lies in)",
                        path.display(),
                        pre.rows_read
                    );
                }
                results.push(serde_json::json!({
                    "spec": path,
                    "ok": true,
                    "data_found": found,
                    "rows": pre.rows,
                    "parameters": found.then_some(pre.parameters),
                    "bytes": found.then_some(pre.bytes),
                    "far_above_epsilon": pre.far_above_epsilon,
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
