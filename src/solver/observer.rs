//! Observers: what a run tells the outside world, step by step.

use super::primal_dual::StepRecord;
use super::report::Report;
use crate::error::Result;
use std::path::PathBuf;

/// What observers are told before the first step.
#[derive(Clone, Debug)]
pub struct RunInfo {
    /// Constraint names, in order.
    pub constraints: Vec<String>,
    /// Their tolerances.
    pub tolerances: Vec<f64>,
    /// The step limit of the run.
    pub max_steps: u64,
}

/// Receives every step of a run.
pub trait Observer {
    /// Called once before the first step.
    fn start(&mut self, _info: &RunInfo) -> Result<()> {
        Ok(())
    }
    /// Called after every step.
    fn observe(&mut self, record: &StepRecord) -> Result<()>;
    /// Called just before every checkpoint is written (and before the last one), so an
    /// observer that keeps a file can bring it up to the checkpoint's step: a run killed
    /// after the checkpoint loses none of its record.
    fn checkpoint(&mut self) -> Result<()> {
        Ok(())
    }
    /// Called after each validation scoring ([`super::Trainer::validate`]) at `step`.
    fn validated(&mut self, _step: u64, _scores: &crate::problem::Scores) -> Result<()> {
        Ok(())
    }
    /// Called once with the final report.
    fn finish(&mut self, _report: &Report) -> Result<()> {
        Ok(())
    }
}

impl<F: FnMut(&StepRecord) -> Result<()>> Observer for F {
    fn observe(&mut self, record: &StepRecord) -> Result<()> {
        self(record)
    }
}

/// Keeps every record in memory.
#[derive(Clone, Debug, Default)]
pub struct History {
    /// Constraint names.
    pub constraints: Vec<String>,
    /// One record per step.
    pub records: Vec<StepRecord>,
    /// Each validation scoring: its step, objective and whether every constraint was met.
    pub validation: Vec<(u64, Option<f64>, bool)>,
}

impl Observer for History {
    fn validated(&mut self, step: u64, scores: &crate::problem::Scores) -> Result<()> {
        self.validation
            .push((step, scores.objective(), scores.all_met()));
        Ok(())
    }
    fn start(&mut self, info: &RunInfo) -> Result<()> {
        self.constraints = info.constraints.clone();
        Ok(())
    }
    fn observe(&mut self, record: &StepRecord) -> Result<()> {
        self.records.push(record.clone());
        Ok(())
    }
}

impl History {
    /// The history as CSV: `step,objective,lagrangian,<name>,lambda_<name>,...`; a name
    /// with a comma, a quote or a line break is quoted as CSV quotes it.
    pub fn to_csv(&self) -> String {
        let mut out = String::from("step,objective,lagrangian");
        for n in &self.constraints {
            out.push(',');
            out.push_str(&csv_field(n));
            out.push(',');
            out.push_str(&csv_field(&format!("lambda_{n}")));
        }
        out.push('\n');
        for r in &self.records {
            out.push_str(&format!("{},{},{}", r.step, r.objective, r.lagrangian));
            for (c, l) in r.constraints.iter().zip(&r.lambda) {
                out.push_str(&format!(",{c},{l}"));
            }
            out.push('\n');
        }
        out
    }
}

/// Writes the history to a CSV file, whole, every `every` steps and at the end, so the
/// file on disk is never half-written.
pub struct CsvLog {
    path: PathBuf,
    every: u64,
    history: History,
    /// Records on disk after the last write: a checkpoint at a flush step writes once.
    written: Option<usize>,
}

