//! Per-sample functions: the loss `l` and the constraint functions `h_i`.
//!
//! A [`SampleFn`] maps the model's prediction `φ_θ(s, a)` and the batch to one value per
//! sample. Any `Fn(&Tensor, &Batch) -> Result<Tensor>` is one too.
//!
//! A **row function** gives one value per sample, `(rows,)`; a **component function** one
//! per sample and output component, `(rows, width)` ([`AbsError`], [`NormalizedAbsError`]).
//! On a component region each value counts where its component is inside; on a row
//! region all components of the rows inside count (see [`crate::problem::Term`]).

use crate::data::Batch;
use crate::error::{Error, Result};
use crate::ops::{RowNorm, row_norm};
use candle_core::Tensor;
use std::sync::Arc;

/// A function of one sample and the model's prediction for it.
pub trait SampleFn: Send + Sync {
    /// Values for every row: a `(rows,)` tensor (or `(rows, width)`, one per component),
    /// differentiable in `prediction`.
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor>;

    /// A short human-readable description, for reports.
    fn describe(&self) -> String {
        "custom function".into()
    }

    /// The address that names this function: constraints whose functions have the same
    /// identity, on the same region, are evaluated once per batch (share one `Arc` to
    /// get that), so one evaluation stands for all of them. `Arc` forwards its
    /// contents'. An override must name the computation: a wrapper may return
    /// its inner function's identity only if it gives exactly the inner function's
    /// values (a wrapper that scales them must not), and a function with state that
    /// changes between calls should not be shared.
    fn identity(&self) -> *const () {
        (self as *const Self).cast()
    }
}

/// What every function can do besides being evaluated.
pub trait SampleFnExt: SampleFn + Sized {
    /// The same function, described as `description` in reports and scores (a closure
    /// is otherwise "custom function").
    ///
    /// ```
    /// use suffice::prelude::*;
    /// let velocity = (|p: &candle_core::Tensor,
    ///                   b: &suffice::data::Batch|
    ///  -> suffice::Result<candle_core::Tensor> { Ok(p.sub(b.target())?.abs()?.sum(1)?) })
    /// .named("velocity error");
    /// assert_eq!(velocity.describe(), "velocity error");
    /// ```
    fn named(self, description: impl Into<String>) -> Named<Self> {
        Named {
            function: self,
            description: description.into(),
        }
    }
}

impl<F: SampleFn> SampleFnExt for F {}

/// A function with a description of its own ([`SampleFnExt::named`]).
#[derive(Clone, Debug)]
pub struct Named<F> {
    function: F,
    description: String,
}

impl<F: SampleFn> SampleFn for Named<F> {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        self.function.eval(prediction, batch)
    }
    fn describe(&self) -> String {
        self.description.clone()
    }
    fn identity(&self) -> *const () {
        self.function.identity()
    }
}

impl<F> SampleFn for F
where
    F: Fn(&Tensor, &Batch) -> Result<Tensor> + Send + Sync,
{
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        self(prediction, batch)
    }
}

impl<S: SampleFn + ?Sized> SampleFn for Arc<S> {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        (**self).eval(prediction, batch)
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn identity(&self) -> *const () {
        (**self).identity()
    }
}

/// A shared, type-erased per-sample function.
pub type SharedFn = Arc<dyn SampleFn>;

/// Added under the square root so that `‖e‖` has a finite gradient at `e = 0`; it moves
/// the value by at most 1e-6.
const NORM_EPS: f64 = 1e-12;

fn residual(prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
    same_shape(prediction, batch)?;
    Ok(prediction.sub(batch.target())?)
}

fn same_shape(prediction: &Tensor, batch: &Batch) -> Result<()> {
    let target = batch.target();
    if prediction.dims() != target.dims() {
        return Err(Error::Shape {
            context: "per-sample function".into(),
            reason: format!(
                "prediction is {:?}, target is {:?}",
                prediction.dims(),
                target.dims()
            ),
        });
    }
    Ok(())
}

/// [`ErrorNorm`]'s row norm: `√(‖φ − f‖² + NORM_EPS)`.
const NORM: RowNorm = RowNorm::Norm {
    eps: NORM_EPS as f32,
};

/// The row norm `kind` of `φ − f`: one fused operation where it gives candle's bits
/// (`ops::row_norm`), else candle's ops.
fn residual_norm(prediction: &Tensor, batch: &Batch, kind: RowNorm) -> Result<Tensor> {
    same_shape(prediction, batch)?;
    if let Some(y) = row_norm(prediction, batch.target(), kind) {
        return Ok(y?);
    }
    let squares = prediction.sub(batch.target())?.sqr()?.sum(1)?;
    Ok(match kind {
        RowNorm::Squared => squares,
        // `eps` is an `f32`: widened, it rounds back to itself in `affine`.
        RowNorm::Norm { eps } => squares.affine(1.0, f64::from(eps))?.sqrt()?,
    })
}

