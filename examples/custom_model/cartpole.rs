//! What a user brings: a cart-pole with Coulomb and viscous friction as data, a network of
//! their own (tanh layer → layer norm → linear, plus a linear skip), a weighted error and
//! the region near the upright goal. Nothing here is special to `suffice` beyond the
//! signatures the registry takes.

use candle_core::{Module, Tensor};
use suffice::data::{Batch, Block, Dataset};
use suffice::nn::{LayerNorm, Linear, layer_norm, linear};
use suffice::rng::Rng;
use suffice::spec::ModelContext;

/// One explicit-Euler step of the cart-pole (cart mass 1, pole mass 0.1, half-length 0.5),
/// with Coulomb and viscous friction on the cart and viscous friction at the hinge.
fn step(s: [f64; 4], u: f64, dt: f64) -> [f64; 4] {
    let (g, mc, mp, l) = (9.81, 1.0, 0.1, 0.5);
    let (x, v, th, w) = (s[0], s[1], s[2], s[3]);
    let friction = 0.5 * v.signum() * (v.abs() / 0.01).min(1.0) + 0.1 * v;
    let (sin, cos) = th.sin_cos();
    let total = mc + mp;
    let temp = (u - friction + mp * l * w * w * sin) / total;
    let alpha =
        (g * sin - cos * temp - 0.02 * w / (mp * l)) / (l * (4.0 / 3.0 - mp * cos * cos / total));
    let acc = temp - mp * l * alpha * cos / total;
    [x + dt * v, v + dt * acc, th + dt * w, w + dt * alpha]
}

/// `n` transitions from uniform states and forces: the action is the force over 10 N
/// (inputs of order 1), the label the change of state over 0.02 s.
pub fn transitions(n: usize, seed: u64) -> suffice::Result<Dataset> {
    let mut rng = Rng::seed_from(seed);
    let (mut s, mut a, mut f) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..n {
        let st = [
            rng.uniform(-2.0, 2.0),
            rng.uniform(-2.0, 2.0),
            rng.uniform(-0.6, 0.6),
            rng.uniform(-2.0, 2.0),
        ];
        let u = rng.uniform(-10.0, 10.0);
        let next = step(st, u, 0.02);
        s.push(st.map(|v| v as f32));
        a.push([(u / 10.0) as f32]);
        f.push([0, 1, 2, 3].map(|j| (next[j] - st[j]) as f32));
    }
    Dataset::from_rows(&s, &a, &f)
}

/// Rows near the goal: pole within 0.08 rad of upright and turning slower than 1 rad/s.
pub fn near_goal(batch: &Batch) -> suffice::Result<Tensor> {
    let s = batch.block(Block::State);
    let th = s.narrow(1, 2, 1)?.squeeze(1)?.abs()?;
    let w = s.narrow(1, 3, 1)?.squeeze(1)?.abs()?;
    Ok((th.lt(0.08)?.to_dtype(s.dtype())? * w.lt(1.0)?.to_dtype(s.dtype())?)?)
}

/// The squared error per row with the pole's two components weighted 10×: what matters
/// for balancing.
pub fn angle_weighted(prediction: &Tensor, batch: &Batch) -> suffice::Result<Tensor> {
    let w = Tensor::new(&[1f32, 1.0, 10.0, 10.0], prediction.device())?;
    let e = (prediction - batch.target())?.sqr()?;
    Ok(e.broadcast_mul(&w)?.sum(1)?)
}

/// The user's network, built from `suffice::nn`'s layers (drop-in for candle-nn's).
pub struct SkipNet {
    hidden: Linear,
    norm: LayerNorm,
    out: Linear,
    skip: Linear,
}

/// `[model.options]` of the spec.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Options {
    width: usize,
}

impl SkipNet {
    /// Built by the registry for `[model] kind = "custom", name = "skip_net"`.
    pub fn build(ctx: &ModelContext) -> suffice::Result<Self> {
        let Options { width } = ctx.options()?;
        let vb = &ctx.vb;
        Ok(SkipNet {
            hidden: linear(ctx.input, width, vb.pp("hidden"))?,
            norm: layer_norm(width, 1e-5, vb.pp("norm"))?,
            out: linear(width, ctx.output, vb.pp("out"))?,
            skip: linear(ctx.input, ctx.output, vb.pp("skip"))?,
        })
    }
}

impl Module for SkipNet {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.norm.forward(&self.hidden.forward(x)?.tanh()?)?;
        self.out.forward(&h)? + self.skip.forward(x)?
    }
}
