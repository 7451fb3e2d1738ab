//! A multi-layer perceptron, built from a prefixed `VarBuilder` the candle-nn way, with
//! a seeded initialisation (candle's CPU device cannot be seeded).

use crate::error::{Error, Result};
pub use crate::ops::activation::Activation;
use crate::ops::fused_mlp::{Forward, Plan};
use crate::rng::Rng;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{Linear, Module, VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

/// Sizes and activation of an MLP.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MlpConfig {
    /// Input width.
    pub input: usize,
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Output width.
    pub output: usize,
    /// Hidden activation.
    #[serde(default)]
    pub activation: Activation,
}

impl MlpConfig {
    /// The paper's network: two hidden layers of 128 with PReLU.
    pub fn paper(input: usize, output: usize) -> Self {
        MlpConfig {
            input,
            hidden: vec![128, 128],
            output,
            activation: Activation::Prelu,
        }
    }

    /// Checks that every width is positive.
    pub fn check(&self) -> Result<()> {
        let widths = std::iter::once(("input".to_string(), self.input))
            .chain(
                self.hidden
                    .iter()
                    .enumerate()
                    .map(|(i, &h)| (format!("hidden[{i}]"), h)),
            )
            .chain(std::iter::once(("output".to_string(), self.output)));
        for (name, w) in widths {
            if w == 0 {
                return Err(Error::invalid(
                    format!("model.{name}"),
                    "layer widths must be at least 1",
                ));
            }
        }
        Ok(())
    }

    fn widths(&self) -> Vec<usize> {
        let mut w = vec![self.input];
        w.extend(&self.hidden);
        w.push(self.output);
        w
    }

    /// Number of trainable scalars.
    pub fn parameter_count(&self) -> usize {
        let w = self.widths();
        let linear: usize = w.windows(2).map(|p| p[0] * p[1] + p[1]).sum();
        let prelu = if self.activation == Activation::Prelu {
            self.hidden.iter().sum()
        } else {
            0
        };
        linear + prelu
    }

    /// Puts seeded initial values for every variable under `prefix` into `varmap`:
    /// weights and biases `U(−1/√fan_in, 1/√fan_in)` (PyTorch's default), PReLU slopes 0.25.
    pub fn init_vars(
        &self,
        varmap: &VarMap,
        prefix: &str,
        seed: u64,
        device: &Device,
    ) -> Result<()> {
        self.check()?;
        let mut rng = Rng::seed_from(seed);
        let mut data = varmap
            .data()
            .lock()
            .map_err(|_| Error::invalid("varmap", "the VarMap's lock is poisoned"))?;
        let name = |s: String| {
            if prefix.is_empty() {
                s
            } else {
                format!("{prefix}.{s}")
            }
        };
        let w = self.widths();
        for (k, pair) in w.windows(2).enumerate() {
            let (fan_in, fan_out) = (pair[0], pair[1]);
            let bound = 1.0 / (fan_in as f64).sqrt();
            let mut draw = |n: usize| -> Vec<f32> {
                (0..n).map(|_| rng.uniform(-bound, bound) as f32).collect()
            };
            let weight = Tensor::from_vec(draw(fan_in * fan_out), (fan_out, fan_in), device)?;
            let bias = Tensor::from_vec(draw(fan_out), fan_out, device)?;
            data.insert(name(format!("l{k}.weight")), Var::from_tensor(&weight)?);
            data.insert(name(format!("l{k}.bias")), Var::from_tensor(&bias)?);
            if self.activation == Activation::Prelu && k + 1 < w.len() - 1 {
                let alpha = Tensor::full(0.25f32, fan_out, device)?;
                data.insert(name(format!("a{k}.alpha")), Var::from_tensor(&alpha)?);
            }
        }
        Ok(())
    }
}

/// A multi-layer perceptron.
#[derive(Clone, Debug)]
pub struct Mlp {
    layers: Vec<Linear>,
    slopes: Vec<Tensor>,
    activation: Activation,
    plan: Plan,
    /// The flat parameter vector of frozen weights, made on first use.
    frozen: std::sync::OnceLock<Tensor>,
}

impl Mlp {
    /// Builds the network from `vb` (variables `l{k}.weight`, `l{k}.bias`, `a{k}.alpha`).
    pub fn new(config: &MlpConfig, vb: VarBuilder) -> Result<Self> {
        config.check()?;
        let w = config.widths();
        let mut layers = Vec::with_capacity(w.len() - 1);
        let mut slopes = Vec::new();
        for (k, pair) in w.windows(2).enumerate() {
            let lvb = vb.pp(format!("l{k}"));
            let weight = lvb.get((pair[1], pair[0]), "weight")?;
            let bias = lvb.get(pair[1], "bias")?;
            layers.push(Linear::new(weight, Some(bias)));
            if config.activation == Activation::Prelu && k + 1 < w.len() - 1 {
                slopes.push(vb.pp(format!("a{k}")).get(pair[1], "alpha")?);
            }
        }
        Ok(Mlp {
            layers,
            slopes,
            activation: config.activation,
            plan: Plan::new(w, config.activation),
            frozen: std::sync::OnceLock::new(),
        })
    }

