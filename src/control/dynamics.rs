//! Models for a [`HostHorizonProblem`](super::HostHorizonProblem) to plan through: a
//! [`HostMlp`] by vector–Jacobian products ([`MlpDynamics`], the first-order solver's
//! fast path), a [`JetMlp`] with its Jacobian and curvature ([`JetDynamics`]), any candle
//! model by autograd ([`ModuleDynamics`]).

use crate::error::{Error, Result};
use crate::model::{HostMlp, Jet, JetMlp, SampleTape};

/// A [`HostMlp`] as the model of a horizon problem: `s_{t+1} = φ([s_t, a_t])`, or
/// `s_t + φ([s_t, a_t])` for a network trained on increments.
///
/// ```
/// use suffice::control::MlpDynamics;
/// use suffice::model::{Activation, HostLayer, HostMlp};
/// // s' = s + 0.1 a through a one-layer "network" (linear, no hidden layer).
/// let layer = HostLayer { weight: vec![1.0f32, 0.1], bias: vec![0.0], n_in: 2, n_out: 1 };
/// let net = HostMlp::from_weights(&[layer], &[], Activation::Tanh)?;
/// let mut model = MlpDynamics::increment(net); // s' = s + φ(s, a)
/// let (mut next, mut jac) = ([0.0], [0.0; 2]);
/// model.linearize(0, &[1.0], &[2.0], &mut next, &mut jac)?;
/// assert!((next[0] - 2.2).abs() < 1e-6); // 1 + (1 + 0.1 · 2)
/// assert!((jac[0] - 2.0).abs() < 1e-6 && (jac[1] - 0.1).abs() < 1e-6); // [∂s'/∂s, ∂s'/∂a]
/// # Ok::<(), suffice::Error>(())
/// ```
pub struct MlpDynamics {
    net: HostMlp,
    increment: bool,
    /// Each step's pass, kept for its product.
    tapes: Vec<SampleTape>,
    input: Vec<f32>,
    grad: Vec<f32>,
}

impl MlpDynamics {
    /// The network predicts the next state.
    pub fn next_state(net: HostMlp) -> Self {
        MlpDynamics {
            net,
            increment: false,
            tapes: Vec::new(),
            input: Vec::new(),
            grad: Vec::new(),
        }
    }

    /// The network predicts the change of state.
    pub fn increment(net: HostMlp) -> Self {
        MlpDynamics {
            increment: true,
            ..Self::next_state(net)
        }
    }

    /// State width (the network's output width).
    pub fn state_dim(&self) -> usize {
        self.net.output_dim()
    }

    /// `φ` at step `t`, keeping its pass for [`vjp`](Self::vjp).
    pub fn step(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
    ) -> Result<()> {
        while self.tapes.len() <= t {
            self.tapes.push(self.net.tape());
        }
        self.input.clear();
        self.input
            .extend(state.iter().chain(action).map(|&v| v as f32));
        let y = self.net.forward(&self.input)?;
        self.net.swap_tape(&mut self.tapes[t])?;
        if y.len() != next.len() || y.len() != state.len() {
            return Err(Error::Shape {
                context: "MlpDynamics".into(),
                reason: format!(
                    "a network of output width {} for states of width {}",
                    y.len(),
                    state.len()
                ),
            });
        }
        for ((n, y), s) in next.iter_mut().zip(&y).zip(state) {
            *n = f64::from(*y) + if self.increment { *s } else { 0.0 };
        }
        Ok(())
    }

    /// The vector–Jacobian product at step `t`'s input, from the pass kept by
    /// [`step`](Self::step).
    pub fn vjp(&mut self, t: usize, p: &[f64], gs: &mut [f64], ga: &mut [f64]) -> Result<()> {
        let tape = self
            .tapes
            .get_mut(t)
            .ok_or_else(|| Error::invalid("MlpDynamics", format!("no step {t} rolled out")))?;
        self.net.swap_tape(tape)?;
        self.grad.clear();
        self.grad.extend(p.iter().map(|&v| v as f32));
        let back = self.net.vjp(&self.grad);
        self.net.swap_tape(tape)?;
        let back = back?;
        let (bs, ba) = back.split_at(gs.len().min(back.len()));
        for (g, b) in gs.iter_mut().zip(bs) {
            *g += f64::from(*b);
        }
        for (g, b) in ga.iter_mut().zip(ba) {
            *g += f64::from(*b);
        }
        if self.increment {
            for (g, p) in gs.iter_mut().zip(p) {
                *g += p;
            }
        }
        Ok(())
    }

