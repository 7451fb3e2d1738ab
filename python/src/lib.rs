//! `suffice._native`: the Python module over the Rust core. The Python package `suffice`
//! (`python/suffice/__init__.py`) wraps it in plain classes; every function here calls the
//! library as a Rust program would (`Experiment::run` for training), so a run from Python
//! writes the bytes `suffice train` writes.

mod callback;
mod control;
mod convert;
mod data;
mod model;
mod spec;
mod train;

use pyo3::prelude::*;

/// The Rust allocations of the module (not Python's) go through mimalloc, as in the
/// `suffice` binary: training from Python runs at the command line's speed.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

pyo3::create_exception!(
    suffice,
    SufficeError,
    pyo3::exceptions::PyException,
    "A refused spec, data set, option or array: the message names the file, field, row or argument."
);

/// A library error as a Python exception, with the library's message (file, line, field).
pub(crate) fn error(e: suffice::Error) -> PyErr {
    SufficeError::new_err(e.to_string())
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("SufficeError", m.py().get_type::<SufficeError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(train::train, m)?)?;
    m.add_function(wrap_pyfunction!(train::check, m)?)?;
    m.add_function(wrap_pyfunction!(data::read_rows, m)?)?;
    m.add_function(wrap_pyfunction!(data::read_episodes, m)?)?;
    m.add_function(wrap_pyfunction!(data::check_rows, m)?)?;
    m.add_class::<model::Model>()?;
    m.add_class::<control::SqpPolicy>()?;
    m.add_class::<control::HorizonPolicy>()?;
    m.add_class::<control::ActionSolver>()?;
    Ok(())
}
