//! A trained model in Python: predictions on NumPy arrays, its weights in and out as a
//! dict of arrays.

use crate::convert::rows;
use crate::{SufficeError, error};
use candle_core::{Device, Tensor};
use candle_nn::{Module, VarMap};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use suffice::data::Columns;
use suffice::model::BoxModel;

/// A model trained by `suffice.train`: `predict(state, action)` and its weights.
#[pyclass(module = "suffice._native", frozen)]
pub struct Model {
    model: BoxModel,
    varmap: VarMap,
    columns: Columns,
    device: Device,
    /// The hidden activation when the model is the spec's MLP alone (no residual base, no
    /// custom model): then it has a host form for the controllers.
    mlp: Option<suffice::model::Activation>,
}

impl Model {
    /// The model's input from `state` and `action` arrays: each row's state, then its
    /// action; `(rows, values)`.
    fn input(
        &self,
        state: &Bound<'_, PyAny>,
        action: &Bound<'_, PyAny>,
    ) -> PyResult<(usize, Vec<f32>)> {
        let (ns, na) = (self.columns.state.len(), self.columns.action.len());
        let (n, _, s) = rows("state", state, Some(ns))?;
        let (m, _, a) = rows("action", action, Some(na))?;
        if n != m {
            return Err(SufficeError::new_err(format!(
                "state has {n} rows and action {m}: one action per state"
            )));
        }
        let mut input = Vec::with_capacity(n * (ns + na));
        for i in 0..n {
            input.extend_from_slice(&s[i * ns..(i + 1) * ns]);
            input.extend_from_slice(&a[i * na..(i + 1) * na]);
        }
        Ok((n, input))
    }

    /// The model on `n` rows of input: its outputs, row-major.
    fn forward(&self, input: Vec<f32>, n: usize) -> candle_core::Result<Vec<f32>> {
        let width = self.columns.state.len() + self.columns.action.len();
        let x = Tensor::from_vec(input, (n, width), &self.device)?;
        self.model.forward(&x)?.flatten_all()?.to_vec1::<f32>()
    }

    pub(crate) fn new(
        model: BoxModel,
        varmap: VarMap,
        columns: Columns,
        device: Device,
        mlp: Option<suffice::model::Activation>,
    ) -> Self {
        Model {
            model,
            varmap,
            columns,
            device,
            mlp,
        }
    }

    /// The columns' widths: `(state, action, target)`.
    pub(crate) fn widths(&self) -> (usize, usize, usize) {
        let c = &self.columns;
        (c.state.len(), c.action.len(), c.target.len())
    }

    /// The network on the host (`f32` weights, no autograd), for the controllers: only
    /// for the spec's MLP, a standardised one's statistics folded in.
    pub(crate) fn host(&self) -> PyResult<suffice::model::HostMlp> {
        let Some(activation) = self.mlp else {
            return Err(SufficeError::new_err(
                "model: a controller plans through the spec's MLP (`[model] kind = \"mlp\"` \
                 without `residual`); this model is another",
            ));
        };
        suffice::model::host_mlp(&self.varmap, "net", activation).map_err(error)
    }
}

fn candle(e: candle_core::Error) -> PyErr {
    error(suffice::Error::from(e))
}

