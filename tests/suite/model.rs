//! The MLP, its seeded initialisation, the residual wrapper, and Adam, each checked
//! against the plain candle-nn computation.

#![allow(clippy::unwrap_used)]

use crate::common;

use candle_core::{DType, Device, Module, Tensor, Var};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use common::input;
use std::collections::HashMap;
use suffice::prelude::*;
use suffice::solver::PrimalOptimizer;

fn weights(vm: &VarMap) -> HashMap<String, Vec<f32>> {
    let data = vm.data().lock().unwrap();
    data.iter()
        .map(|(k, v)| {
            (
                k.clone(),
                v.as_tensor()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
            )
        })
        .collect()
}

#[test]
fn seeded_initialisation_is_reproducible() {
    let cfg = MlpConfig::paper(8, 3);
    let (a, b, c) = (VarMap::new(), VarMap::new(), VarMap::new());
    Mlp::seeded(&cfg, &a, "net", 1, &Device::Cpu).unwrap();
    Mlp::seeded(&cfg, &b, "net", 1, &Device::Cpu).unwrap();
    Mlp::seeded(&cfg, &c, "net", 2, &Device::Cpu).unwrap();
    assert_eq!(weights(&a), weights(&b));
    assert_ne!(weights(&a), weights(&c));
    let count: usize = a.all_vars().iter().map(|v| v.elem_count()).sum();
    assert_eq!(count, cfg.parameter_count());
    assert_eq!(count, 8 * 128 + 128 + 128 * 128 + 128 + 128 * 3 + 3 + 256);
    // PyTorch's default bound 1/√fan_in.
    let w = &weights(&a)["net.l1.weight"];
    let bound = 1.0 / (128f32).sqrt();
    assert!(w.iter().all(|v| v.abs() <= bound));
    assert!(w.iter().map(|v| v.abs()).fold(0.0, f32::max) > 0.9 * bound);
}

#[test]
fn mlp_matches_candle_nn_linear_and_prelu_in_value_and_gradient() {
    let cfg = MlpConfig {
        input: 4,
        hidden: vec![16],
        output: 2,
        activation: Activation::Prelu,
    };
    let vm = VarMap::new();
    let net = Mlp::seeded(&cfg, &vm, "", 3, &Device::Cpu).unwrap();
    // Make the slopes distinct so a broadcasting mistake would show.
    let slopes = Tensor::arange(0u32, 16, &Device::Cpu)
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap()
        .affine(0.05, -0.2)
        .unwrap();
    let mut vm2 = vm.clone();
    vm2.set_one("a0.alpha", &slopes).unwrap();
    let x = Var::from_tensor(&input(32, 4, 9)).unwrap();
    let ours = net.forward(x.as_tensor()).unwrap();
    // The same network with candle-nn's prelu.
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu);
    let l0 = candle_nn::linear(4, 16, vb.pp("l0")).unwrap();
    let l1 = candle_nn::linear(16, 2, vb.pp("l1")).unwrap();
    let p = candle_nn::PReLU::new(vb.pp("a0").get(16, "alpha").unwrap(), false);
    let theirs = l1
        .forward(&p.forward(&l0.forward(x.as_tensor()).unwrap()).unwrap())
        .unwrap();
    let diff = (&ours - &theirs)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(diff < 1e-6, "{diff}");
    let g1 = ours.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    let g2 = theirs.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    for t in [x.as_tensor().clone()]
        .into_iter()
        .chain(vm.all_vars().iter().map(|v| v.as_tensor().clone()))
    {
        let (a, b) = (g1.get(&t).unwrap(), g2.get(&t).unwrap());
        let d = (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(d < 1e-4, "gradient differs by {d}");
    }
}

#[test]
fn adam_matches_candle_adamw_without_weight_decay_bit_for_bit() {
    let cfg = MlpConfig {
        input: 3,
        hidden: vec![8, 8],
        output: 2,
        activation: Activation::Tanh,
    };
    let (va, vb) = (VarMap::new(), VarMap::new());
    let na = Mlp::seeded(&cfg, &va, "", 5, &Device::Cpu).unwrap();
    let nb = Mlp::seeded(&cfg, &vb, "", 5, &Device::Cpu).unwrap();
    let sorted = |vm: &VarMap| {
        let d = vm.data().lock().unwrap();
        let mut v: Vec<(String, Var)> = d.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v.into_iter().map(|(_, v)| v).collect::<Vec<_>>()
    };
    let mut ours = PrimalOptimizer::new(PrimalConfig::adam(0.01), sorted(&va)).unwrap();
    let params = candle_nn::ParamsAdamW {
        lr: 0.01,
        weight_decay: 0.0,
        ..Default::default()
    };
    let mut theirs = candle_nn::AdamW::new(sorted(&vb), params).unwrap();
    for step in 0..20 {
        let x = input(16, 3, step);
        ours.step(
            &na.forward(&x)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap(),
        )
        .unwrap();
        theirs
            .backward_step(&nb.forward(&x).unwrap().sqr().unwrap().sum_all().unwrap())
            .unwrap();
    }
    let (wa, wb) = (weights(&va), weights(&vb));
    for (k, a) in &wa {
        for (x, y) in a.iter().zip(&wb[k]) {
            // The in-place passes compute candle's expressions in candle's order.
            assert_eq!(x.to_bits(), y.to_bits(), "{k}: {x} vs {y}");
        }
    }
    assert_eq!(ours.steps(), 20);
}

