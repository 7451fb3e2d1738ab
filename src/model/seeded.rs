//! A `VarBuilder` whose new variables are drawn from the crate's seeded generator, so a
//! user's model built the candle-nn way (`candle_nn::linear(…, vb.pp("l1"))`) starts from
//! the same weights on every run. candle's own `VarMap` draws from an unseedable source.
//!
//! Each variable's stream is forked from the seed by its full name, so the weights do not
//! depend on the order in which layers are built.

use crate::rng::Rng;
use candle_core::{DType, Device, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};

/// The backend: a `VarMap` that new variables go into, and the seed they are drawn with.
struct Seeded {
    varmap: VarMap,
    seed: u64,
}

/// FNV-1a: a stable hash of a variable's name (std's hasher may change between releases).
fn name_stream(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

fn draw(init: Init, shape: &Shape, rng: &mut Rng) -> Vec<f64> {
    let n = shape.elem_count();
    match init {
        Init::Const(c) => vec![c; n],
        Init::Uniform { lo, up } => (0..n).map(|_| rng.uniform(lo, up)).collect(),
        Init::Randn { mean, stdev } => (0..n).map(|_| mean + stdev * rng.normal()).collect(),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            let std = non_linearity.gain() / (fan.for_shape(shape).max(1) as f64).sqrt();
            match dist {
                candle_nn::init::NormalOrUniform::Uniform => {
                    let bound = 3f64.sqrt() * std;
                    (0..n).map(|_| rng.uniform(-bound, bound)).collect()
                }
                candle_nn::init::NormalOrUniform::Normal => {
                    (0..n).map(|_| std * rng.normal()).collect()
                }
            }
        }
    }
}

impl SimpleBackend for Seeded {
    fn get(
        &self,
        shape: Shape,
        name: &str,
        init: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut vars = self
            .varmap
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("the VarMap's lock is poisoned".into()))?;
        if let Some(v) = vars.get(name) {
            if v.shape() != &shape {
                candle_core::bail!(
                    "variable `{name}` exists with shape {:?}, asked for {shape:?}",
                    v.shape()
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let mut rng = Rng::seed_from(self.seed).fork(name_stream(name));
        let values = draw(init, &shape, &mut rng);
        let t = Tensor::from_vec(values, shape, dev)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&t)?;
        let out = var.as_tensor().clone();
        vars.insert(name.to_string(), var);
        Ok(out)
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("`{name}`: a seeded VarBuilder creates variables, use `get`")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap
            .data()
            .lock()
            .map(|v| v.contains_key(name))
            .unwrap_or(false)
    }
}

/// A `VarBuilder` that puts every variable it is asked for into `varmap` (a clone shares
/// the variables), drawn from `seed` by the variable's name; variables already there are
/// returned as they are. `DType::F32` is what the crate's fast paths take. The CLI builds
/// every model, registered ones included, through one of these (prefix `net`).
///
/// ```
/// use candle_core::{DType, Device};
/// use candle_nn::VarMap;
/// let weights = |seed| -> candle_core::Result<Vec<f32>> {
///     let varmap = VarMap::new();
///     let vb = suffice::model::seeded_var_builder(&varmap, seed, DType::F32, &Device::Cpu);
///     let layer = suffice::nn::linear(4, 2, vb.pp("net").pp("l1"))?;
///     layer.weight().flatten_all()?.to_vec1()
/// };
/// // The same seed and names: the same weights, bit for bit; another seed: others.
/// assert_eq!(weights(3)?, weights(3)?);
/// assert_ne!(weights(3)?, weights(4)?);
/// # Ok::<(), candle_core::Error>(())
/// ```
pub fn seeded_var_builder(
    varmap: &VarMap,
    seed: u64,
    dtype: DType,
    device: &Device,
) -> VarBuilder<'static> {
    let backend: Box<dyn SimpleBackend> = Box::new(Seeded {
        varmap: varmap.clone(),
        seed,
    });
    VarBuilder::from_backend(backend, dtype, device.clone())
}

/// The variables of `varmap` with their names, in the order of the names:
/// `VarMap::all_vars` follows a hash map's order, which changes between runs, and a sum
/// over variables (a gradient norm) in a changing order changes its last bits.
pub fn vars_by_name(varmap: &VarMap) -> crate::error::Result<Vec<(String, Var)>> {
    let vars = varmap
        .data()
        .lock()
        .map_err(|_| crate::error::Error::invalid("varmap", "the VarMap's lock is poisoned"))?;
    let mut named: Vec<(String, Var)> = vars.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(named)
}

/// [`vars_by_name`] without the statistics of a standardised model
/// ([`crate::model::STATS_PREFIX`]): the variables an optimiser should move.
pub fn trainable_by_name(varmap: &VarMap) -> crate::error::Result<Vec<(String, Var)>> {
    let mut named = vars_by_name(varmap)?;
    named.retain(|(n, _)| !n.starts_with(super::STATS_PREFIX));
    Ok(named)
}

/// The spec's MLP stored in `varmap` under `prefix` (`{prefix}.l{k}.weight`, `.bias`,
/// `{prefix}.a{k}.alpha`) as a [`crate::model::HostMlp`] for the controllers, with a
/// standardised model's statistics folded into its first and last layers
/// ([`crate::model::Standardizer::fold`]): it maps the user's units to the user's units.
pub fn host_mlp(
    varmap: &VarMap,
    prefix: &str,
    activation: crate::model::Activation,
) -> crate::error::Result<crate::model::HostMlp> {
    let vars = vars_by_name(varmap)?;
    let get = |name: String| -> crate::error::Result<Option<(Vec<f32>, Vec<usize>)>> {
        let Some((_, v)) = vars.iter().find(|(n, _)| *n == name) else {
            return Ok(None);
        };
        let t = v.as_tensor();
        let values = t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
        Ok(Some((values, t.dims().to_vec())))
    };
    let (mut layers, mut slopes) = (Vec::new(), Vec::new());
    for k in 0.. {
        let Some((weight, dims)) = get(format!("{prefix}.l{k}.weight"))? else {
            break;
        };
        let (n_out, n_in) = match dims[..] {
            [o, i] => (o, i),
            _ => {
                return Err(crate::error::Error::invalid(
                    format!("{prefix}.l{k}.weight"),
                    format!("a weight of shape {dims:?}, not (out, in)"),
                ));
            }
        };
        let bias = match get(format!("{prefix}.l{k}.bias"))? {
            Some((b, _)) => b,
            None => vec![0.0; n_out],
        };
        layers.push(crate::model::HostLayer {
            weight,
            bias,
            n_in,
            n_out,
        });
        if let Some((alpha, _)) = get(format!("{prefix}.a{k}.alpha"))? {
            slopes.push(alpha);
        }
    }
    let host = crate::model::HostMlp::from_weights(&layers, &slopes, activation)?;
    match crate::model::Standardizer::stored(varmap)? {
        Some(s) => s.fold(&host),
        None => Ok(host),
    }
}
