//! Python callables as costs, the slower path beside the declared ones: the declared
//! tracking problem (the model, the bounds, the quadratic costs) with a user's stage and
//! final costs added, each called with the interpreter's lock for every expansion.

use pyo3::prelude::*;
use suffice::control::{Expansion, HostHorizonProblem, Tracking};

/// The declared problem and the user's costs. A callable's exception is kept here and
/// raised when the decision returns (the solver sees only that the cost failed).
pub(crate) struct Costed {
    pub tracking: Tracking,
    stage: Option<Py<PyAny>>,
    terminal: Option<Py<PyAny>>,
    pub failure: Option<PyErr>,
}

impl Costed {
    pub(crate) fn new(
        tracking: Tracking,
        stage: Option<Py<PyAny>>,
        terminal: Option<Py<PyAny>>,
    ) -> Self {
        Costed {
            tracking,
            stage,
            terminal,
            failure: None,
        }
    }

    /// Adds `f(t, state, action)`'s (a stage's) or `f(state)`'s (the final state's)
    /// `(value, gradient[, hessian])` over `width` components into `e`.
    #[allow(clippy::too_many_arguments)]
    fn add(
        failure: &mut Option<PyErr>,
        name: &str,
        f: &Py<PyAny>,
        stage: Option<(usize, &[f64])>,
        state: &[f64],
        width: usize,
        e: &mut Expansion,
    ) -> suffice::Result<()> {
        let got = Python::attach(|py| -> PyResult<(f64, Vec<f64>, Option<Vec<f64>>)> {
            let out = match stage {
                Some((t, action)) => f.call1(py, (t, state.to_vec(), action.to_vec()))?,
                None => f.call1(py, (state.to_vec(),))?,
            };
            let out = out.bind(py);
            let (value, gradient, hessian): (f64, Vec<f64>, Option<Bound<'_, PyAny>>) =
                match out.len()? {
                    2 => {
                        let (v, g) = out.extract::<(f64, Vec<f64>)>()?;
                        (v, g, None)
                    }
                    _ => out.extract()?,
                };
            let hessian = match hessian {
                None => None,
                Some(h) if h.is_none() => None,
                Some(h) => Some(match h.extract::<Vec<Vec<f64>>>() {
                    Ok(rows) => rows.concat(),
                    Err(_) => h.extract::<Vec<f64>>()?,
                }),
            };
            Ok((value, gradient, hessian))
        });
        let (value, gradient, hessian) = match got {
            Ok(v) => v,
            Err(err) => {
                let message = format!("{name} raised {err}");
                failure.get_or_insert(err);
                return Err(suffice::Error::invalid(name, message));
            }
        };
        if gradient.len() != width {
            return Err(suffice::Error::invalid(
                name,
                format!(
                    "returned a gradient of {} values for {width}",
                    gradient.len()
                ),
            ));
        }
        if let Some(h) = &hessian
            && h.len() != width * width
        {
            return Err(suffice::Error::invalid(
                name,
                format!(
                    "returned a Hessian of {} values for {width} × {width}",
                    h.len()
                ),
            ));
        }
        let finite = value.is_finite()
            && gradient.iter().all(|v| v.is_finite())
            && hessian.iter().flatten().all(|v| v.is_finite());
        if !finite {
            return Err(suffice::Error::invalid(name, "returned a non-finite value"));
        }
        e.cost += value;
        e.gradient
            .iter_mut()
            .zip(&gradient)
            .for_each(|(a, b)| *a += b);
        if let Some(h) = hessian {
            e.hessian.iter_mut().zip(&h).for_each(|(a, b)| *a += b);
        }
        Ok(())
    }
}

impl HostHorizonProblem for Costed {
    fn state_dim(&self) -> usize {
        self.tracking.state_dim()
    }
    fn stage_constraints(&self) -> usize {
        self.tracking.stage_constraints()
    }
    fn final_constraints(&self) -> usize {
        self.tracking.final_constraints()
    }
    fn linearize(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> suffice::Result<()> {
        self.tracking.linearize(t, state, action, next, jac)
    }
    fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> suffice::Result<()> {
        self.tracking.curvature(t, p, hess)
    }
    fn step(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut Vec<f64>,
    ) -> suffice::Result<()> {
        self.tracking.step(t, state, action, next, jac)
    }
    fn step_vjp(
        &mut self,
        t: usize,
        p: &[f64],
        jac: &[f64],
        gs: &mut [f64],
        ga: &mut [f64],
    ) -> suffice::Result<()> {
        self.tracking.step_vjp(t, p, jac, gs, ga)
    }
    fn stage(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        lambda: &[f64],
        out: &mut Expansion,
    ) -> suffice::Result<()> {
        self.tracking.stage(t, state, action, lambda, out)?;
        let Some(f) = &self.stage else {
            return Ok(());
        };
        let width = state.len() + action.len();
        let stage = Some((t, action));
        Self::add(&mut self.failure, "stage_cost", f, stage, state, width, out)
    }
    fn terminal(&mut self, state: &[f64], mu: &[f64], out: &mut Expansion) -> suffice::Result<()> {
        self.tracking.terminal(state, mu, out)?;
        let Some(f) = &self.terminal else {
            return Ok(());
        };
        let width = state.len();
        Self::add(&mut self.failure, "final_cost", f, None, state, width, out)
    }
}
