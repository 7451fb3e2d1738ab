//! Adam on the action, the controller's primal step: one definition for the host path
//! (`f64` slices) and the tensor path, the same expressions in the same order.
//!
//! Not the training optimiser (`solver::PrimalOptimizer`): the step size decays linearly
//! to a tenth over the iterations so that the iterate settles within a decision's
//! budget, and the state lives for one decision only, so nothing of it is checkpointed.

use crate::error::Result;
use candle_core::Tensor;

const BETA1: f64 = 0.9;
const BETA2: f64 = 0.999;
const EPS: f64 = 1e-8;

/// The step size at iteration `it` of `iterations`: `lr` decayed linearly to a tenth.
fn rate(lr: f64, it: usize, iterations: usize) -> f64 {
    lr * (1.0 - 0.9 * it as f64 / iterations as f64)
}

/// One Adam step at iteration `it` (from 0) on the host: updates the moments and moves
/// `x` along `-step`.
pub(super) fn step_host(
    (m1, m2): (&mut [f64], &mut [f64]),
    grad: &[f64],
    x: &mut [f64],
    (lr, it, iterations): (f64, usize, usize),
) {
    let t = (it + 1) as i32;
    let rate = rate(lr, it, iterations);
    for k in 0..x.len().min(grad.len()) {
        m1[k] = BETA1 * m1[k] + (1.0 - BETA1) * grad[k];
        m2[k] = BETA2 * m2[k] + (1.0 - BETA2) * grad[k] * grad[k];
        let m_hat = m1[k] / (1.0 - BETA1.powi(t));
        let v_hat = m2[k] / (1.0 - BETA2.powi(t));
        x[k] -= rate * m_hat / (v_hat.sqrt() + EPS);
    }
}

/// One Adam step on tensors: the step to subtract from the action. `moments` is `None`
/// before the first iteration.
pub(super) fn step_tensor(
    moments: &mut Option<(Tensor, Tensor)>,
    grad: &Tensor,
    (lr, it, iterations): (f64, usize, usize),
) -> Result<Tensor> {
    let (m1, m2) = match moments.take() {
        None => ((grad * (1.0 - BETA1))?, (grad.sqr()? * (1.0 - BETA2))?),
        Some((m1, m2)) => (
            ((m1 * BETA1)? + (grad * (1.0 - BETA1))?)?,
            ((m2 * BETA2)? + (grad.sqr()? * (1.0 - BETA2))?)?,
        ),
    };
    let t = (it + 1) as i32;
    let rate = rate(lr, it, iterations);
    let m_hat = (&m1 / (1.0 - BETA1.powi(t)))?;
    let v_hat = (&m2 / (1.0 - BETA2.powi(t)))?;
    let s = (m_hat.div(&(v_hat.sqrt()? + EPS)?)? * rate)?;
    *moments = Some((m1, m2));
    Ok(s)
}
