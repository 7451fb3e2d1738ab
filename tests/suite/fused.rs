//! The fused CPU paths (linear layer, PReLU, the whole MLP as one operation, row
//! shards) against the plain candle computation, in value and gradient.

#![allow(clippy::unwrap_used)]

use crate::common;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use common::input;
use std::collections::HashMap;
use suffice::prelude::*;

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    let d = (a - b).unwrap().abs().unwrap().flatten_all().unwrap();
    d.max(0).unwrap().to_scalar::<f32>().unwrap()
}

/// The gradients of `Σ y ⊙ w`: a weighting that is not all ones, so that every gradient
/// entry is distinct.
fn grads(y: &Tensor, w: &Tensor) -> GradStore {
    y.mul(w).unwrap().sum_all().unwrap().backward().unwrap()
}

/// Asserts that `a` and `b` hold gradients of the same shape within `tol` for each of `ts`.
fn assert_same_grads<'a>(
    a: &GradStore,
    b: &GradStore,
    ts: impl IntoIterator<Item = &'a Tensor>,
    tol: f32,
) {
    for t in ts {
        let (p, q) = (a.get(t).unwrap(), b.get(t).unwrap());
        assert_eq!(p.dims(), q.dims());
        assert!(
            max_diff(p, q) <= tol,
            "gradients differ by {}",
            max_diff(p, q)
        );
    }
}

/// candle's elementwise PReLU: `relu(x) + a (x − relu(x))`.
fn elementwise_prelu(x: &Tensor, a: &Tensor) -> Tensor {
    let r = x.relu().unwrap();
    (r.clone() + (x - r).unwrap().broadcast_mul(a).unwrap()).unwrap()
}

#[test]
fn fused_prelu_matches_the_elementwise_form_in_value_and_gradient() {
    // A width that is a multiple of the vector width and one that is not.
    for (n, h) in [(64, 16), (9, 13)] {
        let x = Var::from_tensor(&input(n, h, 6 + h as u64)).unwrap();
        let a = Var::from_tensor(&input(1, h, 7).squeeze(0).unwrap().affine(0.1, 0.2).unwrap())
            .unwrap();
        let fused = suffice::ops::prelu(x.as_tensor(), a.as_tensor()).unwrap();
        let plain = elementwise_prelu(x.as_tensor(), a.as_tensor());
        assert_eq!(max_diff(&fused, &plain), 0.0);
        let w = input(n, h, 8);
        let ts = [x.as_tensor(), a.as_tensor()];
        assert_same_grads(&grads(&fused, &w), &grads(&plain, &w), ts, 1e-5);
    }
}

#[test]
fn fused_linear_matches_candle_nn_linear_in_value_and_gradient() {
    // Odd sizes too, so the vector tails and the product's edge tiles are exercised.
    for (n, i, o) in [(64, 8, 128), (37, 13, 5), (1, 1, 1), (300, 128, 3)] {
        let x = Var::from_tensor(&input(n, i, 11)).unwrap();
        let w = Var::from_tensor(&input(o, i, 12)).unwrap();
        let b = Var::from_tensor(&input(1, o, 13).squeeze(0).unwrap()).unwrap();
        let fused =
            suffice::ops::linear_forward(x.as_tensor(), w.as_tensor(), b.as_tensor()).unwrap();
        let plain = candle_nn::Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone()))
            .forward(x.as_tensor())
            .unwrap();
        assert_eq!(fused.dims(), [n, o]);
        assert!(max_diff(&fused, &plain) < 1e-5, "({n}, {i}, {o})");
        let r = input(n, o, 14);
        let ts = [x.as_tensor(), w.as_tensor(), b.as_tensor()];
        assert_same_grads(&grads(&fused, &r), &grads(&plain, &r), ts, 1e-4);
    }
}

