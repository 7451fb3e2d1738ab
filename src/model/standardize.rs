//! Standardisation: the network sees inputs and makes outputs of order one while the
//! model, and every function of its prediction, stays in the user's units:
//! `φ(x) = μ_y + σ_y ⊙ net((x − μ_x) / σ_x)`.
//!
//! The statistics come from the training rows (for a residual model, of the target minus
//! the base) and live in the model's `VarMap` under [`STATS_PREFIX`], so a checkpoint
//! keeps them and loading one restores them; they are not trained
//! ([`crate::model::trainable_by_name`] leaves them out).

use super::{HostLayer, HostMlp};
use crate::data::{Block, Rows};
use crate::error::{Error, Result};
use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::VarMap;

/// Where the statistics live in a `VarMap`: `standardize.{input,target}.{mean,scale}`.
pub const STATS_PREFIX: &str = "standardize.";

const NAMES: [&str; 4] = [
    "standardize.input.mean",
    "standardize.input.scale",
    "standardize.target.mean",
    "standardize.target.scale",
];

/// Rows read at a time while the statistics are summed.
const CHUNK: usize = 4096;

/// Per-column shift and scale, `z = (x − mean) / scale`.
#[derive(Clone, Debug, PartialEq)]
pub struct Affine {
    /// The column means.
    pub mean: Vec<f32>,
    /// The column standard deviations; 1 for a column that is constant (its spread under
    /// a millionth of its size), which is then only shifted.
    pub scale: Vec<f32>,
}

impl Affine {
    /// From per-column sums over `n` rows (two passes: `sum`, then `sq` of the deviations).
    fn from_sums(n: usize, mean: &[f64], sq: &[f64]) -> Self {
        let scale = mean
            .iter()
            .zip(sq)
            .map(|(&m, &s)| {
                let std = (s / n.max(1) as f64).sqrt();
                if std > 1e-6 * m.abs() && std > 1e-12 {
                    std as f32
                } else {
                    1.0
                }
            })
            .collect();
        Affine {
            mean: mean.iter().map(|&m| m as f32).collect(),
            scale,
        }
    }
}

/// The input's and the target's [`Affine`] maps.
#[derive(Clone, Debug, PartialEq)]
pub struct Standardizer {
    /// Of the model's input (state, then action).
    pub input: Affine,
    /// Of what the network produces: the target, or the target minus `base` for a
    /// residual model.
    pub target: Affine,
}

/// Per column of `t` (rows × width) added into `acc`: `Σ (x − shift)^p`, p = 1 or 2.
fn add_columns(t: &Tensor, shift: Option<&[f64]>, acc: &mut [f64]) -> Result<()> {
    let width = acc.len();
    let values = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    for row in values.chunks(width.max(1)) {
        for (j, (a, &x)) in acc.iter_mut().zip(row).enumerate() {
            match shift {
                None => *a += x,
                Some(m) => *a += (x - m[j]) * (x - m[j]),
            }
        }
    }
    Ok(())
}

impl Standardizer {
    /// The statistics of `data`: of its input, and of its target less `base`'s
    /// prediction when there is a base. Sums run in `f64` in row order, so the same rows
    /// give the same bits.
    pub fn fit<R: Rows + ?Sized>(
        data: &R,
        base: Option<&dyn Module>,
        device: &Device,
    ) -> Result<Self> {
        let n = data.len();
        if n == 0 {
            return Err(Error::invalid(
                "standardize",
                "there are no training rows to take the statistics from",
            ));
        }
        let (wi, wt) = (data.dim(Block::Input), data.dim(Block::Target));
        let learned = |b: &crate::data::Batch| -> Result<Tensor> {
            Ok(match base {
                Some(f) => (b.target() - f.forward(b.input())?)?,
                None => b.target().clone(),
            })
        };
        let (mut mi, mut mt) = (vec![0.0; wi], vec![0.0; wt]);
        for b in crate::data::chunks(data, CHUNK, device) {
            let b = b?;
            add_columns(b.input(), None, &mut mi)?;
            add_columns(&learned(&b)?, None, &mut mt)?;
        }
        mi.iter_mut()
            .chain(mt.iter_mut())
            .for_each(|m| *m /= n as f64);
        let (mut si, mut st) = (vec![0.0; wi], vec![0.0; wt]);
        for b in crate::data::chunks(data, CHUNK, device) {
            let b = b?;
            add_columns(b.input(), Some(&mi), &mut si)?;
            add_columns(&learned(&b)?, Some(&mt), &mut st)?;
        }
        Ok(Standardizer {
            input: Affine::from_sums(n, &mi, &si),
            target: Affine::from_sums(n, &mt, &st),
        })
    }

