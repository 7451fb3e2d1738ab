//! `train` and `check` of a spec file: the library's `Experiment::run` with the
//! interpreter's lock released, Ctrl-C and a progress callback watched from the run.

use crate::convert::json;
use crate::model::Model;
use crate::spec::{Given, Spec, dataset, load};
use crate::{SufficeError, error};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use suffice::run::{RunOptions, Section};
use suffice::solver::{Observer, StepRecord};

/// How often a run looks for Ctrl-C: often enough to feel immediate, rarely enough that
/// taking the interpreter's lock costs nothing measurable.
const SIGNAL_CHECK: Duration = Duration::from_millis(50);

/// Watches a run from Python: signals (as the command line's SIGINT handler does, the run
/// stops before its next step and writes its record) and the progress callback.
struct Watch<'a> {
    stop: &'a AtomicBool,
    failure: &'a Mutex<Option<PyErr>>,
    progress: Option<&'a Py<PyAny>>,
    every: u64,
    checked: Instant,
}

impl Watch<'_> {
    fn fail(&self, e: PyErr) {
        if let Ok(mut slot) = self.failure.lock() {
            slot.get_or_insert(e);
        }
        self.stop.store(true, Ordering::SeqCst);
    }
}

impl Observer for Watch<'_> {
    fn observe(&mut self, r: &StepRecord) -> suffice::Result<()> {
        let report = self.progress.filter(|_| r.step.is_multiple_of(self.every));
        let signals = self.checked.elapsed() >= SIGNAL_CHECK;
        if report.is_none() && !signals {
            return Ok(());
        }
        Python::attach(|py| {
            if signals {
                self.checked = Instant::now();
                if let Err(e) = py.check_signals() {
                    self.fail(e);
                    return;
                }
            }
            if let Some(callback) = report {
                let call = || -> PyResult<()> {
                    let record = serde_json::to_value(r)
                        .map_err(|e| SufficeError::new_err(e.to_string()))?;
                    callback.call1(py, (json(py, &record)?,))?;
                    Ok(())
                };
                if let Err(e) = call() {
                    self.fail(e);
                }
            }
        });
        Ok(())
    }
}

fn section(name: &str) -> PyResult<Section> {
    Ok(match name {
        "problem" => Section::Problem,
        "solver" => Section::Solver,
        "data" => Section::Data,
        "split" => Section::Split,
        "device" => Section::Device,
        other => {
            return Err(SufficeError::new_err(format!(
                "allow_changed: `{other}` is none of problem, solver, data, split, device"
            )));
        }
    })
}