#[test]
fn residual_adds_the_base() {
    let cfg = MlpConfig {
        input: 2,
        hidden: vec![4],
        output: 2,
        activation: Activation::Relu,
    };
    let vm = VarMap::new();
    let net = Mlp::seeded(&cfg, &vm, "r", 1, &Device::Cpu).unwrap();
    let base = |x: &Tensor| x.affine(2.0, 1.0);
    let model = Residual::new(base, net.clone());
    let x = input(5, 2, 4);
    let got = model.forward(&x).unwrap();
    let want = (x.affine(2.0, 1.0).unwrap() + net.forward(&x).unwrap()).unwrap();
    assert_eq!(
        got.to_vec2::<f32>().unwrap(),
        want.to_vec2::<f32>().unwrap()
    );
}

#[test]
fn zero_widths_are_refused() {
    let cfg = MlpConfig {
        input: 2,
        hidden: vec![4, 0],
        output: 1,
        activation: Activation::Relu,
    };
    match Mlp::seeded(&cfg, &VarMap::new(), "", 1, &Device::Cpu) {
        Err(Error::InvalidParameter { name, .. }) => assert_eq!(name, "model.hidden[1]"),
        other => panic!("{:?}", other.err()),
    }
}

/// candle's value and input gradient `(∂φ/∂x)ᵀ v` of `net` at the rows of `x`, flattened.
fn autograd_reference(net: &Mlp, x: &Tensor, v: &Tensor) -> (Vec<f32>, Vec<f32>) {
    let y = net
        .forward(x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let g = suffice::control::input_gradient(|t: &Tensor| Ok(net.forward(t)?.mul(v)?), x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    (y, g)
}

/// Host values against the reference, within 1e-5 relative.
fn assert_close(host: &[f32], reference: &[f32], what: &str) {
    assert_eq!(host.len(), reference.len(), "{what}");
    for (a, b) in host.iter().zip(reference) {
        assert!(
            (a - b).abs() <= 1e-5 * (1.0 + b.abs()),
            "{what}: {a} vs {b}"
        );
    }
}

#[test]
fn host_mlp_matches_candle_autograd_in_value_and_input_gradient() {
    for activation in [Activation::Prelu, Activation::Relu, Activation::Tanh] {
        let cfg = MlpConfig {
            input: 8,
            hidden: vec![128, 128],
            output: 3,
            activation,
        };
        let vm = VarMap::new();
        let net = Mlp::seeded(&cfg, &vm, "net", 11, &Device::Cpu).unwrap();
        let mut host = suffice::model::HostMlp::from_mlp(&net).unwrap();
        let mut r = Rng::seed_from(2);
        for _ in 0..5 {
            let x: Vec<f32> = (0..8).map(|_| r.uniform(-3.0, 3.0) as f32).collect();
            let v: Vec<f32> = (0..3).map(|_| r.uniform(-1.0, 1.0) as f32).collect();
            let y = host.forward(&x).unwrap();
            let g = host.vjp(&v).unwrap();
            let xt = Tensor::from_vec(x, (1, 8), &Device::Cpu).unwrap();
            let vt = Tensor::from_vec(v, (1, 3), &Device::Cpu).unwrap();
            let (y_ref, g_ref) = autograd_reference(&net, &xt, &vt);
            let what = format!("{activation:?}");
            assert_close(&y, &y_ref, &what);
            assert_close(&g, &g_ref, &what);
        }
    }
}

#[test]
fn batched_host_mlp_matches_candle_autograd_in_value_and_input_gradient() {
    for activation in [Activation::Prelu, Activation::Relu, Activation::Tanh] {
        let cfg = MlpConfig {
            input: 8,
            hidden: vec![128, 37],
            output: 3,
            activation,
        };
        let vm = VarMap::new();
        let net = Mlp::seeded(&cfg, &vm, "net", 12, &Device::Cpu).unwrap();
        let mut host = suffice::model::HostMlp::from_mlp(&net).unwrap();
        // Batch sizes that do and do not fill the product's tiles, and one row.
        for rows in [64, 5, 1] {
            let x = input(rows, 8, rows as u64);
            let v = input(rows, 3, 100 + rows as u64);
            let y = host
                .forward_rows(&x.flatten_all().unwrap().to_vec1().unwrap())
                .unwrap();
            let g = host
                .vjp_rows(&v.flatten_all().unwrap().to_vec1().unwrap())
                .unwrap();
            let (y_ref, g_ref) = autograd_reference(&net, &x, &v);
            assert_eq!((y.len(), g.len()), (rows * 3, rows * 8));
            let what = format!("{activation:?}, {rows} rows");
            assert_close(&y, &y_ref, &what);
            assert_close(&g, &g_ref, &what);
        }
    }
    // Shapes that do not fit are errors, not panics.
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(8, 3), &vm, "", 1, &Device::Cpu).unwrap();
    let mut host = suffice::model::HostMlp::from_mlp(&net).unwrap();
    assert!(host.forward_rows(&[0.0; 7]).is_err());
    assert!(host.vjp_rows(&[0.0; 3]).is_err());
    host.forward_rows(&[0.0; 16]).unwrap();
    assert!(host.vjp_rows(&[0.0; 3]).is_err());
    assert_eq!(host.vjp_rows(&[0.0; 6]).unwrap().len(), 16);
}

/// The single-sample pass as plain scalar loops, in the order the vectorised one keeps.
fn plain_loops(net: &Mlp, x: &[f32], v: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let layers: Vec<(Vec<Vec<f32>>, Vec<f32>)> = net
        .layers()
        .iter()
        .map(|l| {
            let w = l.weight().to_vec2::<f32>().unwrap();
            let b = l.bias().unwrap().to_vec1::<f32>().unwrap();
            (w, b)
        })
        .collect();
    let slopes: Vec<Vec<f32>> = net
        .slopes()
        .iter()
        .map(|s| s.to_vec1::<f32>().unwrap())
        .collect();
    let last = layers.len() - 1;
    let (mut zs, mut input) = (Vec::new(), x.to_vec());
    for (k, (w, b)) in layers.iter().enumerate() {
        let z: Vec<f32> = w
            .iter()
            .zip(b)
            .map(|(row, b)| b + row.iter().zip(&input).map(|(w, x)| w * x).sum::<f32>())
            .collect();
        input = match (k < last, net.activation()) {
            (false, _) => z.clone(),
            (true, Activation::Prelu) => z
                .iter()
                .zip(&slopes[k])
                .map(|(&z, &a)| if z > 0.0 { z } else { a * z })
                .collect(),
            (true, Activation::Relu) => z.iter().map(|z| z.max(0.0)).collect(),
            (true, Activation::Tanh) => z.iter().map(|z| z.tanh()).collect(),
        };
        zs.push(z);
    }
    let mut g = v.to_vec();
    for k in (0..layers.len()).rev() {
        if k < last {
            for (j, gj) in g.iter_mut().enumerate() {
                let z = zs[k][j];
                *gj *= match net.activation() {
                    Activation::Prelu if z > 0.0 => 1.0,
                    Activation::Prelu => slopes[k][j],
                    Activation::Relu => f32::from(z > 0.0),
                    Activation::Tanh => 1.0 - z.tanh().powi(2),
                };
            }
        }
        let w = &layers[k].0;
        let mut back = vec![0.0f32; w[0].len()];
        for (row, gi) in w.iter().zip(&g) {
            for (b, w) in back.iter_mut().zip(row) {
                *b += w * gi;
            }
        }
        g = back;
    }
    (input, g)
}

#[test]
fn the_vectorised_single_sample_pass_gives_the_bits_of_plain_loops() {
    for activation in [Activation::Prelu, Activation::Relu, Activation::Tanh] {
        // Widths that do and do not fill a vector register.
        let cfg = MlpConfig {
            input: 5,
            hidden: vec![64, 37],
            output: 3,
            activation,
        };
        let vm = VarMap::new();
        let net = Mlp::seeded(&cfg, &vm, "net", 13, &Device::Cpu).unwrap();
        let mut host = suffice::model::HostMlp::from_mlp(&net).unwrap();
        let mut r = Rng::seed_from(4);
        let mut tapes = Vec::new();
        let mut expected = Vec::new();
        for _ in 0..4 {
            let x: Vec<f32> = (0..5).map(|_| r.uniform(-3.0, 3.0) as f32).collect();
            let v: Vec<f32> = (0..3).map(|_| r.uniform(-1.0, 1.0) as f32).collect();
            let (y_ref, g_ref) = plain_loops(&net, &x, &v);
            let y = host.forward(&x).unwrap();
            let bits = |a: &[f32]| a.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&y), bits(&y_ref), "{activation:?} value");
            assert_eq!(
                bits(&host.vjp(&v).unwrap()),
                bits(&g_ref),
                "{activation:?} gradient"
            );
            // Kept on a tape, the pass gives the same product later, after other passes.
            let mut tape = host.tape();
            host.swap_tape(&mut tape).unwrap();
            tapes.push((tape, v));
            expected.push(g_ref);
        }
        for ((mut tape, v), g_ref) in tapes.into_iter().zip(expected) {
            host.swap_tape(&mut tape).unwrap();
            assert_eq!(host.vjp(&v).unwrap(), g_ref);
        }
        let other = Mlp::seeded(
            &MlpConfig::paper(8, 3),
            &VarMap::new(),
            "o",
            1,
            &Device::Cpu,
        )
        .unwrap();
        let mut foreign = suffice::model::HostMlp::from_mlp(&other).unwrap().tape();
        assert!(host.swap_tape(&mut foreign).is_err());
    }
}
