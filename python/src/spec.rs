//! What a Python call names as its run: a spec file or a dict, its data file or NumPy
//! rows, its device; all of it read by the core's own parser and gate.

use crate::{SufficeError, error};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use suffice::data::{Dataset, Table};
use suffice::spec::{Experiment, Registry};

/// A spec file, or a spec given as a dict (written as TOML; relative paths and the output
/// folder are taken from the working folder, and errors count lines in that TOML).
pub(crate) enum Spec {
    File(PathBuf),
    Text(String),
}

impl Spec {
    pub(crate) fn from_python(spec: &Bound<'_, PyAny>) -> PyResult<Spec> {
        if spec.is_instance_of::<PyDict>() {
            let table = crate::convert::toml("", spec)?;
            let text =
                toml::to_string(&table).map_err(|e| SufficeError::new_err(format!("spec: {e}")))?;
            return Ok(Spec::Text(text));
        }
        spec.extract::<PathBuf>().map(Spec::File).map_err(|_| {
            SufficeError::new_err(format!(
                "spec: expected a path or a dict, got {}",
                spec.get_type()
            ))
        })
    }
}

/// `overrides` (`{"solver.steps": 800}`) as the core's `(key, value)` pairs.
pub(crate) fn overrides(d: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<(String, toml::Value)>> {
    let Some(d) = d else {
        return Ok(Vec::new());
    };
    d.iter()
        .map(|(k, v)| {
            let key: String = k.extract().map_err(|_| {
                SufficeError::new_err(format!("overrides: the key {k} is not a string"))
            })?;
            let value = crate::convert::toml(&format!("overrides[{key:?}]"), &v)?;
            Ok((key, value))
        })
        .collect()
}

/// NumPy rows for a `kind = "given"` spec: the training rows and the test rows.
pub(crate) struct Given {
    pub(crate) rows: Dataset,
    pub(crate) test: Option<Dataset>,
}

/// One data set from `(state, action, target)` arrays with as many rows each; columns
/// `s0, s1, …`, `a0, …`, `f0, …` unless `columns` names them. `what` prefixes the
/// arrays' names in errors (`test.state`).
pub(crate) fn dataset(
    arrays: [&Bound<'_, PyAny>; 3],
    columns: Option<&Bound<'_, PyDict>>,
    what: &str,
) -> PyResult<Dataset> {
    let mut tables = Vec::with_capacity(3);
    let mut first = None;
    for (array, (block, prefix)) in
        arrays
            .iter()
            .zip([("state", "s"), ("action", "a"), ("target", "f")])
    {
        let label = format!("{what}{block}");
        let (n, d, values) = crate::convert::rows(&label, array, None)?;
        match first {
            Some(m) if m != n => {
                return Err(SufficeError::new_err(format!(
                    "{label}: {n} rows, {what}state {m}: one row of each per sample"
                )));
            }
            _ => first = Some(n),
        }
        let named = match columns {
            Some(c) => c.get_item(block)?,
            None => None,
        };
        let names: Vec<String> = match named {
            Some(names) => names.extract()?,
            None => (0..d).map(|j| format!("{prefix}{j}")).collect(),
        };
        if names.len() != d {
            return Err(SufficeError::new_err(format!(
                "columns[{block:?}]: {} names for the {d} columns of {label}",
                names.len()
            )));
        }
        tables.push(Table::new(names, values).map_err(error)?);
    }
    let (f, a, s) = (tables.pop(), tables.pop(), tables.pop());
    match (s, a, f) {
        (Some(s), Some(a), Some(f)) => Dataset::new(s, a, f).map_err(error),
        _ => Err(SufficeError::new_err("three blocks: state, action, target")),
    }
}

/// The spec read and checked, with the command line's overrides: another data file or
/// given rows, another device.
pub(crate) fn load(
    spec: &Spec,
    overrides: &[(String, toml::Value)],
    data: Option<&PathBuf>,
    given: Option<Given>,
    device: Option<&str>,
) -> suffice::Result<Experiment> {
    let registry = Registry::default();
    let mut exp = match spec {
        Spec::File(path) => Experiment::load_with(path, &registry, overrides)?,
        Spec::Text(text) => {
            let here = std::env::current_dir().map_err(|e| suffice::Error::io(".", e))?;
            Experiment::parse_with(text, &here.join("<spec dict>"), &registry, overrides)?
        }
    };
    if let Some(d) = data {
        exp.set_data_path(d)?;
    }
    if let Some(g) = given {
        exp.set_rows(g.rows, g.test)?;
    }
    if let Some(d) = device {
        let d = d
            .parse()
            .map_err(|e: suffice::Error| suffice::Error::invalid("device", e.to_string()))?;
        exp.set_device(d);
    }
    Ok(exp)
}