impl CsvLog {
    /// A log to `path`, rewritten every 1000 steps.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        CsvLog {
            path: path.into(),
            every: 1000,
            history: History::default(),
            written: None,
        }
    }

    /// Sets how often the file is rewritten.
    pub fn every(mut self, steps: u64) -> Self {
        self.every = steps.max(1);
        self
    }

    /// Keeps the rows of an existing log up to `step` (to resume a run whose log this is).
    /// The file must be a regular file of at most 1 GiB whose rows are numbers; `start`
    /// then checks that they have this run's columns.
    pub fn resume_from(mut self, step: u64) -> Result<Self> {
        if !self.path.exists() {
            return Ok(self);
        }
        let bytes = crate::io::read_bytes(&self.path, 1 << 30)?;
        let origin = self.path.display().to_string();
        let bad = |row: usize, reason: &str| crate::Error::Data {
            origin: origin.clone(),
            row,
            column: "<row>".into(),
            reason: reason.into(),
        };
        let mut rdr = ::csv::ReaderBuilder::new()
            .has_headers(true)
            .flexible(true)
            .from_reader(bytes.as_slice());
        for (i, record) in rdr.byte_records().enumerate() {
            let row = i + 2;
            let record = record.map_err(|_| bad(row, "not CSV"))?;
            let v: Vec<f64> = record
                .iter()
                .map(|x| {
                    std::str::from_utf8(x)
                        .ok()
                        .and_then(|t| t.parse::<f64>().ok())
                })
                .collect::<Option<_>>()
                .ok_or_else(|| bad(row, "not a number"))?;
            if v.len() < 3 || v.len().is_multiple_of(2) {
                return Err(bad(row, "wrong width"));
            }
            if !(v[0] >= 0.0 && v[0].fract() == 0.0 && v[0] < u64::MAX as f64) {
                return Err(bad(row, "its step is not a whole number of steps"));
            }
            // Each constraint: its value, then its multiplier.
            let pairs = &v[3..];
            let rec = StepRecord {
                step: v[0] as u64,
                objective: v[1],
                lagrangian: v[2],
                constraints: pairs.iter().step_by(2).copied().collect(),
                lambda: pairs.iter().skip(1).step_by(2).copied().collect(),
            };
            if rec.step <= step {
                self.history.records.push(rec);
            }
        }
        Ok(self)
    }

    /// The records kept from the log (to resume a run's history and its diagnosis).
    pub fn records(&self) -> &[StepRecord] {
        &self.history.records
    }

    fn flush(&mut self) -> Result<()> {
        let n = self.history.records.len();
        if self.written == Some(n) {
            return Ok(());
        }
        crate::io::write_atomic(&self.path, self.history.to_csv().as_bytes())?;
        self.written = Some(n);
        Ok(())
    }
}

impl Observer for CsvLog {
    fn start(&mut self, info: &RunInfo) -> Result<()> {
        let m = info.constraints.len();
        if let Some((i, r)) = self
            .history
            .records
            .iter()
            .enumerate()
            .find(|(_, r)| r.constraints.len() != m)
        {
            return Err(crate::Error::Data {
                origin: self.path.display().to_string(),
                row: i + 2,
                column: "<row>".into(),
                reason: format!(
                    "{} constraint columns for a run with {m}: another run's log?",
                    r.constraints.len()
                ),
            });
        }
        self.history.constraints = info.constraints.clone();
        Ok(())
    }
    fn checkpoint(&mut self) -> Result<()> {
        self.flush()
    }
    fn observe(&mut self, record: &StepRecord) -> Result<()> {
        self.history.observe(record)?;
        if record.step.is_multiple_of(self.every) {
            self.flush()
        } else {
            Ok(())
        }
    }
    fn finish(&mut self, _report: &Report) -> Result<()> {
        self.flush()
    }
}

/// One CSV field: quoted (quotes doubled) when it holds a comma, a quote or a line break.
fn csv_field(text: &str) -> String {
    if text.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// Prints a progress line to stderr every `every` steps.
pub struct Progress {
    every: u64,
    max_steps: u64,
    label: String,
    started: std::time::Instant,
}

impl Progress {
    /// Progress every `every` steps, each line starting with `label`.
    pub fn every(every: u64, label: impl Into<String>) -> Self {
        Progress {
            every: every.max(1),
            max_steps: 0,
            label: label.into(),
            started: std::time::Instant::now(),
        }
    }
}

impl Observer for Progress {
    fn start(&mut self, info: &RunInfo) -> Result<()> {
        self.max_steps = info.max_steps;
        self.started = std::time::Instant::now();
        Ok(())
    }
    fn observe(&mut self, r: &StepRecord) -> Result<()> {
        if r.step.is_multiple_of(self.every) || r.step == self.max_steps {
            let secs = self.started.elapsed().as_secs_f64();
            let eta = secs / r.step as f64 * self.max_steps.saturating_sub(r.step) as f64;
            eprintln!(
                "{} step {}/{} ({:.0}%) objective {:.4e} constraints {:.3?} λ {:.3?}  {:.1}s, eta {:.0}s",
                self.label,
                r.step,
                self.max_steps,
                100.0 * r.step as f64 / self.max_steps.max(1) as f64,
                r.objective,
                r.constraints,
                r.lambda,
                secs,
                eta
            );
        }
        Ok(())
    }
}