#[test]
fn cached_thread_matmul_matches_candles_in_value_and_gradient() {
    for (m, k, n) in [(5, 10, 1), (37, 13, 5), (1, 1, 1), (256, 128, 128)] {
        let a = Var::from_tensor(&input(m, k, 31)).unwrap();
        let b = Var::from_tensor(&input(k, n, 32)).unwrap();
        let ours = suffice::ops::matmul(a.as_tensor(), b.as_tensor()).unwrap();
        let theirs = a.as_tensor().matmul(b.as_tensor()).unwrap();
        assert_eq!(ours.dims(), [m, n]);
        assert!(max_diff(&ours, &theirs) < 1e-4, "({m}, {k}, {n})");
        let r = input(m, n, 33);
        let ts = [a.as_tensor(), b.as_tensor()];
        assert_same_grads(&grads(&ours, &r), &grads(&theirs, &r), ts, 1e-4);
    }
    // A transposed (strided) argument, a constant one (no gradient), f64, a mismatch.
    let a = Var::from_tensor(&input(6, 4, 34)).unwrap();
    let c = input(6, 3, 35);
    let ours = suffice::ops::matmul(&a.as_tensor().t().unwrap(), &c).unwrap();
    let theirs = a.as_tensor().t().unwrap().matmul(&c).unwrap();
    assert!(max_diff(&ours, &theirs) < 1e-5);
    let g = ours.sum_all().unwrap().backward().unwrap();
    assert!(g.get(&c).is_none() && g.get(a.as_tensor()).is_some());
    let a64 = a.as_tensor().to_dtype(DType::F64).unwrap();
    let c64 = c.to_dtype(DType::F64).unwrap();
    let y64 = suffice::ops::matmul(&a64.t().unwrap(), &c64).unwrap();
    assert!(max_diff(&y64.to_dtype(DType::F32).unwrap(), &theirs) < 1e-5);
    assert!(suffice::ops::matmul(&c, &c).is_err());
}

#[test]
fn fused_linear_skips_gradients_of_frozen_weights_and_falls_back_off_f32() {
    let x = Var::from_tensor(&input(16, 8, 21)).unwrap();
    let (w, b) = (input(4, 8, 22), input(1, 4, 23).squeeze(0).unwrap());
    let y = suffice::ops::linear_forward(x.as_tensor(), &w, &b).unwrap();
    let g = y.sum_all().unwrap().backward().unwrap();
    assert!(g.get(&w).is_none() && g.get(&b).is_none());
    // ∂(Σ y)/∂x_ri = Σ_o w_oi, the same for every row.
    let expect = w.sum_keepdim(0).unwrap().broadcast_as((16, 8)).unwrap();
    assert!(max_diff(g.get(x.as_tensor()).unwrap(), &expect) < 1e-5);
    // f64 goes through candle's own ops and gives the same values.
    let y64 = suffice::ops::linear_forward(
        &x.as_tensor().to_dtype(DType::F64).unwrap(),
        &w.to_dtype(DType::F64).unwrap(),
        &b.to_dtype(DType::F64).unwrap(),
    )
    .unwrap();
    assert!(max_diff(&y64.to_dtype(DType::F32).unwrap(), &y) < 1e-5);
}

#[test]
fn whole_network_operation_matches_the_layer_by_layer_path() {
    for activation in [Activation::Prelu, Activation::Relu, Activation::Tanh] {
        let cfg = MlpConfig {
            input: 7,
            hidden: vec![33, 16],
            output: 3,
            activation,
        };
        let vm = VarMap::new();
        let net = Mlp::seeded(&cfg, &vm, "net", 4, &Device::Cpu).unwrap();
        for rows in [50, 1] {
            let x = Var::from_tensor(&input(rows, 7, 40 + rows as u64)).unwrap();
            let whole = net.forward(x.as_tensor()).unwrap();
            let layered = net.forward_by_layer(x.as_tensor()).unwrap();
            // The same kernels in the same order: the same values.
            assert_eq!(max_diff(&whole, &layered), 0.0, "{activation:?}");
            let r = input(rows, 3, 41);
            let vars = vm.all_vars();
            let ts = vars.iter().map(|v| v.as_tensor()).chain([x.as_tensor()]);
            assert_same_grads(&grads(&whole, &r), &grads(&layered, &r), ts, 0.0);
        }
    }
    // Frozen weights (no variables behind them): only the input gets a gradient.
    let net = frozen(&MlpConfig::paper(8, 3));
    let x = Var::from_tensor(&input(10, 8, 50)).unwrap();
    let ones = Tensor::ones((10, 3), DType::F32, &Device::Cpu).unwrap();
    let g = grads(&net.forward(x.as_tensor()).unwrap(), &ones);
    let g2 = grads(&net.forward_by_layer(x.as_tensor()).unwrap(), &ones);
    assert!(g.get(net.layers()[0].weight()).is_none());
    assert_same_grads(&g, &g2, [x.as_tensor()], 0.0);
}