/// `‖φ − f‖`, the paper's Eq. 1 loss.
#[derive(Clone, Copy, Debug, Default)]
pub struct ErrorNorm;

impl SampleFn for ErrorNorm {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        residual_norm(prediction, batch, NORM)
    }
    fn describe(&self) -> String {
        "‖φ − f‖".into()
    }
}

/// `‖φ − f‖²`.
#[derive(Clone, Copy, Debug, Default)]
pub struct SquaredError;

impl SampleFn for SquaredError {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        residual_norm(prediction, batch, RowNorm::Squared)
    }
    fn describe(&self) -> String {
        "‖φ − f‖²".into()
    }
}

/// `‖φ − f‖ / max(‖f‖, floor)`, the paper's Eq. 5 objective.
///
/// The floor keeps the value finite for zero labels; in Eq. 5 the function is only used
/// on `{‖f‖ ≥ δ}`, where the floor never acts.
#[derive(Clone, Copy, Debug)]
pub struct NormalizedError {
    floor: f64,
}

impl NormalizedError {
    /// With the default floor of 1e-6.
    pub fn new() -> Self {
        NormalizedError { floor: 1e-6 }
    }

    /// With a given floor on the label norm (finite, positive).
    pub fn with_floor(floor: f64) -> Result<Self> {
        if !(floor.is_finite() && floor > 0.0) {
            return Err(Error::invalid(
                "floor",
                format!("must be finite and positive, got {floor}"),
            ));
        }
        Ok(NormalizedError { floor })
    }
}

impl Default for NormalizedError {
    fn default() -> Self {
        Self::new()
    }
}

impl SampleFn for NormalizedError {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        let err = residual_norm(prediction, batch, NORM)?;
        let scale = batch
            .target()
            .sqr()?
            .sum(1)?
            .sqrt()?
            .clamp(self.floor, f64::MAX)?;
        Ok(err.div(&scale)?)
    }
    fn describe(&self) -> String {
        "‖φ − f‖ / ‖f‖".into()
    }
}

/// `|φ_j − f_j|` for each output component: a component function.
#[derive(Clone, Copy, Debug, Default)]
pub struct AbsError;

impl SampleFn for AbsError {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        Ok(residual(prediction, batch)?.abs()?)
    }
    fn describe(&self) -> String {
        "|φ_j − f_j|".into()
    }
}

/// `|φ_j − f_j| / max(|f_j|, floor)` for each output component: the normalized error of
/// Eq. 5 read per component, a component function.
///
/// The floor keeps every component finite, so components outside the region (zero labels
/// among them) get a zero gradient rather than `0 · ∞`.
#[derive(Clone, Copy, Debug)]
pub struct NormalizedAbsError {
    floor: f64,
}

impl NormalizedAbsError {
    /// With the default floor of 1e-6.
    pub fn new() -> Self {
        NormalizedAbsError { floor: 1e-6 }
    }

    /// With a given floor on `|f_j|` (finite, positive).
    pub fn with_floor(floor: f64) -> Result<Self> {
        NormalizedError::with_floor(floor)?;
        Ok(NormalizedAbsError { floor })
    }
}

impl Default for NormalizedAbsError {
    fn default() -> Self {
        Self::new()
    }
}

impl SampleFn for NormalizedAbsError {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        let err = residual(prediction, batch)?.abs()?;
        let scale = batch.target().abs()?.clamp(self.floor, f64::MAX)?;
        Ok(err.div(&scale)?)
    }
    fn describe(&self) -> String {
        "|φ_j − f_j| / |f_j|".into()
    }
}

/// The Huber loss summed over output components: `½e²` for `|e| ≤ δ`, `δ(|e| − ½δ)` beyond.
#[derive(Clone, Copy, Debug)]
pub struct Huber {
    delta: f64,
}

impl Huber {
    /// With threshold `delta` (finite, positive).
    pub fn new(delta: f64) -> Result<Self> {
        if !(delta.is_finite() && delta > 0.0) {
            return Err(Error::invalid(
                "delta",
                format!("must be finite and positive, got {delta}"),
            ));
        }
        Ok(Huber { delta })
    }
}

impl SampleFn for Huber {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        let a = residual(prediction, batch)?.abs()?;
        let q = a.clamp(0.0, self.delta)?;
        // ½q² + δ(a − q) equals both branches of the Huber loss.
        let h = (q.sqr()?.affine(0.5, 0.0)? + a.sub(&q)?.affine(self.delta, 0.0)?)?;
        Ok(h.sum(1)?)
    }
    fn describe(&self) -> String {
        format!("Huber(δ = {})", self.delta)
    }
}
