//! The whole [`Mlp`](crate::model::Mlp) as one candle operation, on the CPU in `f32`: the
//! parameters go in as one flat vector (a `cat` of the variables, so each still gets its
//! gradient by autograd), the forward pass keeps its activations for the hand-written
//! backward. candle's autograd then sees one node instead of a dozen, which saves the
//! zero-fill and add it spends on every intermediate gradient.
//!
//! It runs the same kernels, in the same order, as the layer-by-layer fused path
//! ([`linear_forward`](super::linear_forward), [`prelu`](super::prelu)), so both give the same values
//! and gradients (checked in `tests/suite/fused.rs`).

use super::activation::Activation;
use super::prelu::{MaskGradLoop, MaskLoop};
use super::values;
use crate::kernels::{
    ColumnSums, Kernel, Pool, View, dispatch, matmul_serial as matmul, pair, product_uninit,
};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;
use std::mem::MaybeUninit;
use std::sync::{Arc, Mutex};

/// Layer widths, activation, and where each layer's parameters sit in the flat vector:
/// per layer its weight `(out, in)` row-major, its bias, then (PReLU, hidden layers)
/// its slopes.
#[derive(Clone, Debug)]
pub(crate) struct Plan {
    widths: Vec<usize>,
    activation: Activation,
    /// (weight, bias, slopes) offsets per layer.
    offsets: Vec<(usize, usize, Option<usize>)>,
    len: usize,
    /// The activations' buffers between steps, shared by the plan's clones.
    pool: Arc<Pool>,
}

impl Plan {
    pub fn new(widths: Vec<usize>, activation: Activation) -> Self {
        let layers = widths.len().saturating_sub(1);
        let mut offsets = Vec::with_capacity(layers);
        let mut at = 0;
        for k in 0..layers {
            let (i, o) = (widths[k], widths[k + 1]);
            let (w, b) = (at, at + o * i);
            at = b + o;
            let a = (activation == Activation::Prelu && k + 1 < layers).then(|| {
                at += o;
                at - o
            });
            offsets.push((w, b, a));
        }
        Plan {
            widths,
            activation,
            offsets,
            len: at,
            pool: Arc::default(),
        }
    }

    /// The tensors to `cat` into the flat vector, in order.
    pub fn parts(
        weights: &[(&Tensor, &Tensor)],
        slopes: &[Tensor],
    ) -> Result<Vec<Tensor>, candle_core::Error> {
        let mut parts = Vec::with_capacity(3 * weights.len());
        for (k, (w, b)) in weights.iter().enumerate() {
            parts.push(w.flatten_all()?);
            parts.push((*b).clone());
            if let Some(a) = slopes.get(k) {
                parts.push(a.clone());
            }
        }
        Ok(parts)
    }

    fn layers(&self) -> usize {
        self.offsets.len()
    }
}

/// What the backward pass needs from the forward: pre-activations and inputs of the
/// hidden layers.
struct Saved {
    z: Vec<Vec<f32>>,
    h: Vec<Vec<f32>>,
    /// Where the buffers go back when the backward pass no longer needs them.
    pool: Arc<Pool>,
}

impl Drop for Saved {
    fn drop(&mut self) {
        for b in self.z.drain(..).chain(self.h.drain(..)) {
            self.pool.give(b);
        }
    }
}