#[test]
fn products_cut_in_row_halves_give_the_bits_of_one_product() {
    // From 256 rows the big layers' products run as two row halves (on two threads
    // where there are); the layer-by-layer path never cuts them. Same bits, at widths
    // up to 512, for odd row counts too, and below the shard size.
    for hidden in [128, 256, 512] {
        let cfg = MlpConfig {
            hidden: vec![hidden, hidden],
            ..MlpConfig::paper(8, 3)
        };
        let vm = VarMap::new();
        let net = Mlp::seeded(&cfg, &vm, "net", 5, &Device::Cpu).unwrap();
        for rows in [256, 301, 2047] {
            let x = Var::from_tensor(&input(rows, 8, 70 + rows as u64)).unwrap();
            let whole = net.forward(x.as_tensor()).unwrap();
            let layered = net.forward_by_layer(x.as_tensor()).unwrap();
            assert_eq!(
                max_diff(&whole, &layered),
                0.0,
                "width {hidden}, {rows} rows"
            );
            let r = input(rows, 3, 71);
            let vars = vm.all_vars();
            let ts = vars.iter().map(|v| v.as_tensor()).chain([x.as_tensor()]);
            assert_same_grads(&grads(&whole, &r), &grads(&layered, &r), ts, 0.0);
        }
    }
}

fn frozen(cfg: &MlpConfig) -> Mlp {
    let vm = VarMap::new();
    Mlp::seeded(cfg, &vm, "", 9, &Device::Cpu).unwrap();
    let t: HashMap<String, Tensor> = vm
        .data()
        .lock()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    Mlp::new(cfg, VarBuilder::from_tensors(t, DType::F32, &Device::Cpu)).unwrap()
}

#[test]
fn big_batches_run_in_row_shards_with_the_same_values_and_gradients() {
    // 2500 rows: three shards (1024, 1024, 452) on rayon's threads.
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(8, 3), &vm, "", 6, &Device::Cpu).unwrap();
    let x = Var::from_tensor(&input(2500, 8, 60)).unwrap();
    let r = input(2500, 3, 61);
    let run = |layered: bool| {
        let y = if layered {
            net.forward_by_layer(x.as_tensor()).unwrap()
        } else {
            net.forward(x.as_tensor()).unwrap()
        };
        let g = grads(&y, &r);
        (y, g)
    };
    let ((y1, g1), (y2, g2), (y3, g3)) = (run(false), run(true), run(false));
    assert_eq!(max_diff(&y1, &y3), 0.0);
    // Rows are independent: the forward pass is exact.
    assert_eq!(max_diff(&y1, &y2), 0.0);
    let vars = vm.all_vars();
    let tensors = vars.iter().map(|v| v.as_tensor()).chain([x.as_tensor()]);
    for t in tensors {
        let (a, b, c) = (g1.get(t).unwrap(), g2.get(t).unwrap(), g3.get(t).unwrap());
        // Parameter gradients are sums over the shards, added in shard order: the same
        // up to rounding, and the same bits from run to run.
        let scale = b.abs().unwrap().flatten_all().unwrap().max(0).unwrap();
        let scale = scale.to_scalar::<f32>().unwrap().max(1.0);
        assert!(
            max_diff(a, b) <= 1e-5 * scale,
            "{} vs {scale}",
            max_diff(a, b)
        );
        assert_eq!(max_diff(a, c), 0.0);
    }
}

