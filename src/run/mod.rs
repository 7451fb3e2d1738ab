//! One training run of a spec, as every front end runs it:
//! [`Experiment::run`](crate::spec::Experiment::run) locks the output folder, reads the
//! data through the spec's gate, fingerprints the run, builds the model and solver, resumes from a checkpoint when asked, trains, scores the held-out and
//! test rows and writes the record (`checkpoint.safetensors`, `metrics.csv`,
//! `report.json`, `report.txt`, `training.png`, `best.safetensors`).
//!
//! The command line (`suffice train`) adds only its flags, a progress bar, signals and
//! printing; a program or a binding calls the same function and gets a typed
//! [`RunRecord`] back, with the trained model in it.
//!
//! ```
//! use suffice::run::RunOptions;
//! use suffice::spec::{Experiment, Registry};
//! # fn main() -> suffice::Result<()> {
//! let dir = std::env::temp_dir().join(format!("suffice-run-doc-{}", std::process::id()));
//! # std::fs::create_dir_all(&dir).map_err(|e| suffice::Error::io(&dir, e))?;
//! let text = r#"
//! name = "demo"
//! [data]
//! kind = "generated"
//! generator = "multiscale"
//! samples = 200
//! held_out = 0.25
//! [model]
//! hidden = [8]
//! [problem.objective]
//! function = { kind = "error_norm" }
//! [outputs]
//! plot = false
//! [solver]
//! primal = { kind = "adam", lr = 1e-3 }
//! batch_size = 32
//! steps = 20
//! "#;
//! let exp = Experiment::parse(text, &dir.join("demo.toml"), &Registry::default())?;
//! let record = exp.run(RunOptions::default().out(dir.join("out")))?;
//! assert_eq!(record.report.steps, 20);
//! assert_eq!(record.held_out.as_ref().map(|s| s.rows), Some(50));
//! assert!(dir.join("out/checkpoint.safetensors").is_file());
//! # std::fs::remove_dir_all(&dir).map_err(|e| suffice::Error::io(&dir, e))?;
//! # Ok(()) }
//! ```

mod record;
mod sweep;
mod train;

pub use record::{Kept, RunRecord};
pub use sweep::{Prepare, SeedRun, SeedSummary, SweepOptions, SweepRecord, sweep};

use crate::collective::{Collective, SingleProcess};
use crate::solver::Observer;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// A part of a run that a resumed run may let differ from its checkpoint's
/// ([`RunOptions::resume`]; the command line's `--allow-changed`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
pub enum Section {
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
    /// The fingerprint entries this part covers: those whose key starts with this.
    pub fn key(self) -> &'static str {
        match self {
            Section::Problem => "problem",
            Section::Solver => "solver",
            Section::Data => "data",
            Section::Split => "split",
            Section::Device => "device",
        }
    }
}

/// How [`Experiment::run`](crate::spec::Experiment::run) runs a spec: where it writes,
/// how often it checkpoints, whether it resumes, over which ranks, and who watches.
///
/// ```
/// use suffice::run::{RunOptions, Section};
/// let options = RunOptions::default()
///     .out("target/suffice/runs/mine")
///     .checkpoint_every(500)
///     .resume(&[Section::Device]);
/// assert_eq!(options.checkpoint_interval(), Some(500));
/// ```
pub struct RunOptions<'a> {
    pub(crate) out: Option<PathBuf>,
    pub(crate) checkpoint_every: Option<u64>,
    pub(crate) resume: Option<Vec<Section>>,
    pub(crate) collective: Arc<dyn Collective>,
    pub(crate) stop: Option<&'a AtomicBool>,
    pub(crate) observers: Vec<&'a mut dyn Observer>,
}

impl Default for RunOptions<'_> {
    /// The spec's own folder, a checkpoint at the end only, a fresh run, one process.
    fn default() -> Self {
        RunOptions {
            out: None,
            checkpoint_every: None,
            resume: None,
            collective: Arc::new(SingleProcess),
            stop: None,
            observers: Vec::new(),
        }
    }
}

impl<'a> RunOptions<'a> {
    /// Writes to `dir` instead of the spec's `outputs.dir/<name>`.
    pub fn out(mut self, dir: impl Into<PathBuf>) -> Self {
        self.out = Some(dir.into());
        self
    }

    /// Writes the checkpoint (and the metrics log) every `n` steps, not only at the end.
    pub fn checkpoint_every(mut self, n: u64) -> Self {
        self.checkpoint_every = Some(n);
        self
    }

    /// The checkpoint interval given, if any.
    pub fn checkpoint_interval(&self) -> Option<u64> {
        self.checkpoint_every
    }

    /// Continues from the folder's checkpoint when there is one (a fresh run when there is
    /// none), refusing one whose run differs from this one in anything but `allowed`.
    pub fn resume(mut self, allowed: &[Section]) -> Self {
        self.resume = Some(allowed.to_vec());
        self
    }

    /// Trains data-parallel over `collective`'s ranks; rank 0 writes every output.
    pub fn collective(mut self, collective: Arc<dyn Collective>) -> Self {
        self.collective = collective;
        self
    }

    /// Stops before the next step once `flag` is set, writing the last checkpoint and
    /// the record (the command line sets it on SIGINT, SIGTERM and SIGHUP).
    pub fn stop_when(mut self, flag: &'a AtomicBool) -> Self {
        self.stop = Some(flag);
        self
    }

    /// Watches every step (a progress bar, a log of one's own).
    pub fn observe(mut self, observer: &'a mut dyn Observer) -> Self {
        self.observers.push(observer);
        self
    }
}

impl std::fmt::Debug for RunOptions<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunOptions")
            .field("out", &self.out)
            .field("checkpoint_every", &self.checkpoint_every)
            .field("resume", &self.resume)
            .field("ranks", &self.collective.size())
            .field("observers", &self.observers.len())
            .finish()
    }
}