    /// `φ` at step `t` and its Jacobian `(n, n + d)` into `jac`, by `n` products (one
    /// per output): a [`HostHorizonProblem::linearize`](super::HostHorizonProblem::linearize)
    /// through the `f32` network, for a problem that overrides the first-order products
    /// with [`step`](Self::step) and [`vjp`](Self::vjp).
    pub fn linearize(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        let (n, w) = (state.len(), state.len() + action.len());
        if jac.len() != n * w {
            return Err(Error::Shape {
                context: "MlpDynamics".into(),
                reason: format!("a Jacobian of {} values for ({n}, {w})", jac.len()),
            });
        }
        self.step(t, state, action, next)?;
        let mut unit = vec![0.0; n];
        for (i, row) in jac.chunks_exact_mut(w).enumerate() {
            row.iter_mut().for_each(|v| *v = 0.0);
            unit[i] = 1.0;
            let (gs, ga) = row.split_at_mut(n);
            self.vjp(t, &unit, gs, ga)?;
            unit[i] = 0.0;
        }
        Ok(())
    }
}

/// A [`JetMlp`] as the model: `s_{t+1} = φ([s_t, a_t])`, or `s_t + φ(…)` for a network
/// trained on increments; exact curvature for tanh networks.
///
/// ```
/// use suffice::control::JetDynamics;
/// use suffice::model::{Activation, HostLayer, HostMlp};
/// // s' = s + 0.1 a through a one-layer "network" (linear, no hidden layer).
/// let layer = HostLayer { weight: vec![1.0f32, 0.1], bias: vec![0.0], n_in: 2, n_out: 1 };
/// let net = HostMlp::from_weights(&[layer], &[], Activation::Tanh)?;
/// use suffice::model::JetMlp;
/// let mut model = JetDynamics::next_state(JetMlp::from_host(&net));
/// let (mut next, mut jac) = ([0.0], [0.0; 2]);
/// model.linearize(0, &[1.0], &[2.0], &mut next, &mut jac)?;
/// assert!((next[0] - 1.2).abs() < 1e-6 && (jac[1] - 0.1).abs() < 1e-6);
/// // A linear network has no curvature: nothing is added.
/// let mut hess = [0.0; 4];
/// model.curvature(0, &[1.0], &mut hess)?;
/// assert!(hess.iter().all(|h| h.abs() < 1e-12));
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug)]
pub struct JetDynamics {
    net: JetMlp,
    increment: bool,
    jets: Vec<Jet>,
    input: Vec<f64>,
}

impl JetDynamics {
    /// The network predicts the next state.
    pub fn next_state(net: JetMlp) -> Self {
        JetDynamics {
            net,
            increment: false,
            jets: Vec::new(),
            input: Vec::new(),
        }
    }

    /// The network predicts the change of state.
    pub fn increment(net: JetMlp) -> Self {
        JetDynamics {
            increment: true,
            ..Self::next_state(net)
        }
    }

    /// [`HostHorizonProblem::linearize`](super::HostHorizonProblem::linearize) through the network.
    pub fn linearize(
        &mut self,
        t: usize,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        let (n, w) = (state.len(), state.len() + action.len());
        if self.net.output_dim() != n || self.net.input_dim() != w {
            return Err(Error::Shape {
                context: "JetDynamics".into(),
                reason: format!(
                    "a {} → {} network for states of width {n} and actions of width {}",
                    self.net.input_dim(),
                    self.net.output_dim(),
                    action.len()
                ),
            });
        }
        if self.jets.len() <= t {
            self.jets.resize(t + 1, Jet::default());
        }
        self.input.clear();
        self.input.extend_from_slice(state);
        self.input.extend_from_slice(action);
        self.net
            .linearize(&self.input, next, jac, &mut self.jets[t])?;
        if self.increment {
            for i in 0..n {
                next[i] += state[i];
                jac[i * w + i] += 1.0;
            }
        }
        Ok(())
    }