#[test]
fn fused_network_handles_no_hidden_layer_and_an_empty_batch() {
    let cfg = MlpConfig {
        input: 4,
        hidden: vec![],
        output: 2,
        activation: Activation::Prelu,
    };
    let vm = VarMap::new();
    let net = Mlp::seeded(&cfg, &vm, "", 3, &Device::Cpu).unwrap();
    let x = Var::from_tensor(&input(6, 4, 70)).unwrap();
    let (a, b) = (
        net.forward(x.as_tensor()).unwrap(),
        net.forward_by_layer(x.as_tensor()).unwrap(),
    );
    assert_eq!(max_diff(&a, &b), 0.0);
    let g = a.sum_all().unwrap().backward().unwrap();
    assert_eq!(g.get(x.as_tensor()).unwrap().dims(), [6, 4]);
    let net = Mlp::seeded(&MlpConfig::paper(8, 3), &VarMap::new(), "", 3, &Device::Cpu).unwrap();
    let empty = Tensor::zeros((0, 8), DType::F32, &Device::Cpu).unwrap();
    assert_eq!(net.forward(&empty).unwrap().dims(), [0, 3]);
}

/// `(value bits, ∂/∂prediction bits, ∂/∂target bits)` of `Σ w ⊙ (ErrorNorm + 3 SquaredError
/// + NormalizedError)` on one prediction, with the target a variable too.
/// (A gradient candle does not give, as for an empty batch's target, is `None`.)
type Bits = (Vec<u32>, Option<Vec<u32>>, Option<Vec<u32>>);

fn row_function_bits(p: &Var, t: &Var, w: &Tensor) -> Bits {
    let bits = |t: &Tensor| -> Vec<u32> {
        let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
        v.iter().map(|x| x.to_bits()).collect()
    };
    let state = Tensor::zeros((p.dim(0).unwrap(), 1), DType::F32, &Device::Cpu).unwrap();
    let batch = Batch::from_tensors(state.clone(), state, t.as_tensor().clone()).unwrap();
    let fns: [&dyn SampleFn; 3] = [&ErrorNorm, &SquaredError, &NormalizedError::new()];
    let ys: Vec<Tensor> = fns
        .iter()
        .map(|f| f.eval(p.as_tensor(), &batch).unwrap())
        .collect();
    let total = ((&ys[0] + (&ys[1] * 3.0).unwrap()).unwrap() + &ys[2]).unwrap();
    let g = grads(&total, w);
    let values = Tensor::cat(&ys, 0).unwrap();
    (
        bits(&values),
        g.get(p.as_tensor()).map(bits),
        g.get(t.as_tensor()).map(bits),
    )
}

#[test]
fn fused_row_norms_give_candles_bits_in_value_and_gradient() {
    // Widths 1 and 3 and 15 take the fused operation, 16 and 40 candle's ops on both
    // sides (a row that wide candle sums in vector lanes); zero and equal rows give
    // `±0` gradients, which candle's backward turns into `+0`.
    for (rows, width) in [(1, 1), (7, 3), (64, 15), (5, 16), (3, 40), (0, 3)] {
        let flat = |seed| -> Vec<f32> {
            input(rows, width, seed)
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let (mut p, mut t) = (flat(11), flat(12));
        // Row 0: prediction −0, target 0; row 1: prediction equal to the target.
        for v in p.iter_mut().take(width) {
            *v = -0.0;
        }
        for v in t.iter_mut().take(width) {
            *v = 0.0;
        }
        if rows > 1 {
            let (a, b) = (width, 2 * width);
            t[a..b].copy_from_slice(&p[a..b]);
        }
        let matrix = |v: Vec<f32>| Tensor::from_vec(v, (rows, width), &Device::Cpu).unwrap();
        let (p, t) = (matrix(p), matrix(t));
        let w = input(rows, 1, 13).flatten_all().unwrap();
        let (pv, tv) = (Var::from_tensor(&p).unwrap(), Var::from_tensor(&t).unwrap());
        let fused = row_function_bits(&pv, &tv, &w);
        let plain = suffice::ops::generic_ops(|| row_function_bits(&pv, &tv, &w));
        assert_eq!(fused, plain, "rows {rows}, width {width}");
        assert!(rows == 0 || (fused.1.is_some() && fused.2.is_some()));
    }
}
