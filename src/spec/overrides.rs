//! A spec with some of its values set from outside it (`suffice train SPEC --set
//! solver.seed=4`, `suffice.train(path, overrides={…})`): sweeps without edited copies.

use super::{Experiment, Registry};
use crate::error::{Error, Result};
use std::path::Path;

/// `key=value` as a command line gives it: the value read as TOML (`800`, `[64, 64]`,
/// `"cosine"`, `{ kind = "adam", lr = 1e-3 }`), a bare word as a string (`name=run2`).
///
/// ```
/// let (key, value) = suffice::spec::parse_override("solver.steps=800")?;
/// assert_eq!((key.as_str(), value.as_integer()), ("solver.steps", Some(800)));
/// let (_, name) = suffice::spec::parse_override("name=seed-2")?;
/// assert_eq!(name.as_str(), Some("seed-2"));
/// assert!(suffice::spec::parse_override("solver.steps").is_err());
/// # Ok::<(), suffice::Error>(())
/// ```
pub fn parse_override(arg: &str) -> Result<(String, toml::Value)> {
    let Some((key, value)) = arg.split_once('=') else {
        return Err(Error::invalid(
            "--set",
            format!("expected KEY=VALUE, got {}", crate::io::quote(arg)),
        ));
    };
    let (key, value) = (key.trim(), value.trim());
    let parsed = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    Ok((key.to_string(), parsed))
}

/// One step of a dotted key: a table's key, then the indices of arrays under it.
fn steps(key: &str) -> Option<Vec<(String, Vec<usize>)>> {
    key.split('.')
        .map(|part| {
            let (name, rest) = part.split_once('[').map_or((part, ""), |(n, r)| (n, r));
            let mut indices = Vec::new();
            for piece in rest.split('[').filter(|p| !p.is_empty()) {
                indices.push(piece.strip_suffix(']')?.parse().ok()?);
            }
            (!name.is_empty()).then(|| (name.to_string(), indices))
        })
        .collect()
}

/// Sets `key` (dotted, with `[i]` indices) in `table` to `value`; missing tables on the
/// way are made, missing array entries are an error.
fn set(table: &mut toml::Table, key: &str, value: toml::Value) -> Result<()> {
    let bad = |why: &str| Error::invalid(format!("--set {key}"), why.to_string());
    let path = steps(key).ok_or_else(|| bad("not a key (`a.b`, `a[0].b`)"))?;
    let mut here = table;
    let last = path.len() - 1;
    for (k, (name, indices)) in path.into_iter().enumerate() {
        if k == last && indices.is_empty() {
            here.insert(name, value);
            return Ok(());
        }
        let mut slot = here
            .entry(name)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        for (j, &i) in indices.iter().enumerate() {
            let len = slot.as_array().map(Vec::len);
            slot = match slot.as_array_mut().and_then(|a| a.get_mut(i)) {
                Some(s) => s,
                None => {
                    return Err(bad(&match len {
                        Some(n) => format!("index {i} of an array of {n}"),
                        None => "indexes a value that is not an array".into(),
                    }));
                }
            };
            if k == last && j == indices.len() - 1 {
                *slot = value;
                return Ok(());
            }
        }
        here = slot
            .as_table_mut()
            .ok_or_else(|| bad("goes through a value that is not a table"))?;
    }
    Ok(())
}

impl Experiment {
    /// [`Experiment::load`] with `overrides` set in the spec first, each by its dotted key
    /// (`solver.steps`, `model.hidden`, `problem.constraints[0].epsilon`, `name`), then
    /// every check of a spec file. The spec is read from the rewritten TOML, so an error's
    /// line counts in that text; its field and message are as for the file.
    pub fn load_with(
        path: impl AsRef<Path>,
        registry: &Registry,
        overrides: &[(String, toml::Value)],
    ) -> Result<Self> {
        let path = path.as_ref();
        let text = crate::io::read_text(path)?;
        Self::parse_with(&text, path, registry, overrides)
    }

    /// [`Experiment::parse`] with `overrides` set first, as [`Experiment::load_with`]
    /// sets them.
    pub fn parse_with(
        text: &str,
        path: &Path,
        registry: &Registry,
        overrides: &[(String, toml::Value)],
    ) -> Result<Self> {
        // A spec that does not parse is reported as it is, located in its text.
        let table = toml::from_str::<toml::Table>(text).ok();
        let Some(mut table) = table.filter(|_| !overrides.is_empty()) else {
            return Self::parse(text, path, registry);
        };
        for (key, value) in overrides {
            set(&mut table, key, value.clone())?;
        }
        let rewritten =
            toml::to_string(&table).map_err(|e| Error::invalid("--set", e.to_string()))?;
        Self::parse(&rewritten, path, registry).map_err(|e| match e {
            Error::Spec {
                file,
                line,
                column,
                field,
                message,
            } => Error::Spec {
                file,
                line,
                column,
                field,
                message: format!("{message} (in the spec with --set applied)"),
            },
            other => other,
        })
    }
}