    /// [`HostHorizonProblem::curvature`](super::HostHorizonProblem::curvature) through the network (the increment's identity
    /// adds none).
    pub fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        let jet = self
            .jets
            .get(t)
            .ok_or_else(|| Error::invalid("JetDynamics", format!("no step {t} linearised")))?;
        self.net.curvature(jet, p, hess)
    }
}

/// Any candle model of `s_{t+1}` from `[s_t, a_t]` (`(rows, n + d) → (rows, n)`) as the
/// model of a second-order horizon problem: the Jacobian by one backward pass through
/// `n` copies of the input (row `i` differentiates output `i`; the rows must not
/// interact, as they do not in any model without batch statistics), no curvature
/// (Gauss–Newton). Slower than [`JetDynamics`] by candle's per-operation overhead.
///
/// ```
/// use candle_core::{DType, Device, Tensor};
/// use suffice::control::ModuleDynamics;
/// // Any candle model: here a closure, s' = s + 0.1 a² on rows `[s, a]`.
/// let f = |x: &Tensor| -> candle_core::Result<Tensor> {
///     x.narrow(1, 0, 1)? + x.narrow(1, 1, 1)?.sqr()?.affine(0.1, 0.0)?
/// };
/// let mut model = ModuleDynamics::next_state(f, &Device::Cpu, DType::F64);
/// let (mut next, mut jac) = ([0.0], [0.0; 2]);
/// model.linearize(&[1.0], &[2.0], &mut next, &mut jac)?;
/// assert!((next[0] - 1.4).abs() < 1e-12);
/// assert!((jac[0] - 1.0).abs() < 1e-12 && (jac[1] - 0.4).abs() < 1e-12); // autograd
/// # Ok::<(), suffice::Error>(())
/// ```
pub struct ModuleDynamics<M> {
    model: M,
    increment: bool,
    device: candle_core::Device,
    dtype: candle_core::DType,
}

impl<M: candle_core::Module> ModuleDynamics<M> {
    /// The model predicts the next state; it runs on `device` in `dtype`.
    pub fn next_state(model: M, device: &candle_core::Device, dtype: candle_core::DType) -> Self {
        ModuleDynamics {
            model,
            increment: false,
            device: device.clone(),
            dtype,
        }
    }

    /// The model predicts the change of state.
    pub fn increment(model: M, device: &candle_core::Device, dtype: candle_core::DType) -> Self {
        ModuleDynamics {
            increment: true,
            ..Self::next_state(model, device, dtype)
        }
    }

    /// [`HostHorizonProblem::linearize`](super::HostHorizonProblem::linearize) through the model and autograd.
    pub fn linearize(
        &mut self,
        state: &[f64],
        action: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        use candle_core::{Tensor, Var};
        let (n, w) = (state.len(), state.len() + action.len());
        if next.len() != n || jac.len() != n * w {
            return Err(Error::Shape {
                context: "ModuleDynamics".into(),
                reason: format!(
                    "next {} and Jacobian {} for n = {n}, n + d = {w}",
                    next.len(),
                    jac.len()
                ),
            });
        }
        let row: Vec<f64> = state.iter().chain(action).copied().collect();
        let rows = Tensor::from_vec(row.repeat(n), (n, w), &self.device)?.to_dtype(self.dtype)?;
        let x = Var::from_tensor(&rows)?;
        let y = self.model.forward(x.as_tensor())?;
        if y.dims() != [n, n] {
            return Err(Error::Shape {
                context: "ModuleDynamics".into(),
                reason: format!(
                    "the model maps ({n}, {w}) to {:?}, expected ({n}, {n})",
                    y.dims()
                ),
            });
        }
        let eye = Tensor::eye(n, self.dtype, &self.device)?;
        let grads = (&y * &eye)?.sum_all()?.backward()?;
        let g = grads.get(x.as_tensor()).ok_or_else(|| {
            Error::invalid("ModuleDynamics", "the output does not depend on the input")
        })?;
        let g = crate::transfer::to_host(g)?;
        let y = crate::transfer::to_host(&y)?;
        for i in 0..n {
            next[i] = y[i * n + i] + if self.increment { state[i] } else { 0.0 };
            jac[i * w..(i + 1) * w].copy_from_slice(&g[i * w..(i + 1) * w]);
            if self.increment {
                jac[i * w + i] += 1.0;
            }
        }
        Ok(())
    }
}