    /// Puts the statistics into `varmap` under [`STATS_PREFIX`] (replacing any there).
    pub fn store(&self, varmap: &VarMap, device: &Device) -> Result<()> {
        let values = [
            &self.input.mean,
            &self.input.scale,
            &self.target.mean,
            &self.target.scale,
        ];
        let mut vars = varmap
            .data()
            .lock()
            .map_err(|_| Error::invalid("varmap", "the VarMap's lock is poisoned"))?;
        for (name, v) in NAMES.iter().zip(values) {
            let t = Tensor::from_slice(v, v.len(), device)?;
            vars.insert((*name).to_string(), Var::from_tensor(&t)?);
        }
        Ok(())
    }

    /// The statistics stored in `varmap`, if it holds all four; `None` if it holds none.
    pub fn stored(varmap: &VarMap) -> Result<Option<Self>> {
        let vars = super::vars_by_name(varmap)?;
        let get = |name: &str| -> Result<Option<Vec<f32>>> {
            vars.iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| {
                    Ok(v.as_tensor()
                        .to_dtype(DType::F32)?
                        .flatten_all()?
                        .to_vec1()?)
                })
                .transpose()
        };
        let mut got = NAMES.iter().map(|n| get(n)).collect::<Result<Vec<_>>>()?;
        if got.iter().all(Option::is_none) {
            return Ok(None);
        }
        let mut take = |i: usize| {
            got[i].take().ok_or_else(|| {
                Error::invalid(NAMES[i], "the model holds some statistics but not this one")
            })
        };
        Ok(Some(Standardizer {
            input: Affine {
                mean: take(0)?,
                scale: take(1)?,
            },
            target: Affine {
                mean: take(2)?,
                scale: take(3)?,
            },
        }))
    }

    /// Folds the statistics into a host network that takes and makes standardised values:
    /// the result takes and makes the user's (`W·diag(1/σ_x)` and `b − W·(μ_x/σ_x)` in the
    /// first layer, `diag(σ_y)·W` and `σ_y ⊙ b + μ_y` in the last), so a controller plans
    /// through the same numbers at no cost per call.
    pub fn fold(&self, host: &HostMlp) -> Result<HostMlp> {
        let (mut layers, slopes) = host.weights();
        let bad = |what: &str, want: usize, got: usize| {
            Error::invalid(
                "standardize",
                format!("{got} {what} statistics for a network of {want}"),
            )
        };
        let first = layers
            .first_mut()
            .ok_or_else(|| Error::invalid("layers", "no layer"))?;
        if first.n_in != self.input.mean.len() {
            return Err(bad("input", first.n_in, self.input.mean.len()));
        }
        fold_input(first, &self.input);
        let last = layers
            .last_mut()
            .ok_or_else(|| Error::invalid("layers", "no layer"))?;
        if last.n_out != self.target.mean.len() {
            return Err(bad("target", last.n_out, self.target.mean.len()));
        }
        for (o, (&m, &s)) in self.target.mean.iter().zip(&self.target.scale).enumerate() {
            for w in &mut last.weight[o * last.n_in..(o + 1) * last.n_in] {
                *w *= s;
            }
            last.bias[o] = s * last.bias[o] + m;
        }
        HostMlp::from_weights(&layers, &slopes, host.activation())
    }
}