/// `split`: whether each layer's work may run as two row halves side by side (the bits
/// are the same either way).
fn forward(
    plan: &Plan,
    (x, n, p): (&[f32], usize, &[f32]),
    split: bool,
) -> candle_core::Result<(Vec<f32>, Saved)> {
    let last = plan.layers() - 1;
    let mut saved = Saved {
        z: Vec::with_capacity(last),
        h: Vec::with_capacity(last),
        pool: plan.pool.clone(),
    };
    for (k, &(wo, bo, ao)) in plan.offsets.iter().enumerate() {
        let (i, o) = (plan.widths[k], plan.widths[k + 1]);
        let input: &[f32] = if k == 0 { x } else { &saved.h[k - 1] };
        let w = View::rows(&p[wo..wo + o * i], o, i).t();
        let (bias, slopes) = (&p[bo..bo + o], ao.map(|ao| &p[ao..ao + o]));
        let hidden = k < last;
        // The output goes to candle; the hidden layers' buffers come back to the pool.
        let (mut z, mut h) = if hidden {
            (plan.pool.take(n * o), plan.pool.take(n * o))
        } else {
            (Vec::with_capacity(n * o), Vec::new())
        };
        // The product into `z` unfilled, then the bias and the activation in one pass
        // over it (`acc + b` is the bits of `gemm` adding into a bias-filled `z`).
        let layer = |z: &mut [MaybeUninit<f32>],
                     h: &mut [MaybeUninit<f32>],
                     x: &[f32],
                     rows: usize|
         -> candle_core::Result<()> {
            let z = product_uninit(z, View::rows(x, rows, i), w)?;
            // `BiasActivate` writes all of `h` only with these lengths (the `set_len`
            // below relies on it); the plan gives them, checked here all the same.
            if bias.len() != o
                || slopes.is_some_and(|a| a.len() != o)
                || !(h.is_empty() || h.len() == z.len())
            {
                candle_core::bail!("suffice-mlp: layer {k} of {o} outputs, parameters misplaced");
            }
            dispatch(BiasActivate {
                activation: plan.activation,
                z,
                bias,
                slopes,
                h,
            });
            Ok(())
        };
        let zs = &mut z.spare_capacity_mut()[..n * o];
        let hs = &mut h.spare_capacity_mut()[..if hidden { n * o } else { 0 }];
        if split && n >= SPLIT_ROWS {
            // Row halves: each output row depends on its own input row only, and gemm
            // takes the same path for either half as for the whole, so the bits are one
            // product's (tests/suite/fused.rs) and do not depend on the threads.
            let half = n / 2;
            let (zt, zb) = zs.split_at_mut(half * o);
            let (ht, hb) = hs.split_at_mut(if hidden { half * o } else { 0 });
            let (xt, xb) = input.split_at(half * i);
            both(|| layer(zt, ht, xt, half), || layer(zb, hb, xb, n - half))?;
        } else {
            layer(zs, hs, input, n)?;
        }
        // SAFETY: every `layer` call returned `Ok`: `product_uninit` wrote all of its
        // part of `z`, and `BiasActivate` all of its part of `h` (of the same length).
        unsafe {
            z.set_len(n * o);
            h.set_len(if hidden { n * o } else { 0 });
        }
        if !hidden {
            return Ok((z, saved));
        }
        saved.z.push(z);
        saved.h.push(h);
    }
    candle_core::bail!("fused mlp: no layers")
}

