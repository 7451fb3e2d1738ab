//! The host MLP in `f64` with forward-mode derivatives, for second-order control: one
//! sample's output, its Jacobian in the input, and the curvature `Σ_k p_k ∇²y_k` of the
//! outputs weighted by a costate `p`.
//!
//! `f64` because a KKT residual of 1e-6 is below what an `f32` gradient resolves (its
//! rounding is ~1e-7 of the gradient's size). The tangents ride along the forward pass, one
//! per input (a controller's network has a handful of inputs and many units), so the
//! Jacobian costs about `1 + inputs` forward passes; the curvature is then one backward
//! pass: the only second derivatives are the activations', so
//! `∇²(pᵀy) = Σ_ℓ T_ℓᵀ diag(g_ℓ ⊙ σ''(z_ℓ)) T_ℓ` with `T_ℓ = ∂z_ℓ/∂x` the kept tangents
//! and `g_ℓ` the costate at layer `ℓ`'s output. PReLU and ReLU have `σ'' = 0` (almost
//! everywhere), and their curvature is zero.

use super::Activation;
use super::host::HostMlp;
use crate::error::{Error, Result};
use crate::kernels::{Kernel, dispatch};

#[derive(Clone, Debug)]
struct JetLayer {
    /// Row-major `(n_out, n_in)`: the costate's backward pass runs along its rows.
    w: Vec<f64>,
    /// Transposed, `(n_in, n_out)`: the forward pass runs along its rows.
    wt: Vec<f64>,
    b: Vec<f64>,
    n_in: usize,
    n_out: usize,
}

/// A network's weights in `f64` with [`linearize`](JetMlp::linearize) and
/// [`curvature`](JetMlp::curvature).
#[derive(Clone, Debug)]
pub struct JetMlp {
    layers: Vec<JetLayer>,
    slopes: Vec<Vec<f64>>,
    activation: Activation,
    /// The width of the smoothed kink of PReLU and ReLU (0: exact).
    smoothing: f64,
}

/// What [`JetMlp::linearize`] keeps of one sample's pass for [`JetMlp::curvature`]:
/// per hidden layer the pre-activation's tangents (one row per input) and the
/// activation's first and second derivatives.
#[derive(Clone, Debug, Default)]
pub struct Jet {
    tangents: Vec<Vec<f64>>,
    d1: Vec<Vec<f64>>,
    d2: Vec<Vec<f64>>,
    /// Scratch: the value and tangents flowing through the layers.
    value: Vec<f64>,
    next: Vec<f64>,
    flow: Vec<f64>,
    flow_next: Vec<f64>,
}

impl JetMlp {
    /// The weights of `net`, widened to `f64` (exactly: every `f32` is an `f64`).
    pub fn from_host(net: &HostMlp) -> Self {
        let (layers, slopes, activation) = net.parts();
        let layers = layers
            .iter()
            .map(|(w, b, n_in, n_out)| {
                let w: Vec<f64> = w.iter().map(|&v| f64::from(v)).collect();
                let wt = (0..n_in * n_out)
                    .map(|i| w[(i % n_out) * n_in + i / n_out])
                    .collect();
                JetLayer {
                    w,
                    wt,
                    b: b.iter().map(|&v| f64::from(v)).collect(),
                    n_in: *n_in,
                    n_out: *n_out,
                }
            })
            .collect();
        let slopes = slopes
            .iter()
            .map(|s| s.iter().map(|&v| f64::from(v)).collect())
            .collect();
        JetMlp {
            layers,
            slopes,
            activation,
            smoothing: 0.0,
        }
    }

    /// The same network with the kink of each PReLU (or ReLU) unit rounded over a width
    /// `tau`: `a z + (1 − a) τ log(1 + e^{z/τ})` in place of `max(z, 0) + a min(z, 0)`,
    /// within `(1 − a) τ log 2` of it everywhere. A piecewise-linear network makes the
    /// horizon problem non-smooth (its gradient jumps wherever a unit changes sign, and
    /// a Newton method stalls at such a corner); the smoothed copy is twice
    /// differentiable, so a second-order solver converges on it. Tanh networks are
    /// unchanged. `tau` must be finite and `≥ 0` (0 keeps the kink).
    pub fn smoothed(mut self, tau: f64) -> Result<Self> {
        if !(tau.is_finite() && tau >= 0.0) {
            return Err(Error::invalid(
                "tau",
                format!("the kink's width must be finite and ≥ 0, got {tau}"),
            ));
        }
        self.smoothing = tau;
        Ok(self)
    }