fn fold_input(layer: &mut HostLayer<f32>, input: &Affine) {
    for o in 0..layer.n_out {
        let row = &mut layer.weight[o * layer.n_in..(o + 1) * layer.n_in];
        let mut shift = 0.0f64;
        for (w, (&m, &s)) in row.iter_mut().zip(input.mean.iter().zip(&input.scale)) {
            *w /= s;
            shift += f64::from(*w) * f64::from(m);
        }
        layer.bias[o] -= shift as f32;
    }
}

/// `μ_y + σ_y ⊙ net((x − μ_x) / σ_x)`: the statistics read from the `VarMap` they were
/// stored in, as views that a loaded checkpoint updates.
///
/// ```
/// use candle_core::{Device, Module, Tensor};
/// use candle_nn::VarMap;
/// use suffice::data::Dataset;
/// use suffice::model::{Standardized, Standardizer};
/// let dev = Device::Cpu;
/// // Inputs of order 100, targets of order 0.01.
/// let s = [[100.0f32], [300.0], [500.0], [700.0]];
/// let a = [[0.0f32], [1.0], [0.0], [1.0]];
/// let f = [[0.01f32], [0.03], [0.01], [0.03]];
/// let rows = Dataset::from_rows(&s, &a, &f)?;
/// let varmap = VarMap::new();
/// let st = Standardizer::fit(&rows, None, &dev)?;
/// assert_eq!(st.input.mean, vec![400.0, 0.5]);
/// st.store(&varmap, &dev)?;
/// // A "network" that outputs 0 whatever it is given: the model predicts μ_y.
/// let zero = |x: &Tensor| x.narrow(1, 0, 1)?.zeros_like();
/// let model = Standardized::new(zero, &varmap)?;
/// let y = model.forward(&Tensor::new(&[[250.0f32, 1.0]], &dev)?)?;
/// assert!((y.to_vec2::<f32>()?[0][0] - 0.02).abs() < 1e-7);
/// // The statistics are kept with the weights, and read back from them.
/// assert_eq!(Standardizer::stored(&varmap)?, Some(st));
/// # Ok::<(), suffice::Error>(())
/// ```
pub struct Standardized<N> {
    net: N,
    stats: [Tensor; 4],
}

impl<N: Module> Standardized<N> {
    /// `net` wrapped in the statistics that `varmap` holds ([`Standardizer::store`]).
    pub fn new(net: N, varmap: &VarMap) -> Result<Self> {
        let vars = super::vars_by_name(varmap)?;
        let get = |name: &str| -> Result<Tensor> {
            vars.iter()
                .find(|(n, _)| n == name)
                .map(|(_, v)| v.as_tensor().detach())
                .ok_or_else(|| {
                    Error::invalid(
                        name,
                        "not in the model's variables: store the statistics first",
                    )
                })
        };
        Ok(Standardized {
            net,
            stats: [
                get(NAMES[0])?,
                get(NAMES[1])?,
                get(NAMES[2])?,
                get(NAMES[3])?,
            ],
        })
    }
}

impl<N: Module> Module for Standardized<N> {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        let [im, is, tm, ts] = &self.stats;
        let dt = xs.dtype();
        let z = xs
            .broadcast_sub(&im.to_dtype(dt)?)?
            .broadcast_div(&is.to_dtype(dt)?)?;
        let y = self.net.forward(&z)?;
        let (got, want) = (y.dim(candle_core::D::Minus1)?, ts.dim(0)?);
        if got != want {
            return Err(candle_core::Error::Msg(format!(
                "the network gives {got} columns, the target has {want}"
            )));
        }
        y.broadcast_mul(&ts.to_dtype(dt)?)?
            .broadcast_add(&tm.to_dtype(dt)?)
    }
}
