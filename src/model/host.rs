//! The MLP on the host, without autograd: for the controller's small batches, where
//! candle's per-operation overhead dominates. Values and input gradients are checked
//! against candle's autograd in `tests/model.rs`.

use super::{Activation, Mlp};
use crate::error::{Error, Result};

struct Layer {
    w: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_out: usize,
}

/// An [`Mlp`]'s weights copied to the host, with a forward pass and a vector–Jacobian
/// product for one sample at a time.
pub struct HostMlp {
    layers: Vec<Layer>,
    slopes: Vec<Vec<f32>>,
    activation: Activation,
    /// Pre-activations per layer, from the last forward pass.
    z: Vec<Vec<f32>>,
    /// Layer inputs (the sample, then each hidden activation), from the last forward pass.
    h: Vec<Vec<f32>>,
}

impl HostMlp {
    /// Copies the weights of `mlp` (a snapshot: later training does not show).
    pub fn from_mlp(mlp: &Mlp) -> Result<Self> {
        let mut layers = Vec::new();
        for l in mlp.layers() {
            let (n_out, n_in) = l.weight().dims2()?;
            let w = l
                .weight()
                .to_dtype(candle_core::DType::F32)?
                .flatten_all()?
                .to_vec1::<f32>()?;
            let b = match l.bias() {
                Some(b) => b.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?,
                None => vec![0.0; n_out],
            };
            layers.push(Layer { w, b, n_in, n_out });
        }
        let slopes = mlp
            .slopes()
            .iter()
            .map(|s| Ok(s.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?))
            .collect::<Result<Vec<_>>>()?;
        let z = layers.iter().map(|l| vec![0.0; l.n_out]).collect();
        let h = layers.iter().map(|l| vec![0.0; l.n_in]).collect();
        Ok(HostMlp {
            layers,
            slopes,
            activation: mlp.activation(),
            z,
            h,
        })
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.layers.first().map_or(0, |l| l.n_in)
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.n_out)
    }

    /// `φ(x)` for one sample; keeps what [`HostMlp::vjp`] needs.
    pub fn forward(&mut self, x: &[f32]) -> Result<Vec<f32>> {
        if x.len() != self.input_dim() {
            return Err(Error::Shape {
                context: "host MLP".into(),
                reason: format!(
                    "input of width {} for a network of width {}",
                    x.len(),
                    self.input_dim()
                ),
            });
        }
        let last = self.layers.len() - 1;
        let mut input = x.to_vec();
        for k in 0..self.layers.len() {
            let l = &self.layers[k];
            let z = &mut self.z[k];
            for (i, zi) in z.iter_mut().enumerate() {
                let row = &l.w[i * l.n_in..(i + 1) * l.n_in];
                *zi = l.b[i] + row.iter().zip(&input).map(|(w, x)| w * x).sum::<f32>();
            }
            self.h[k].copy_from_slice(&input);
            input = if k < last {
                match self.activation {
                    Activation::Prelu => z
                        .iter()
                        .zip(&self.slopes[k])
                        .map(|(&z, &a)| if z > 0.0 { z } else { a * z })
                        .collect(),
                    Activation::Relu => z.iter().map(|z| z.max(0.0)).collect(),
                    Activation::Tanh => z.iter().map(|z| z.tanh()).collect(),
                }
            } else {
                z.clone()
            };
        }
        Ok(input)
    }

    /// `(∂φ/∂x)ᵀ v` at the sample of the last [`HostMlp::forward`].
    pub fn vjp(&self, v: &[f32]) -> Result<Vec<f32>> {
        if v.len() != self.output_dim() {
            return Err(Error::Shape {
                context: "host MLP".into(),
                reason: format!(
                    "cotangent of width {} for an output of width {}",
                    v.len(),
                    self.output_dim()
                ),
            });
        }
        let mut g = v.to_vec();
        for k in (0..self.layers.len()).rev() {
            let l = &self.layers[k];
            if k + 1 < self.layers.len() {
                // Through the activation that produced this layer's output.
                let z = &self.z[k];
                for (j, gj) in g.iter_mut().enumerate() {
                    *gj *= match self.activation {
                        Activation::Prelu => {
                            if z[j] > 0.0 {
                                1.0
                            } else {
                                self.slopes[k][j]
                            }
                        }
                        Activation::Relu => f32::from(z[j] > 0.0),
                        Activation::Tanh => 1.0 - z[j].tanh().powi(2),
                    };
                }
            }
            let mut back = vec![0.0f32; l.n_in];
            for (i, gi) in g.iter().enumerate() {
                let row = &l.w[i * l.n_in..(i + 1) * l.n_in];
                for (b, w) in back.iter_mut().zip(row) {
                    *b += w * gi;
                }
            }
            g = back;
        }
        Ok(g)
    }
}