    /// Input width.
    pub fn input_dim(&self) -> usize {
        self.layers.first().map_or(0, |l| l.n_in)
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.n_out)
    }

    /// `y = φ(x)` into `y` and `∂y/∂x` (row-major `(outputs, inputs)`) into `jac`; keeps
    /// the pass in `jet` for [`curvature`](Self::curvature).
    pub fn linearize(
        &self,
        x: &[f64],
        y: &mut [f64],
        jac: &mut [f64],
        jet: &mut Jet,
    ) -> Result<()> {
        let (nx, ny) = (self.input_dim(), self.output_dim());
        if x.len() != nx || y.len() != ny || jac.len() != nx * ny {
            return Err(Error::Shape {
                context: "JetMlp".into(),
                reason: format!(
                    "input {}, output {}, Jacobian {} for a {nx} → {ny} network",
                    x.len(),
                    y.len(),
                    jac.len()
                ),
            });
        }
        let hidden = self.layers.len() - 1;
        jet.tangents.resize(hidden, Vec::new());
        jet.d1.resize(hidden, Vec::new());
        jet.d2.resize(hidden, Vec::new());
        jet.value.clear();
        jet.value.extend_from_slice(x);
        // The tangents start as the identity: row `c` is ∂x/∂x_c.
        jet.flow.clear();
        jet.flow.resize(nx * nx, 0.0);
        for c in 0..nx {
            jet.flow[c * nx + c] = 1.0;
        }
        for (k, l) in self.layers.iter().enumerate() {
            let n_out = l.n_out;
            jet.next.clear();
            jet.next.extend_from_slice(&l.b);
            jet.flow_next.clear();
            jet.flow_next.resize(nx * n_out, 0.0);
            dispatch(LayerPass {
                wt: &l.wt,
                n_in: l.n_in,
                value: &jet.value,
                flow: &jet.flow,
                next: &mut jet.next,
                flow_next: &mut jet.flow_next,
            });
            if k == hidden {
                y.copy_from_slice(&jet.next);
                // Tangent row c is column c of the Jacobian.
                for c in 0..nx {
                    for i in 0..ny {
                        jac[i * nx + c] = jet.flow_next[c * ny + i];
                    }
                }
                break;
            }
            let (d1, d2) = (&mut jet.d1[k], &mut jet.d2[k]);
            d1.clear();
            d2.clear();
            for (i, z) in jet.next.iter_mut().enumerate() {
                let tau = self.smoothing;
                let (h, s1, s2) = match self.activation {
                    Activation::Prelu | Activation::Relu if tau > 0.0 => {
                        let a = match self.activation {
                            Activation::Prelu => self.slopes[k][i],
                            _ => 0.0,
                        };
                        let x = *z / tau;
                        // softplus and the logistic, stable on both sides.
                        let sp = x.max(0.0) + (-x.abs()).exp().ln_1p();
                        let sig = if x >= 0.0 {
                            1.0 / (1.0 + (-x).exp())
                        } else {
                            let e = x.exp();
                            e / (1.0 + e)
                        };
                        (
                            a * *z + (1.0 - a) * tau * sp,
                            a + (1.0 - a) * sig,
                            (1.0 - a) * sig * (1.0 - sig) / tau,
                        )
                    }
                    Activation::Prelu => {
                        let a = self.slopes[k][i];
                        if *z > 0.0 {
                            (*z, 1.0, 0.0)
                        } else {
                            (a * *z, a, 0.0)
                        }
                    }
                    Activation::Relu => {
                        if *z > 0.0 {
                            (*z, 1.0, 0.0)
                        } else {
                            (0.0, 0.0, 0.0)
                        }
                    }
                    Activation::Tanh => {
                        // tanh through expm1: as accurate (a few ulp), about twice as fast
                        // as libm's tanh here; saturated beyond |z| = 20 (tanh = ±1 in f64).
                        let e = (2.0 * z.clamp(-20.0, 20.0)).exp_m1();
                        let h = e / (e + 2.0);
                        let s1 = 1.0 - h * h;
                        (h, s1, -2.0 * h * s1)
                    }
                };
                *z = h;
                d1.push(s1);
                d2.push(s2);
            }
            std::mem::swap(&mut jet.tangents[k], &mut jet.flow_next);
            // The next layer's input tangents: σ'(z) ⊙ ∂z/∂x, row by row.
            jet.flow.clear();
            for c in 0..nx {
                let t = &jet.tangents[k][c * n_out..(c + 1) * n_out];
                jet.flow.extend(t.iter().zip(d1.iter()).map(|(t, s)| t * s));
            }
            std::mem::swap(&mut jet.value, &mut jet.next);
        }
        Ok(())
    }

    /// Adds `Σ_k p_k ∇²y_k` (row-major `(inputs, inputs)`) to `hess`, at the sample of the
    /// pass kept in `jet`. Zero for PReLU and ReLU networks.
    pub fn curvature(&self, jet: &Jet, p: &[f64], hess: &mut [f64]) -> Result<()> {
        let (nx, ny) = (self.input_dim(), self.output_dim());
        let hidden = self.layers.len() - 1;
        if p.len() != ny || hess.len() != nx * nx || jet.tangents.len() != hidden {
            return Err(Error::Shape {
                context: "JetMlp curvature".into(),
                reason: format!(
                    "costate {}, Hessian {} for a {nx} → {ny} network (pass kept: {})",
                    p.len(),
                    hess.len(),
                    jet.tangents.len() == hidden
                ),
            });
        }
        if !matches!(self.activation, Activation::Tanh) && self.smoothing == 0.0 {
            return Ok(());
        }
        let mut pass = CurvaturePass {
            net: self,
            jet,
            p,
            hess,
            result: Ok(()),
        };
        dispatch(&mut pass);
        pass.result
    }

    #[inline(always)]
    fn curvature_body(&self, jet: &Jet, p: &[f64], hess: &mut [f64]) -> Result<()> {
        let (nx, hidden) = (self.input_dim(), self.layers.len() - 1);
        // r: the costate at the current layer's pre-activation, from the output down.
        let mut r = p.to_vec();
        for k in (0..hidden).rev() {
            let above = &self.layers[k + 1];
            let mut g = vec![0.0; above.n_in];
            for (i, ri) in r.iter().enumerate() {
                axpy(*ri, &above.w[i * above.n_in..(i + 1) * above.n_in], &mut g);
            }
            let (t, d1, d2) = (&jet.tangents[k], &jet.d1[k], &jet.d2[k]);
            if t.len() != nx * above.n_in {
                return Err(Error::invalid("jet", "kept from a network of other widths"));
            }
            let w: Vec<f64> = g.iter().zip(d2).map(|(g, s)| g * s).collect();
            for a in 0..nx {
                let ta = &t[a * above.n_in..(a + 1) * above.n_in];
                for b in a..nx {
                    let tb = &t[b * above.n_in..(b + 1) * above.n_in];
                    let v: f64 = ta.iter().zip(tb).zip(&w).map(|((x, y), w)| x * y * w).sum();
                    hess[a * nx + b] += v;
                    if b != a {
                        hess[b * nx + a] += v;
                    }
                }
            }
            r = g.iter().zip(d1).map(|(g, s)| g * s).collect();
        }
        Ok(())
    }
}