/// Trains a spec as `suffice train SPEC` does (the same files, byte for byte) and returns
/// `(record, model)`: the record as `report.json` holds it, plus `text`, `resumed`,
/// `interrupted` and `notes`. Ctrl-C stops the run before its next step; its checkpoint
/// and record are written, then `KeyboardInterrupt` is raised.
#[pyfunction]
#[pyo3(signature = (spec, out=None, *, overrides=None, resume=false, allow_changed=Vec::new(), checkpoint_every=None, data=None, device=None, state=None, action=None, target=None, test=None, columns=None, progress=None, progress_every=100))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn train<'py>(
    py: Python<'py>,
    spec: &Bound<'py, PyAny>,
    out: Option<PathBuf>,
    overrides: Option<&Bound<'py, PyDict>>,
    resume: bool,
    allow_changed: Vec<String>,
    checkpoint_every: Option<u64>,
    data: Option<PathBuf>,
    device: Option<String>,
    state: Option<&Bound<'py, PyAny>>,
    action: Option<&Bound<'py, PyAny>>,
    target: Option<&Bound<'py, PyAny>>,
    test: Option<(Bound<'py, PyAny>, Bound<'py, PyAny>, Bound<'py, PyAny>)>,
    columns: Option<&Bound<'py, PyDict>>,
    progress: Option<Py<PyAny>>,
    progress_every: u64,
) -> PyResult<(Bound<'py, PyDict>, Model)> {
    let spec = Spec::from_python(spec)?;
    let overrides = crate::spec::overrides(overrides)?;
    let given = match (state, action, target) {
        (Some(s), Some(a), Some(f)) => Some(Given {
            rows: dataset([s, a, f], columns, "")?,
            test: test
                .map(|(s, a, f)| dataset([&s, &a, &f], columns, "test."))
                .transpose()?,
        }),
        (None, None, None) if test.is_none() => None,
        _ => {
            return Err(SufficeError::new_err(
                "state, action, target: give all three arrays (and `test` only with them)",
            ));
        }
    };
    let allowed = allow_changed
        .iter()
        .map(|s| section(s))
        .collect::<PyResult<Vec<_>>>()?;
    if !resume && !allowed.is_empty() {
        return Err(SufficeError::new_err(
            "allow_changed: only with resume=True",
        ));
    }
    if progress_every == 0 {
        return Err(SufficeError::new_err("progress_every: expected at least 1"));
    }
    let stop = AtomicBool::new(false);
    let failure = Mutex::new(None);
    let run = py.detach(|| {
        let exp = load(&spec, &overrides, data.as_ref(), given, device.as_deref())?;
        let mut watch = Watch {
            stop: &stop,
            failure: &failure,
            progress: progress.as_ref(),
            every: progress_every,
            checked: Instant::now(),
        };
        let mut options = RunOptions::default().stop_when(&stop).observe(&mut watch);
        if let Some(o) = out {
            options = options.out(o);
        }
        if let Some(n) = checkpoint_every {
            options = options.checkpoint_every(n);
        }
        if resume {
            options = options.resume(&allowed);
        }
        let record = exp.run(options)?;
        let m = &exp.spec().model;
        let mlp = (m.kind == suffice::spec::schema::ModelKind::Mlp && m.residual.is_none())
            .then_some(m.activation);
        Ok::<_, suffice::Error>((record, exp.device()?, mlp))
    });
    // A callback's exception or Ctrl-C comes first: the run stopped for it.
    if let Some(e) = failure.into_inner().ok().flatten() {
        return Err(e);
    }
    let (record, dev, mlp) = run.map_err(error)?;
    let doc = json(py, &record.json())?.cast_into::<PyDict>()?;
    doc.set_item("text", record.text())?;
    doc.set_item("resumed", record.resumed)?;
    doc.set_item("interrupted", record.interrupted())?;
    doc.set_item("feasible", record.report.feasible())?;
    doc.set_item("notes", &record.notes)?;
    let model = Model::new(record.model, record.varmap, record.columns, dev, mlp);
    Ok((doc, model))
}

/// Checks a spec as `suffice check SPEC` does (schema, values, names, the data against
/// the problem, memory): `{"rows", "parameters", "bytes", "data_found",
/// "far_above_epsilon"}`, the last the constraints starting over 100 × their ε.
#[pyfunction]
#[pyo3(signature = (spec, *, overrides=None, data=None))]
pub(crate) fn check<'py>(
    py: Python<'py>,
    spec: &Bound<'py, PyAny>,
    overrides: Option<&Bound<'py, PyDict>>,
    data: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let spec = Spec::from_python(spec)?;
    let overrides = crate::spec::overrides(overrides)?;
    let pre = py
        .detach(|| {
            let exp = load(&spec, &overrides, data.as_ref(), None, None)?;
            exp.output_dir()?;
            exp.device()?;
            exp.preflight()
        })
        .map_err(error)?;
    let dict = PyDict::new(py);
    dict.set_item("data_found", pre.data_found)?;
    dict.set_item("rows", pre.rows)?;
    dict.set_item("parameters", pre.parameters)?;
    dict.set_item("bytes", pre.bytes)?;
    let far = serde_json::to_value(&pre.far_above_epsilon)
        .map_err(|e| crate::SufficeError::new_err(e.to_string()))?;
    dict.set_item("far_above_epsilon", crate::convert::json(py, &far)?)?;
    Ok(dict)
}
