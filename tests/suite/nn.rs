//! `suffice::nn`'s layers against candle's composed ops: values and every gradient.

#![allow(clippy::unwrap_used)]

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::VarMap;
use suffice::model::seeded_var_builder;
use suffice::nn::{LayerNorm, Linear, layer_norm, linear};
use suffice::ops::generic_ops;

fn close(a: &Tensor, b: &Tensor, tol: f32) {
    let (a, b) = (
        a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
        b.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
    );
    assert_eq!(a.len(), b.len());
    for (i, (x, y)) in a.iter().zip(&b).enumerate() {
        assert!((x - y).abs() <= tol * (1.0 + y.abs()), "[{i}] {x} vs {y}");
    }
}

fn input(rows: usize, cols: usize, seed: u64) -> Var {
    let mut rng = suffice::rng::Rng::seed_from(seed);
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| rng.uniform(-2.0, 2.0) as f32)
        .collect();
    Var::from_tensor(&Tensor::from_vec(v, (rows, cols), &Device::Cpu).unwrap()).unwrap()
}

/// Loss `Σ y ⊙ c` with a fixed `c`, so each output entry has its own upstream gradient.
fn loss(y: &Tensor) -> Tensor {
    let c = input(y.dim(0).unwrap(), y.dim(1).unwrap(), 99);
    (y * c.as_tensor()).unwrap().sum_all().unwrap()
}

#[test]
fn layer_norm_matches_the_composed_ops_in_value_and_gradient() {
    let x = input(37, 11, 1);
    let w = input(1, 11, 2);
    let b = input(1, 11, 3);
    let ln = LayerNorm::new(
        w.as_tensor().flatten_all().unwrap(),
        b.as_tensor().flatten_all().unwrap(),
        1e-5,
    );
    let run = || {
        let y = ln.forward(x.as_tensor()).unwrap();
        let g = loss(&y).backward().unwrap();
        let grads: Vec<Tensor> = [&x, &w, &b]
            .iter()
            .map(|v| g.get(v.as_tensor()).unwrap().clone())
            .collect();
        (y, grads)
    };
    let (fused, fused_grads) = run();
    let (plain, plain_grads) = generic_ops(run);
    close(&fused, &plain, 1e-5);
    for (f, p) in fused_grads.iter().zip(&plain_grads) {
        close(f, &p.reshape(f.shape()).unwrap(), 1e-4);
    }
}

#[test]
fn candle_nn_layer_norm_passes_no_gradient_and_ours_does() {
    // Why `suffice::nn::LayerNorm` exists: candle-nn 0.11's fused layer norm has no
    // backward, so a layer before it never trains. If candle adds one, this test says so.
    let x = input(8, 5, 4);
    let vm = VarMap::new();
    let vb = seeded_var_builder(&vm, 0, DType::F32, &Device::Cpu);
    let theirs = candle_nn::layer_norm(5, 1e-5, vb.pp("theirs")).unwrap();
    let ours = layer_norm(5, 1e-5, vb.pp("ours")).unwrap();
    let g = loss(&theirs.forward(x.as_tensor()).unwrap())
        .backward()
        .unwrap();
    assert!(g.get(x.as_tensor()).is_none());
    let g = loss(&ours.forward(x.as_tensor()).unwrap())
        .backward()
        .unwrap();
    assert!(g.get(x.as_tensor()).is_some());
}

#[test]
fn linear_matches_candle_nn_linear_with_the_same_variables() {
    let vm = VarMap::new();
    let vb = seeded_var_builder(&vm, 5, DType::F32, &Device::Cpu);
    let ours: Linear = linear(6, 4, vb.pp("l")).unwrap();
    // The same names: candle-nn's constructor finds the variables ours made.
    let theirs = candle_nn::linear(6, 4, vb.pp("l")).unwrap();
    assert_eq!(vm.all_vars().len(), 2);
    let x = input(9, 6, 6);
    let (a, b) = (
        ours.forward(x.as_tensor()).unwrap(),
        theirs.forward(x.as_tensor()).unwrap(),
    );
    close(&a, &b, 1e-5);
    let ga = loss(&a).backward().unwrap();
    let gb = loss(&b).backward().unwrap();
    for v in vm.all_vars() {
        close(
            ga.get(v.as_tensor()).unwrap(),
            gb.get(v.as_tensor()).unwrap(),
            1e-5,
        );
    }
    close(
        ga.get(x.as_tensor()).unwrap(),
        gb.get(x.as_tensor()).unwrap(),
        1e-5,
    );
    let no_bias = suffice::nn::linear_no_bias(6, 3, vb.pp("n")).unwrap();
    assert!(no_bias.bias().is_none());
    let y = no_bias.forward(x.as_tensor()).unwrap();
    let want = x
        .as_tensor()
        .matmul(&no_bias.weight().t().unwrap())
        .unwrap();
    close(&y, &want, 1e-5);
}

#[test]
fn seeded_var_builder_is_deterministic_and_order_free() {
    let build = |order: &[&str]| {
        let vm = VarMap::new();
        let vb = seeded_var_builder(&vm, 11, DType::F32, &Device::Cpu);
        for name in order {
            linear(3, 2, vb.pp(*name)).unwrap();
        }
        let data = vm.data().lock().unwrap();
        let mut named: Vec<(String, Vec<f32>)> = data
            .iter()
            .map(|(k, v)| (k.clone(), v.flatten_all().unwrap().to_vec1().unwrap()))
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    };
    let a = build(&["a", "b"]);
    assert_eq!(a, build(&["b", "a"]));
    assert_ne!(a[0].1, a[2].1, "two layers drew the same weights");
    let other = {
        let vm = VarMap::new();
        let vb = seeded_var_builder(&vm, 12, DType::F32, &Device::Cpu);
        linear(3, 2, vb.pp("a")).unwrap();
        vm.data().lock().unwrap()["a.weight"]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    };
    assert_ne!(a[1].1, other);
}
