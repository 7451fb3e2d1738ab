//! The MLP on the host, without autograd: for the controller's small batches, where
//! candle's per-operation overhead dominates. One sample at a time ([`HostMlp::forward`],
//! [`HostMlp::vjp`]) or a batch of rows through the same matrix kernels as the fused layers
//! ([`HostMlp::forward_rows`], [`HostMlp::vjp_rows`]). Values and input gradients are
//! checked against candle's autograd in `tests/suite/model.rs`.

use super::{Activation, Mlp};
use crate::error::{Error, Result};
use crate::kernels::{Axpys, View, dispatch, matmul_serial};
use crate::ops::prelu::{ForwardLoop, MaskLoop};

/// One layer's `(weight, bias, n_in, n_out)`, borrowed.
pub(super) type LayerParts<'a> = (&'a [f32], &'a [f32], usize, usize);

#[derive(Clone)]
struct Layer {
    w: Vec<f32>,
    /// `w` transposed, `(n_in, n_out)`: the single-sample forward runs along its rows.
    wt: Vec<f32>,
    b: Vec<f32>,
    n_in: usize,
    n_out: usize,
}

impl std::fmt::Debug for HostMlp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let widths: Vec<usize> = std::iter::once(self.input_dim())
            .chain(self.layers.iter().map(|l| l.n_out))
            .collect();
        f.debug_struct("HostMlp")
            .field("widths", &widths)
            .field("activation", &self.activation)
            .finish()
    }
}

/// One layer's weights for [`HostMlp::from_weights`].
#[derive(Clone, Debug, PartialEq)]
pub struct HostLayer<F> {
    /// Row-major `(n_out, n_in)`, as candle's `Linear` and PyTorch's `nn.Linear` keep it.
    pub weight: Vec<F>,
    /// `n_out` values.
    pub bias: Vec<F>,
    /// Inputs.
    pub n_in: usize,
    /// Outputs.
    pub n_out: usize,
}

/// `f32` or `f64`: what [`HostMlp::from_weights`] takes (the network runs in `f32`).
pub trait HostFloat: Copy + sealed::Sealed {
    /// As `f32`.
    fn to_f32(self) -> f32;
}

impl HostFloat for f32 {
    fn to_f32(self) -> f32 {
        self
    }
}

impl HostFloat for f64 {
    fn to_f32(self) -> f32 {
        self as f32
    }
}

mod sealed {
    pub trait Sealed {}
    impl Sealed for f32 {}
    impl Sealed for f64 {}
}

/// An [`Mlp`]'s weights copied to the host, with a forward pass and a vector–Jacobian
/// product for one sample at a time.
#[derive(Clone)]
pub struct HostMlp {
    layers: Vec<Layer>,
    slopes: Vec<Vec<f32>>,
    activation: Activation,
    /// Pre-activations per layer, from the last forward pass.
    z: Vec<Vec<f32>>,
    /// Layer inputs (the sample, then each hidden activation), from the last forward pass.
    h: Vec<Vec<f32>>,
    /// The same for the last batched pass, row-major, and its row count.
    zb: Vec<Vec<f32>>,
    hb: Vec<Vec<f32>>,
    rows: usize,
}

/// What [`HostMlp::forward`] keeps for [`HostMlp::vjp`]: swapped out with
/// [`HostMlp::swap_tape`], several samples' passes can wait for their products (the steps
/// of a rollout, say) without running again.
#[derive(Clone, Debug, Default)]
pub struct SampleTape {
    z: Vec<Vec<f32>>,
    h: Vec<Vec<f32>>,
}

impl HostMlp {
    /// A tape of the right sizes for this network, to swap with [`HostMlp::swap_tape`].
    pub fn tape(&self) -> SampleTape {
        SampleTape {
            z: self.z.clone(),
            h: self.h.clone(),
        }
    }