/// `[∂L/∂p | ∂L/∂x]` from `gy = ∂L/∂y`; each part only if wanted.
fn backward(
    plan: &Plan,
    (x, n, p): (&[f32], usize, &[f32]),
    saved: &Saved,
    gy: &[f32],
    (want_p, want_x): (bool, bool),
    split: bool,
) -> candle_core::Result<Vec<f32>> {
    let i0 = plan.widths[0];
    let np = if want_p { plan.len } else { 0 };
    let mut out = vec![0.0f32; np + if want_x { n * i0 } else { 0 }];
    let (gp, gx) = out.split_at_mut(np);
    let mut g = plan.pool.take(gy.len());
    g.extend_from_slice(gy);
    for k in (0..plan.layers()).rev() {
        let (wo, bo, _) = plan.offsets[k];
        let (i, o) = (plan.widths[k], plan.widths[k + 1]);
        let input: &[f32] = if k == 0 { x } else { &saved.h[k - 1] };
        let w = View::rows(&p[wo..wo + o * i], o, i);
        // The weights' and bias's gradients, independent of the input's: the two run side
        // by side where there are threads (each is computed whole, so the bits are the
        // same either way).
        let gv = View::rows(&g, n, o);
        let params = |gp: &mut [f32]| -> candle_core::Result<()> {
            let (gw, gb) = gp.split_at_mut(o * i);
            matmul(gw, gv.t(), View::rows(input, n, i), false)?;
            dispatch(ColumnSums { m: &g, out: gb });
            Ok(())
        };
        if k == 0 {
            if want_p {
                params(&mut gp[wo..bo + o])?;
            }
            if want_x {
                matmul(gx, gv, w, false)?;
            }
            break;
        }
        // Then through the activation that made this layer's input; the expressions are
        // candle's backward ones (ReLU's mask is `z ≥ 0`, tanh's `1 − h²`). PReLU's
        // slopes are layer k − 1's last parameters, just before layer k's weights.
        let (z, h) = (&saved.z[k - 1], &saved.h[k - 1]);
        let ao = plan.offsets[k - 1].2;
        let input_grad = |slopes: Option<&mut [f32]>| -> candle_core::Result<Vec<f32>> {
            let mut gh = plan.pool.take(n * i);
            product_uninit(&mut gh.spare_capacity_mut()[..n * i], gv, w)?;
            // SAFETY: `product_uninit` returned `Ok`: all `n · i` values are written.
            unsafe { gh.set_len(n * i) };
            match (plan.activation, ao, slopes) {
                (Activation::Prelu, Some(ao), Some(ga)) => dispatch(MaskGradLoop {
                    x: z,
                    a: &p[ao..ao + i],
                    g: &mut gh,
                    ga,
                }),
                (Activation::Prelu, Some(ao), None) => dispatch(MaskLoop {
                    x: z,
                    a: &p[ao..ao + i],
                    g: &mut gh,
                }),
                (Activation::Tanh, ..) => gh
                    .iter_mut()
                    .zip(h)
                    .for_each(|(g, &h)| *g = 0.0 - *g * (h * h - 1.0)),
                _ => gh
                    .iter_mut()
                    .zip(z)
                    .for_each(|(g, &z)| *g *= if z >= 0.0 { 1.0 } else { 0.0 }),
            }
            Ok(gh)
        };
        let (before, this) = gp.split_at_mut(wo.min(gp.len()));
        let slopes = match ao {
            Some(ao) if want_p => Some(&mut before[ao..ao + i]),
            _ => None,
        };
        let gh = if !want_p {
            input_grad(None)?
        } else if split && n >= SPLIT_ROWS {
            both(|| params(&mut this[..o * i + o]), || input_grad(slopes))?.1
        } else {
            params(&mut this[..o * i + o])?;
            input_grad(slopes)?
        };
        plan.pool.give(std::mem::replace(&mut g, gh));
    }
    plan.pool.give(g);
    Ok(out)
}

/// `z += bias` row by row and, for a hidden layer (`h` as long as `z`), `h = act(z)`
/// written into `h`; the output layer passes an empty `h`.
struct BiasActivate<'a> {
    activation: Activation,
    z: &'a mut [f32],
    bias: &'a [f32],
    slopes: Option<&'a [f32]>,
    h: &'a mut [MaybeUninit<f32>],
}

impl Kernel for BiasActivate<'_> {
    #[inline(always)]
    fn run(self) {
        let o = self.bias.len().max(1);
        if self.h.len() != self.z.len() {
            for zr in self.z.chunks_exact_mut(o) {
                zr.iter_mut().zip(self.bias).for_each(|(z, &b)| *z += b);
            }
            return;
        }
        let rows = self.z.chunks_exact_mut(o).zip(self.h.chunks_exact_mut(o));
        match (self.activation, self.slopes) {
            (Activation::Prelu, Some(a)) => {
                for (zr, hr) in rows {
                    for (((z, h), &b), &a) in zr.iter_mut().zip(hr).zip(self.bias).zip(a) {
                        let v = *z + b;
                        *z = v;
                        h.write(if v > 0.0 { v } else { a * v });
                    }
                }
            }
            (Activation::Tanh, _) => {
                for (zr, hr) in rows {
                    for ((z, h), &b) in zr.iter_mut().zip(hr).zip(self.bias) {
                        *z += b;
                        h.write(z.tanh());
                    }
                }
            }
            _ => {
                for (zr, hr) in rows {
                    for ((z, h), &b) in zr.iter_mut().zip(hr).zip(self.bias) {
                        *z += b;
                        h.write(z.max(0.0));
                    }
                }
            }
        }
    }
}

