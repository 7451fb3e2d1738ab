//! Values across the edge: JSON records as Python objects, NumPy arrays as host rows.

use crate::SufficeError;
use numpy::{PyArrayDyn, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};

/// A JSON value as the Python object `json.loads` would give (non-finite numbers cannot
/// occur: the library's records serialise them as `null`).
pub(crate) fn json<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => match (n.as_u64(), n.as_i64(), n.as_f64()) {
            (Some(u), _, _) => u.into_pyobject(py)?.into_any(),
            (None, Some(i), _) => i.into_pyobject(py)?.into_any(),
            (None, None, Some(f)) => f.into_pyobject(py)?.into_any(),
            _ => return Err(SufficeError::new_err(format!("unreadable number {n}"))),
        },
        Value::String(s) => s.into_pyobject(py)?.into_any(),
        Value::Array(a) => {
            let list = PyList::empty(py);
            for x in a {
                list.append(json(py, x)?)?;
            }
            list.into_any()
        }
        Value::Object(o) => {
            let dict = PyDict::new(py);
            for (k, x) in o {
                dict.set_item(k, json(py, x)?)?;
            }
            dict.into_any()
        }
    })
}

/// A 2-D NumPy array of `float32` or `float64` as `(rows, columns, row-major f32
/// values)`: one copy, into the values a tensor is made from. `name` is the argument's,
/// for the error; `columns`, when given, is the width it must have.
pub(crate) fn rows(
    name: &str,
    array: &Bound<'_, PyAny>,
    columns: Option<usize>,
) -> PyResult<(usize, usize, Vec<f32>)> {
    let shape_of = |a: &Bound<'_, PyAny>| -> String {
        a.getattr("shape")
            .and_then(|s| s.str().map(|s| s.to_string()))
            .unwrap_or_else(|_| "?".into())
    };
    let refuse = |what: String| SufficeError::new_err(format!("{name}: {what}"));
    let (dims, values): (Vec<usize>, Vec<f32>) = if let Ok(a) = array.cast::<PyArrayDyn<f32>>() {
        let a = a.readonly();
        (a.shape().to_vec(), a.as_array().iter().copied().collect())
    } else if let Ok(a) = array.cast::<PyArrayDyn<f64>>() {
        let a = a.readonly();
        let values = a.as_array().iter().map(|&v| v as f32).collect();
        (a.shape().to_vec(), values)
    } else {
        let dtype = array
            .getattr("dtype")
            .and_then(|d| d.str().map(|s| s.to_string()))
            .unwrap_or_else(|_| array.get_type().to_string());
        return Err(refuse(format!(
            "expected a NumPy array of float32 or float64, got {dtype} of shape {}",
            shape_of(array)
        )));
    };
    let &[n, d] = dims.as_slice() else {
        return Err(refuse(format!(
            "expected a 2-D array (rows, columns), got shape {dims:?}"
        )));
    };
    if let Some(want) = columns.filter(|&w| w != d) {
        return Err(refuse(format!(
            "expected {want} columns, got shape ({n}, {d})"
        )));
    }
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(refuse(format!(
            "row {}, column {}: {} is not a finite float32",
            i / d.max(1),
            i % d.max(1),
            values[i]
        )));
    }
    Ok((n, d, values))
}

/// A Python value as TOML: dicts as tables, lists and tuples as arrays, `str`, `bool`,
/// `int`, `float`. `at` is the key path so far, for the error (`None` has no TOML form).
pub(crate) fn toml(at: &str, v: &Bound<'_, PyAny>) -> PyResult<toml::Value> {
    let refuse = |what: String| SufficeError::new_err(format!("spec: `{at}`: {what}"));
    Ok(if let Ok(d) = v.cast::<PyDict>() {
        let mut table = toml::Table::new();
        for (k, x) in d.iter() {
            let key: String = k
                .extract()
                .map_err(|_| refuse(format!("the key {k} is not a string")))?;
            let path = if at.is_empty() {
                key.clone()
            } else {
                format!("{at}.{key}")
            };
            table.insert(key, toml(&path, &x)?);
        }
        toml::Value::Table(table)
    } else if v.is_instance_of::<PyList>() || v.is_instance_of::<PyTuple>() {
        let items = v
            .try_iter()?
            .enumerate()
            .map(|(i, x)| toml(&format!("{at}[{i}]"), &x?))
            .collect::<PyResult<Vec<_>>>()?;
        toml::Value::Array(items)
    } else if v.is_instance_of::<PyString>() {
        toml::Value::String(v.extract()?)
    } else if v.is_instance_of::<PyBool>() {
        toml::Value::Boolean(v.extract()?)
    } else if v.is_instance_of::<PyInt>() {
        toml::Value::Integer(
            v.extract()
                .map_err(|_| refuse(format!("{v} does not fit a 64-bit integer")))?,
        )
    } else if v.is_instance_of::<PyFloat>() {
        toml::Value::Float(v.extract()?)
    } else if let Ok(i) = v.extract::<i64>() {
        // NumPy's integers (they have `__index__`).
        toml::Value::Integer(i)
    } else if let Ok(f) = v.extract::<f64>() {
        toml::Value::Float(f)
    } else {
        return Err(refuse(format!(
            "a {} has no TOML form (give a dict, list, str, bool, int or float)",
            v.get_type()
        )));
    })
}