    /// A new network with seeded initial values, its variables in `varmap` under `prefix`.
    ///
    /// ```
    /// use candle_nn::{Module, VarMap};
    /// use suffice::prelude::*;
    /// let vars = VarMap::new();
    /// let net = Mlp::seeded(&MlpConfig::paper(8, 3), &vars, "net", 42, &candle_core::Device::Cpu)?;
    /// let y = net.forward(&candle_core::Tensor::zeros((4, 8), candle_core::DType::F32, &candle_core::Device::Cpu)?)?;
    /// assert_eq!(y.dims(), [4, 3]);
    /// assert_eq!(vars.all_vars().iter().map(|v| v.elem_count()).sum::<usize>(), MlpConfig::paper(8, 3).parameter_count());
    /// # Ok::<(), suffice::Error>(())
    /// ```
    pub fn seeded(
        config: &MlpConfig,
        varmap: &VarMap,
        prefix: &str,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        config.init_vars(varmap, prefix, seed, device)?;
        let vb = VarBuilder::from_varmap(varmap, DType::F32, device);
        let vb = if prefix.is_empty() { vb } else { vb.pp(prefix) };
        Mlp::new(config, vb)
    }

    /// The linear layers, first to last.
    pub fn layers(&self) -> &[Linear] {
        &self.layers
    }

    /// The hidden activation.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// The PReLU slopes per hidden layer (empty for other activations).
    pub fn slopes(&self) -> &[Tensor] {
        &self.slopes
    }

    fn activate(&self, k: usize, x: Tensor) -> candle_core::Result<Tensor> {
        match self.activation {
            // Fused (one pass forward, one backward) where it can; candle-nn's `prelu`
            // costs about fourteen elementwise ops backward.
            Activation::Prelu => crate::ops::prelu(&x, &self.slopes[k]),
            Activation::Relu => x.relu(),
            Activation::Tanh => x.tanh(),
        }
    }
}

impl Mlp {
    /// The whole network as one fused operation, where it applies (CPU, `f32`, a batch
    /// of rows, biases present).
    fn fused(&self, xs: &Tensor) -> candle_core::Result<Option<Tensor>> {
        let weights: Option<Vec<(&Tensor, &Tensor)>> = self
            .layers
            .iter()
            .map(|l| l.bias().map(|b| (l.weight(), b)))
            .collect();
        let Some(weights) = weights else {
            return Ok(None);
        };
        let mut all: Vec<&Tensor> = weights.iter().flat_map(|(w, b)| [*w, *b]).collect();
        all.extend(&self.slopes);
        all.push(xs);
        if xs.rank() != 2 || !crate::ops::fusable(&all) {
            return Ok(None);
        }
        // Frozen weights (no variable behind any of them) cannot change: their flat copy
        // is made once. Variables are copied every call, so training sees every update.
        let frozen = !all[..all.len() - 1].iter().any(|t| t.track_op());
        let flat = match self.frozen.get() {
            Some(flat) if frozen => flat.clone(),
            _ => {
                let flat = Tensor::cat(&Plan::parts(&weights, &self.slopes)?, 0)?;
                if frozen {
                    let _ = self.frozen.set(flat.clone());
                }
                flat
            }
        };
        let op = Forward::new(self.plan.clone());
        let xs = xs.contiguous()?;
        Ok(Some(if xs.track_op() || flat.track_op() {
            xs.apply_op2(&flat, op)?
        } else {
            xs.apply_op2_no_bwd(&flat, &op)?
        }))
    }

    /// The forward pass layer by layer (the fused layers where they apply, candle's ops
    /// otherwise), one autograd node per operation. `forward` runs the whole network as
    /// one node where it can; both give the same values and gradients.
    pub fn forward_by_layer(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let last = self.layers.len() - 1;
        let mut x = xs.clone();
        for (k, layer) in self.layers.iter().enumerate() {
            x = match layer.bias() {
                Some(b) if x.rank() == 2 => crate::ops::linear_forward(&x, layer.weight(), b)?,
                _ => layer.forward(&x)?,
            };
            if k < last {
                x = self.activate(k, x)?;
            }
        }
        Ok(x)
    }
}

impl Module for Mlp {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        match self.fused(xs)? {
            Some(y) => Ok(y),
            None => self.forward_by_layer(xs),
        }
    }
}