/// From this many rows, each layer's work is cut in two that can run on two threads;
/// below, handing work over costs more than it saves.
const SPLIT_ROWS: usize = 256;

/// `a` and `b`, side by side where there is a second thread ([`pair`]); the first
/// error is returned.
fn both<A, B: Send>(
    a: impl FnOnce() -> candle_core::Result<A>,
    b: impl FnOnce() -> candle_core::Result<B> + Send,
) -> candle_core::Result<(A, B)> {
    let (ra, rb) = pair(a, b);
    Ok((ra?, rb?))
}

/// Rows per shard for big batches. Shards run on rayon's threads; the split depends on
/// the batch size only, never on the thread count, so results do not either. Batches
/// under two shards run as one (from [`SPLIT_ROWS`] rows in row halves, on the caller
/// and [`pair`]'s helper) and give the layer-by-layer path's bits.
const SHARD_ROWS: usize = 1024;

fn shards(n: usize) -> Vec<std::ops::Range<usize>> {
    if n < 2 * SHARD_ROWS {
        return std::iter::once(0..n).collect();
    }
    (0..n)
        .step_by(SHARD_ROWS)
        .map(|s| s..(s + SHARD_ROWS).min(n))
        .collect()
}

/// `f` of every shard `0..count`, in order. On two threads the first half runs on the
/// caller and the second on [`pair`]'s helper, which stays awake between the forward and
/// the backward pass (rayon's workers fall asleep during the loss in between and take
/// long to wake); on more, rayon shares the shards out. The results are the same.
fn each_shard<T: Send>(
    count: usize,
    f: impl Fn(usize) -> candle_core::Result<T> + Sync,
) -> candle_core::Result<Vec<T>> {
    let threads = crate::kernels::threads();
    if threads == 1 {
        return (0..count).map(f).collect();
    }
    if threads == 2 && rayon::current_thread_index().is_none() {
        let half = count.div_ceil(2);
        let (mut first, second) = both(
            || (0..half).map(&f).collect::<candle_core::Result<Vec<T>>>(),
            || {
                (half..count)
                    .map(&f)
                    .collect::<candle_core::Result<Vec<T>>>()
            },
        )?;
        first.extend(second);
        return Ok(first);
    }
    (0..count).into_par_iter().map(&f).collect()
}

fn forward_sharded(
    plan: &Plan,
    (x, n, p): (&[f32], usize, &[f32]),
) -> candle_core::Result<(Vec<f32>, Vec<Saved>)> {
    let parts = shards(n);
    if parts.len() == 1 {
        let (y, saved) = forward(plan, (x, n, p), crate::kernels::threads() > 1)?;
        return Ok((y, vec![saved]));
    }
    let i0 = plan.widths[0];
    let done = each_shard(parts.len(), |k| {
        let r = &parts[k];
        forward(plan, (&x[r.start * i0..r.end * i0], r.len(), p), false)
    })?;
    let mut y = Vec::with_capacity(n * plan.widths[plan.layers()]);
    let mut saved = Vec::with_capacity(done.len());
    for (ys, s) in done {
        y.extend_from_slice(&ys);
        saved.push(s);
    }
    Ok((y, saved))
}

fn backward_sharded(
    plan: &Plan,
    (x, n, p): (&[f32], usize, &[f32]),
    saved: &[Saved],
    gy: &[f32],
    want: (bool, bool),
) -> candle_core::Result<Vec<f32>> {
    let parts = shards(n);
    if parts.len() != saved.len() {
        candle_core::bail!("suffice-mlp: {} saved shards for {} rows", saved.len(), n);
    }
    if parts.len() == 1 {
        let split = crate::kernels::threads() > 1;
        return backward(plan, (x, n, p), &saved[0], gy, want, split);
    }
    let (i0, out) = (plan.widths[0], plan.widths[plan.layers()]);
    let done = each_shard(parts.len(), |k| {
        let r = &parts[k];
        let xs = &x[r.start * i0..r.end * i0];
        let gs = &gy[r.start * out..r.end * out];
        backward(plan, (xs, r.len(), p), &saved[k], gs, want, false)
    })?;
    // Parameter gradients: the shards' sums, added in shard order; input gradients: the
    // shards' rows, in order.
    let np = if want.0 { plan.len } else { 0 };
    let mut all = vec![0.0f32; np];
    for d in &done {
        all.iter_mut().zip(&d[..np]).for_each(|(a, &b)| *a += b);
    }
    for d in &done {
        all.extend_from_slice(&d[np..]);
    }
    Ok(all)
}

