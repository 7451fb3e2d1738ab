//! The paper's analytic impact model (Eq. 15), `v_ball = α (v_rel − 2 n (n · v_rel)) + v_paddle`,
//! with the paddle normal observed with a roll error.
//!
//! Model input, as for the learned models: ball velocity before impact (3), paddle
//! velocity (3), roll, pitch; output: ball velocity after impact (3).

use super::sim::normal;
use candle_core::{Module, Tensor};
use nalgebra::Vector3;

/// Eq. 15 with restitution guess `alpha` and roll error `roll_error` (rad).
#[derive(Clone, Copy, Debug)]
pub struct Analytic {
    /// The coefficient of restitution α.
    pub alpha: f64,
    /// What the model gets wrong about the paddle's roll.
    pub roll_error: f64,
}

impl Analytic {
    /// The prediction for one impact.
    pub fn predict(
        &self,
        v_in: Vector3<f64>,
        v_paddle: Vector3<f64>,
        roll: f64,
        pitch: f64,
    ) -> Vector3<f64> {
        let n = normal(roll + self.roll_error, pitch);
        let v_rel = v_in - v_paddle;
        (v_rel - n * (2.0 * n.dot(&v_rel))) * self.alpha + v_paddle
    }
}

impl Module for Analytic {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let v_in = xs.narrow(1, 0, 3)?;
        let v_p = xs.narrow(1, 3, 3)?;
        let roll = (xs.narrow(1, 6, 1)? + self.roll_error)?;
        let pitch = xs.narrow(1, 7, 1)?;
        let (cr, sr) = (roll.cos()?, roll.sin()?);
        let n = Tensor::cat(
            &[pitch.sin()?.mul(&cr)?, sr.neg()?, pitch.cos()?.mul(&cr)?],
            1,
        )?;
        let v_rel = (v_in - &v_p)?;
        let dot = n.mul(&v_rel)?.sum_keepdim(1)?;
        let reflected = (v_rel - n.broadcast_mul(&dot)?.affine(2.0, 0.0)?)?;
        reflected.affine(self.alpha, 0.0)? + v_p
    }
}