#[pymethods]
impl Model {
    /// The predicted target of each row of `state` (rows, state columns) and `action`
    /// (rows, action columns), float32 or float64: a float32 array (rows, target columns).
    fn predict<'py>(
        &self,
        py: Python<'py>,
        state: &Bound<'py, PyAny>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (n, input) = self.input(state, action)?;
        let out = py.detach(|| self.forward(input, n)).map_err(candle)?;
        let width = self.columns.target.len();
        Ok(PyArray1::from_vec(py, out).reshape([n, width])?.into_any())
    }

    /// For the overhead benchmark (`benches/baseline/python_overhead.py`): seconds per call of what
    /// `predict` does in Rust for these rows (rows to a tensor, forward, back to the
    /// host), timed over `calls` calls inside Rust.
    fn _time_predict(
        &self,
        state: &Bound<'_, PyAny>,
        action: &Bound<'_, PyAny>,
        calls: usize,
    ) -> PyResult<f64> {
        let (n, input) = self.input(state, action)?;
        let calls = calls.max(1);
        let start = std::time::Instant::now();
        for _ in 0..calls {
            let rows = std::hint::black_box(input.clone());
            std::hint::black_box(self.forward(rows, n).map_err(candle)?);
        }
        Ok(start.elapsed().as_secs_f64() / calls as f64)
    }

    /// The weights by name (`net.l0.weight`, `net.a0.alpha`, …), each a float32 array of
    /// the variable's shape (linear weights `(out, in)`, as `torch.nn.Linear`'s). With
    /// `torch_names`, PReLU slopes are named as `torch.nn.PReLU` names its parameter
    /// (`net.a0.weight`), so the dict loads into the same MLP written with PyTorch's layers.
    #[pyo3(signature = (*, torch_names=false))]
    fn state_dict<'py>(&self, py: Python<'py>, torch_names: bool) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        for (name, var) in suffice::model::vars_by_name(&self.varmap).map_err(error)? {
            let name = match name.strip_suffix(".alpha") {
                Some(layer) if torch_names => format!("{layer}.weight"),
                _ => name,
            };
            let t = var.as_tensor();
            let values = t
                .to_dtype(candle_core::DType::F32)
                .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
                .map_err(candle)?;
            let array = PyArray1::from_vec(py, values).reshape(t.dims())?;
            dict.set_item(name, array)?;
        }
        Ok(dict)
    }

    /// Sets every weight from `weights` (a dict as `state_dict` gives, with either naming
    /// of the PReLU slopes): the same names, each array of the variable's shape, every
    /// value finite; nothing is set unless all are.
    fn load_state_dict(&self, weights: &Bound<'_, PyDict>) -> PyResult<()> {
        let vars = suffice::model::vars_by_name(&self.varmap).map_err(error)?;
        // PyTorch's name for a slope (`net.a0.weight`) as the model's (`net.a0.alpha`).
        let renamed = PyDict::new(weights.py());
        for (key, value) in weights.iter() {
            let key: String = key.extract()?;
            let ours = match key.strip_suffix(".weight") {
                Some(layer)
                    if !vars.iter().any(|(n, _)| *n == key)
                        && vars.iter().any(|(n, _)| *n == format!("{layer}.alpha")) =>
                {
                    format!("{layer}.alpha")
                }
                _ => key,
            };
            if renamed.contains(&ours)? {
                return Err(SufficeError::new_err(format!(
                    "weights: `{ours}` is given under both of its names"
                )));
            }
            renamed.set_item(ours, value)?;
        }
        let weights = &renamed;
        let mut unknown: Vec<String> = Vec::new();
        for key in weights.keys() {
            let key: String = key.extract()?;
            if !vars.iter().any(|(n, _)| *n == key) {
                unknown.push(key);
            }
        }
        if !unknown.is_empty() {
            return Err(SufficeError::new_err(format!(
                "weights: no variable named {unknown:?} in this model"
            )));
        }
        let mut new = Vec::with_capacity(vars.len());
        for (name, var) in &vars {
            let Some(array) = weights.get_item(name)? else {
                return Err(SufficeError::new_err(format!(
                    "weights: `{name}` is missing"
                )));
            };
            let dims = var.as_tensor().dims().to_vec();
            let flat = array.call_method1("reshape", (-1, 1))?;
            let (count, _, values) = rows(&format!("weights[{name:?}]"), &flat, Some(1))?;
            let shape: Vec<usize> = array.getattr("shape")?.extract()?;
            if shape != dims || count != dims.iter().product::<usize>() {
                return Err(SufficeError::new_err(format!(
                    "weights[{name:?}]: expected shape {dims:?}, got {shape:?}"
                )));
            }
            let t = Tensor::from_vec(values, dims, var.as_tensor().device())
                .and_then(|t| t.to_dtype(var.as_tensor().dtype()))
                .map_err(candle)?;
            new.push((var, t));
        }
        for (var, t) in new {
            var.set(&t).map_err(candle)?;
        }
        Ok(())
    }

    /// The column names the model was trained on: `{"state": […], "action": […],
    /// "target": […]}`.
    #[getter]
    fn columns<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let dict = PyDict::new(py);
        dict.set_item("state", &self.columns.state)?;
        dict.set_item("action", &self.columns.action)?;
        dict.set_item("target", &self.columns.target)?;
        Ok(dict)
    }

    fn __repr__(&self) -> String {
        format!(
            "Model(state={:?}, action={:?}, target={:?})",
            self.columns.state, self.columns.action, self.columns.target
        )
    }
}