    /// Exchanges the kept pass with `tape`'s: after a `forward`, this stores that sample's
    /// pass in `tape`; before a `vjp`, it brings a stored one back. Tapes of another
    /// network are refused.
    pub fn swap_tape(&mut self, tape: &mut SampleTape) -> Result<()> {
        let fits = |a: &[Vec<f32>], b: &[Vec<f32>]| {
            a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.len() == y.len())
        };
        if !fits(&tape.z, &self.z) || !fits(&tape.h, &self.h) {
            return Err(Error::invalid("tape", "made for a network of other widths"));
        }
        std::mem::swap(&mut self.z, &mut tape.z);
        std::mem::swap(&mut self.h, &mut tape.h);
        Ok(())
    }

    /// Copies the weights of `mlp` (a snapshot: later training does not show).
    pub fn from_mlp(mlp: &Mlp) -> Result<Self> {
        let f32s = |t: &candle_core::Tensor| -> Result<Vec<f32>> {
            Ok(t.to_dtype(candle_core::DType::F32)?
                .flatten_all()?
                .to_vec1::<f32>()?)
        };
        let layers = mlp
            .layers()
            .iter()
            .map(|l| {
                let (n_out, n_in) = l.weight().dims2()?;
                Ok(HostLayer {
                    weight: f32s(l.weight())?,
                    bias: match l.bias() {
                        Some(b) => f32s(b)?,
                        None => vec![0.0; n_out],
                    },
                    n_in,
                    n_out,
                })
            })
            .collect::<Result<Vec<_>>>()?;
        let slopes = mlp.slopes().iter().map(f32s).collect::<Result<Vec<_>>>()?;
        Self::from_weights(&layers, &slopes, mlp.activation())
    }

    /// A network from its weights, without an [`Mlp`] or `Var` names: per layer a
    /// [`HostLayer`] (`weight` row-major `(n_out, n_in)`, `bias` of `n_out`), and for
    /// PReLU one slope per unit of each hidden layer (none for the other activations).
    /// `f32` or `f64` (kept as `f32`, as the network runs). Widths that do not chain,
    /// lengths that do not fit and non-finite values are errors naming the layer.
    pub fn from_weights<F: HostFloat>(
        layers: &[HostLayer<F>],
        slopes: &[Vec<F>],
        activation: Activation,
    ) -> Result<Self> {
        let bad = |k: usize, reason: String| Error::invalid(format!("layers[{k}]"), reason);
        if layers.is_empty() {
            return Err(Error::invalid("layers", "a network has at least one layer"));
        }
        let mut built = Vec::with_capacity(layers.len());
        for (k, l) in layers.iter().enumerate() {
            let (n_in, n_out) = (l.n_in, l.n_out);
            if n_in == 0 || n_out == 0 {
                return Err(bad(k, format!("a {n_out} × {n_in} layer")));
            }
            if l.weight.len() != n_in * n_out || l.bias.len() != n_out {
                return Err(bad(
                    k,
                    format!(
                        "{} weights and {} biases for a {n_out} × {n_in} layer",
                        l.weight.len(),
                        l.bias.len()
                    ),
                ));
            }
            if k > 0 && layers[k - 1].n_out != n_in {
                return Err(bad(
                    k,
                    format!(
                        "takes {n_in} inputs after a layer of {} outputs",
                        layers[k - 1].n_out
                    ),
                ));
            }
            let w: Vec<f32> = l.weight.iter().map(|v| v.to_f32()).collect();
            let b: Vec<f32> = l.bias.iter().map(|v| v.to_f32()).collect();
            if w.iter().chain(&b).any(|v| !v.is_finite()) {
                return Err(bad(
                    k,
                    "holds a non-finite weight (or one beyond f32)".into(),
                ));
            }
            let wt = (0..n_in * n_out)
                .map(|i| w[(i % n_out) * n_in + i / n_out])
                .collect();
            built.push(Layer {
                w,
                wt,
                b,
                n_in,
                n_out,
            });
        }
        let hidden: Vec<usize> = built[..built.len() - 1].iter().map(|l| l.n_out).collect();
        let want = match activation {
            Activation::Prelu => hidden.clone(),
            _ => Vec::new(),
        };
        let got: Vec<usize> = slopes.iter().map(Vec::len).collect();
        if got != want {
            return Err(Error::invalid(
                "slopes",
                format!("{got:?} slopes per hidden layer for {activation:?} layers of {hidden:?}"),
            ));
        }
        let slopes: Vec<Vec<f32>> = slopes
            .iter()
            .map(|s| s.iter().map(|v| v.to_f32()).collect())
            .collect();
        if slopes.iter().flatten().any(|v| !v.is_finite()) {
            return Err(Error::invalid("slopes", "must be finite"));
        }
        let z = built.iter().map(|l| vec![0.0; l.n_out]).collect();
        let h = built.iter().map(|l| vec![0.0; l.n_in]).collect();
        Ok(HostMlp {
            layers: built,
            slopes,
            activation,
            z,
            h,
            zb: Vec::new(),
            hb: Vec::new(),
            rows: 0,
        })
    }

    /// Per layer `(weight, bias, n_in, n_out)`, the PReLU slopes and the activation: what
    /// [`JetMlp`](super::JetMlp) widens to `f64`.
    pub(super) fn parts(&self) -> (Vec<LayerParts<'_>>, &[Vec<f32>], Activation) {
        let layers = self
            .layers
            .iter()
            .map(|l| (l.w.as_slice(), l.b.as_slice(), l.n_in, l.n_out))
            .collect();
        (layers, &self.slopes, self.activation)
    }

    /// The weights as [`from_weights`](Self::from_weights) takes them: per layer a
    /// [`HostLayer`], and the PReLU slopes per hidden layer (none for other activations).
    pub fn weights(&self) -> (Vec<HostLayer<f32>>, Vec<Vec<f32>>) {
        let layers = self
            .layers
            .iter()
            .map(|l| HostLayer {
                weight: l.w.clone(),
                bias: l.b.clone(),
                n_in: l.n_in,
                n_out: l.n_out,
            })
            .collect();
        (layers, self.slopes.clone())
    }

    /// The activation of the hidden layers.
    pub fn activation(&self) -> Activation {
        self.activation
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
            // z_i = b_i + Σ_j w_ij x_j, the sum from −0 in j order (as `Iterator::sum`
            // adds), vectorised across i.
            z.fill(-0.0);
            dispatch(Axpys {
                rows: &l.wt,
                coeffs: &input,
                out: z,
            });
            for (zi, b) in z.iter_mut().zip(&l.b) {
                *zi += b;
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
                        // tanh(z) is the next layer's input, kept by the forward pass.
                        Activation::Tanh => 1.0 - self.h[k + 1][j].powi(2),
                    };
                }
            }
            let mut back = vec![0.0f32; l.n_in];
            dispatch(Axpys {
                rows: &l.w,
                coeffs: &g,
                out: &mut back,
            });
            g = back;
        }
        Ok(g)
    }

    /// `φ` of each row of `x` (`rows × input_dim` values, row-major), as `rows ×
    /// output_dim` values; keeps what [`HostMlp::vjp_rows`] needs.
    pub fn forward_rows(&mut self, x: &[f32]) -> Result<Vec<f32>> {
        let width = self.input_dim();
        if width == 0 || !x.len().is_multiple_of(width) {
            return Err(Error::Shape {
                context: "host MLP".into(),
                reason: format!("{} values are not rows of width {width}", x.len()),
            });
        }
        let rows = x.len() / width;
        let n = self.layers.len();
        self.zb.resize_with(n, Vec::new);
        self.hb.resize_with(n, Vec::new);
        self.rows = rows;
        self.hb[0].clear();
        self.hb[0].extend_from_slice(x);
        for k in 0..n {
            let l = &self.layers[k];
            let z = &mut self.zb[k];
            z.clear();
            for _ in 0..rows {
                z.extend_from_slice(&l.b);
            }
            let w = View::rows(&l.w, l.n_out, l.n_in).t();
            matmul_serial(z, View::rows(&self.hb[k], rows, l.n_in), w, true)?;
            if k + 1 < n {
                let (z, h) = (&self.zb[k], &mut self.hb[k + 1]);
                h.resize(z.len(), 0.0);
                match self.activation {
                    Activation::Prelu => dispatch(ForwardLoop {
                        x: z,
                        a: &self.slopes[k],
                        y: h,
                    }),
                    Activation::Relu => h.iter_mut().zip(z).for_each(|(h, z)| *h = z.max(0.0)),
                    Activation::Tanh => h.iter_mut().zip(z).for_each(|(h, z)| *h = z.tanh()),
                }
            }
        }
        Ok(self.zb[n - 1].clone())
    }

    /// `(∂φ/∂x)ᵀ v` for each row of the last [`HostMlp::forward_rows`], `v` holding one
    /// cotangent row per input row; `rows × input_dim` values.
    pub fn vjp_rows(&self, v: &[f32]) -> Result<Vec<f32>> {
        if v.len() != self.rows * self.output_dim() || self.zb.len() != self.layers.len() {
            return Err(Error::Shape {
                context: "host MLP".into(),
                reason: format!(
                    "{} cotangent values for the last batch of {} rows of width {}",
                    v.len(),
                    self.rows,
                    self.output_dim()
                ),
            });
        }
        let mut g = v.to_vec();
        for k in (0..self.layers.len()).rev() {
            let l = &self.layers[k];
            if k + 1 < self.layers.len() {
                let z = &self.zb[k];
                match self.activation {
                    Activation::Prelu => dispatch(MaskLoop {
                        x: z,
                        a: &self.slopes[k],
                        g: &mut g,
                    }),
                    Activation::Relu => g
                        .iter_mut()
                        .zip(z)
                        .for_each(|(g, &z)| *g *= f32::from(z > 0.0)),
                    Activation::Tanh => g
                        .iter_mut()
                        .zip(z)
                        .for_each(|(g, z)| *g *= 1.0 - z.tanh().powi(2)),
                }
            }
            let mut back = vec![0.0f32; self.rows * l.n_in];
            let w = View::rows(&l.w, l.n_out, l.n_in);
            matmul_serial(&mut back, View::rows(&g, self.rows, l.n_out), w, false)?;
            g = back;
        }
        Ok(g)
    }
}
