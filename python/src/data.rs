//! The crate's readers from Python: a data set file, an episode log in any format, or
//! NumPy rows checked as the core checks them, each as `(state, action, target)` arrays
//! with their column names. Files go through the core's input gate; every refusal is a
//! `SufficeError` with the core's located message.

use crate::{SufficeError, error};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use std::path::PathBuf;
use suffice::data::episodes::{EpisodeColumns, Label, Transitions};
use suffice::data::{Block, Columns, Dataset};

const BLOCKS: [(&str, Block); 3] = [
    ("state", Block::State),
    ("action", Block::Action),
    ("target", Block::Target),
];

/// `{"state", "action", "target"}` as `float32` arrays `(rows, columns)` and `"columns"`
/// naming each block's columns.
fn arrays<'py>(py: Python<'py>, d: &Dataset) -> PyResult<Bound<'py, PyDict>> {
    let out = PyDict::new(py);
    let names = PyDict::new(py);
    for (key, block) in BLOCKS {
        let t = d.table(block);
        let a = PyArray1::from_slice(py, t.values()).reshape([d.len(), t.dim()])?;
        out.set_item(key, a)?;
        names.set_item(key, t.names().to_vec())?;
    }
    out.set_item("columns", names)?;
    Ok(out)
}

/// A CSV file (its `state`, `action` and `target` columns) or a safetensors data set
/// (its own column names) as arrays.
#[pyfunction]
#[pyo3(signature = (path, *, state=None, action=None, target=None))]
pub fn read_rows<'py>(
    py: Python<'py>,
    path: PathBuf,
    state: Option<Vec<String>>,
    action: Option<Vec<String>>,
    target: Option<Vec<String>>,
) -> PyResult<Bound<'py, PyDict>> {
    let safetensors = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("safetensors"));
    let d = if safetensors {
        py.detach(|| Dataset::from_safetensors(&path).map(|(d, _)| d))
    } else {
        let (Some(s), Some(a), Some(t)) = (state, action, target) else {
            return Err(SufficeError::new_err(format!(
                "{}: a CSV file needs `state`, `action` and `target` column names",
                path.display()
            )));
        };
        let columns = Columns::new(s, a, t);
        py.detach(|| Dataset::from_csv(&path, &columns))
    }
    .map_err(error)?;
    arrays(py, &d)
}

/// An episode log (CSV, `.npz`, a folder of `.npy`, Parquet, a LeRobot data set) made
/// into transitions, as `data = { kind = "episodes", … }` makes it: the arrays, each
/// row's `episode` (its position among the log's episodes) and the `summary`.
#[pyfunction]
#[pyo3(signature = (path, *, state, action, episode="episode_index".to_string(), order=None, done=None, label="delta", horizon=1))]
#[allow(clippy::too_many_arguments)]
pub fn read_episodes<'py>(
    py: Python<'py>,
    path: PathBuf,
    state: Vec<String>,
    action: Vec<String>,
    episode: String,
    order: Option<String>,
    done: Option<String>,
    label: &str,
    horizon: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let label = match label {
        "delta" => Label::Delta,
        "next_state" => Label::NextState,
        other => {
            return Err(SufficeError::new_err(format!(
                "label: `{other}` is neither \"delta\" nor \"next_state\""
            )));
        }
    };
    let columns = EpisodeColumns {
        state,
        action,
        episode,
        order,
        done,
    };
    let t = py
        .detach(|| Transitions::from_path(&path, &columns, label, horizon))
        .map_err(error)?;
    let out = arrays(py, &t.data)?;
    let episode: Vec<i64> = t.episode_of.iter().map(|&e| e as i64).collect();
    out.set_item("episode", PyArray1::from_vec(py, episode))?;
    let s = &t.summary;
    let summary = PyDict::new(py);
    summary.set_item("episodes", s.episodes)?;
    summary.set_item("rows", s.rows)?;
    summary.set_item("transitions", s.transitions)?;
    summary.set_item("at_episode_end", s.at_episode_end)?;
    summary.set_item("across_done", s.across_done)?;
    out.set_item("summary", summary)?;
    Ok(out)
}

/// NumPy rows checked as `train(state=…, action=…, target=…)` checks them (2-D
/// `float32`/`float64`, finite, one row per sample in each block, one unique name per
/// column; `s0…`, `a0…`, `f0…` by default) and given back as the `float32` arrays it
/// trains on.
#[pyfunction]
#[pyo3(signature = (state, action, target, columns=None))]
pub fn check_rows<'py>(
    py: Python<'py>,
    state: &Bound<'py, PyAny>,
    action: &Bound<'py, PyAny>,
    target: &Bound<'py, PyAny>,
    columns: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = crate::spec::dataset([state, action, target], columns, "")?;
    arrays(py, &d)
}