/// [`JetMlp::curvature`]'s passes, compiled for the widest vector unit present.
struct CurvaturePass<'a> {
    net: &'a JetMlp,
    jet: &'a Jet,
    p: &'a [f64],
    hess: &'a mut [f64],
    result: Result<()>,
}

impl Kernel for &mut CurvaturePass<'_> {
    #[inline(always)]
    fn run(self) {
        self.result = self.net.curvature_body(self.jet, self.p, self.hess);
    }
}

/// One layer's product for the value and every tangent: `next += Wᵀ-rows · value`,
/// `flow_next[c] = Σ_j flow[c][j] · wt[j]`, compiled for the widest vector unit present
/// (the crate is built for baseline x86-64).
struct LayerPass<'a> {
    wt: &'a [f64],
    n_in: usize,
    value: &'a [f64],
    flow: &'a [f64],
    next: &'a mut [f64],
    flow_next: &'a mut [f64],
}

impl Kernel for LayerPass<'_> {
    #[inline(always)]
    fn run(self) {
        let n_out = self.next.len();
        if n_out == 0 {
            return;
        }
        let nx = self.flow.len() / self.n_in.max(1);
        if nx == 3 && n_out.is_multiple_of(16) {
            // The common shape (two state components and one action, or three inputs):
            // 16 outputs × 4 columns held in registers across the whole input.
            for i0 in (0..n_out).step_by(16) {
                let mut acc = [[0.0f64; 16]; 4];
                for j in 0..self.n_in {
                    let w = &self.wt[j * n_out + i0..j * n_out + i0 + 16];
                    let v = [
                        self.value[j],
                        self.flow[j],
                        self.flow[self.n_in + j],
                        self.flow[2 * self.n_in + j],
                    ];
                    for (a, vc) in acc.iter_mut().zip(v) {
                        for l in 0..16 {
                            a[l] += vc * w[l];
                        }
                    }
                }
                for (n, a) in self.next[i0..i0 + 16].iter_mut().zip(&acc[0]) {
                    *n += a;
                }
                for c in 0..3 {
                    self.flow_next[c * n_out + i0..c * n_out + i0 + 16]
                        .copy_from_slice(&acc[c + 1]);
                }
            }
            return;
        }
        for (j, row) in self.wt.chunks_exact(n_out).enumerate().take(self.n_in) {
            axpy(self.value[j], row, self.next);
            for c in 0..nx {
                let coef = self.flow[c * self.n_in + j];
                if coef != 0.0 {
                    axpy(coef, row, &mut self.flow_next[c * n_out..(c + 1) * n_out]);
                }
            }
        }
    }
}

#[inline(always)]
fn axpy(a: f64, x: &[f64], y: &mut [f64]) {
    for (y, x) in y.iter_mut().zip(x) {
        *y += a * x;
    }
}
