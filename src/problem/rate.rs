//! The two faces of a rate constraint `P(h > τ | K) ≤ q`: the indicator the dual step
//! counts and the hinge the primal step descends.

use crate::data::Batch;
use crate::error::Result;
use crate::function::{SampleFn, SharedFn};
use candle_core::Tensor;

/// `1[h > τ]`: the share of samples above the threshold, as a per-sample function (no
/// gradient: the dual step and the report use it).
pub struct Exceeds {
    inner: SharedFn,
    threshold: f64,
}

impl Exceeds {
    /// `1[h > threshold]`.
    pub fn new(inner: SharedFn, threshold: f64) -> Self {
        Exceeds { inner, threshold }
    }
}

impl SampleFn for Exceeds {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        let h = self.inner.eval(&prediction.detach(), batch)?;
        Ok(h.gt(self.threshold)?.to_dtype(h.dtype())?)
    }
    fn describe(&self) -> String {
        format!("1[{} > {}]", self.inner.describe(), self.threshold)
    }
}

/// `[1 + (h − τ)/w]_+`: a differentiable upper bound of `1[h > τ]`, zero from `τ − w` down.
pub struct HingeAbove {
    inner: SharedFn,
    threshold: f64,
    width: f64,
}

impl HingeAbove {
    /// The hinge at `threshold` with ramp `width` (> 0; checked by the spec layer).
    pub fn new(inner: SharedFn, threshold: f64, width: f64) -> Self {
        HingeAbove {
            inner,
            threshold,
            width,
        }
    }
}

impl SampleFn for HingeAbove {
    fn eval(&self, prediction: &Tensor, batch: &Batch) -> Result<Tensor> {
        let h = self.inner.eval(prediction, batch)?;
        let w = self.width;
        Ok(h.affine(1.0 / w, 1.0 - self.threshold / w)?.relu()?)
    }
    fn describe(&self) -> String {
        format!(
            "hinge({} − {}, width {})",
            self.inner.describe(),
            self.threshold,
            self.width
        )
    }
}