/// Shapes of `x` (`(n, widths[0])`) and `p` (`(plan.len,)`), checked.
fn check(plan: &Plan, xl: &Layout, pl: &Layout, op: &str) -> candle_core::Result<usize> {
    match (xl.dims(), pl.dims()) {
        (&[n, i], &[len]) if i == plan.widths[0] && len == plan.len => Ok(n),
        (x, p) => candle_core::bail!(
            "{op}: input {x:?} and parameters {p:?} for widths {:?}",
            plan.widths
        ),
    }
}

/// The forward operation; keeps its activations for [`Backward`].
pub(crate) struct Forward {
    plan: Plan,
    saved: Mutex<Option<Arc<Vec<Saved>>>>,
}

impl Forward {
    pub fn new(plan: Plan) -> Self {
        Forward {
            plan,
            saved: Mutex::new(None),
        }
    }
}

impl CustomOp2 for Forward {
    fn name(&self) -> &'static str {
        "suffice-mlp"
    }
    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let n = check(&self.plan, xl, pl, op)?;
        let (x, p) = (values(xs, xl, op)?, values(ps, pl, op)?);
        let (y, saved) = forward_sharded(&self.plan, (x, n, p))?;
        if let Ok(mut slot) = self.saved.lock() {
            *slot = Some(Arc::new(saved));
        }
        let out = self.plan.widths[self.plan.layers()];
        Ok((CpuStorage::F32(y), Shape::from((n, out))))
    }
    fn bwd(
        &self,
        x: &Tensor,
        p: &Tensor,
        _y: &Tensor,
        g: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let saved = match self.saved.lock() {
            Ok(slot) => slot.clone(),
            Err(_) => None,
        };
        let Some(saved) = saved else {
            candle_core::bail!("suffice-mlp: backward without a saved forward pass")
        };
        let (want_p, want_x) = (p.track_op(), x.track_op());
        let back = Backward {
            plan: self.plan.clone(),
            saved,
            want: (want_p, want_x),
        };
        let out = g.contiguous()?.apply_op3_no_bwd(x, p, &back)?;
        let np = if want_p { self.plan.len } else { 0 };
        let gp = want_p.then(|| out.narrow(0, 0, np)).transpose()?;
        let gx = if want_x {
            let (n, i) = x.dims2()?;
            Some(out.narrow(0, np, n * i)?.reshape((n, i))?)
        } else {
            None
        };
        Ok((gx, gp))
    }
}

/// The backward pass as an operation on `(∂L/∂y, x, p)`, so that it reads the storages.
struct Backward {
    plan: Plan,
    saved: Arc<Vec<Saved>>,
    /// Gradients wanted: (parameters, input).
    want: (bool, bool),
}

impl CustomOp3 for Backward {
    fn name(&self) -> &'static str {
        "suffice-mlp-grad"
    }
    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        xs: &CpuStorage,
        xl: &Layout,
        ps: &CpuStorage,
        pl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let n = check(&self.plan, xl, pl, op)?;
        let (g, x, p) = (
            values(gs, gl, op)?,
            values(xs, xl, op)?,
            values(ps, pl, op)?,
        );
        if g.len() != n * self.plan.widths[self.plan.layers()] {
            candle_core::bail!("{op}: {} output gradients for {n} rows", g.len());
        }
        let out = backward_sharded(&self.plan, (x, n, p), &self.saved, g, self.want)?;
        let len = out.len();
        Ok((CpuStorage::F32(out), Shape::from(len)))
    }
}
