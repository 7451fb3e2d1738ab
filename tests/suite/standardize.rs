//! Standardisation (`[model] standardize = true`): the network works in values of order
//! one, the prediction and every `h` stay in the data's units; the statistics come from
//! the training rows, are kept in the checkpoint, are not trained, and are folded into the
//! host network the controllers plan through.

#![allow(clippy::unwrap_used)]

use crate::common::cli::{stderr, suffice, tmp};
use candle_core::{Device, Module, Tensor};
use candle_nn::VarMap;
use std::path::Path;
use suffice::data::Dataset;
use suffice::model::{Activation, HostMlp, Mlp, MlpConfig, Standardized, Standardizer};

#[test]
fn statistics_are_the_columns_means_and_deviations_and_a_constant_column_is_only_shifted() {
    let s = [[1.0f32, 5.0], [3.0, 5.0], [5.0, 5.0], [7.0, 5.0]];
    let a = [[0.0f32], [0.0], [2.0], [2.0]];
    let f = [[0.01f32], [0.03], [0.01], [0.03]];
    let data = Dataset::from_rows(&s, &a, &f).unwrap();
    let st = Standardizer::fit(&data, None, &Device::Cpu).unwrap();
    assert_eq!(st.input.mean, vec![4.0, 5.0, 1.0]);
    // Population deviations: √5 for 1, 3, 5, 7; 1 for 0, 0, 2, 2; the constant 5 keeps 1.
    assert_eq!(st.input.scale, vec![5f32.sqrt(), 1.0, 1.0]);
    assert!((st.target.mean[0] - 0.02).abs() < 1e-7, "{:?}", st.target);
    assert!((st.target.scale[0] - 0.01).abs() < 1e-7, "{:?}", st.target);
    // A residual's statistics are those of the target less the base.
    let base = |x: &Tensor| x.narrow(1, 2, 1)?.affine(0.01, 0.0);
    let st = Standardizer::fit(&data, Some(&base), &Device::Cpu).unwrap();
    let want = [0.01f32, 0.03, -0.01, 0.01];
    let mean = want.iter().sum::<f32>() / 4.0;
    assert!((st.target.mean[0] - mean).abs() < 1e-7, "{:?}", st.target);
}

#[test]
fn the_folded_host_network_predicts_what_the_standardised_model_does() {
    let dev = Device::Cpu;
    let rows: Vec<[f32; 3]> = (0..50)
        .map(|i| {
            let t = i as f32;
            [
                100.0 + 30.0 * (t * 0.7).sin(),
                -4.0 + 0.1 * t,
                (t * 1.3).cos(),
            ]
        })
        .collect();
    let s: Vec<[f32; 2]> = rows.iter().map(|r| [r[0], r[1]]).collect();
    let a: Vec<[f32; 1]> = rows.iter().map(|r| [r[2]]).collect();
    let f: Vec<[f32; 2]> = rows
        .iter()
        .map(|r| [0.001 * r[0], 0.02 * r[1] * r[2]])
        .collect();
    let data = Dataset::from_rows(&s, &a, &f).unwrap();
    for activation in [Activation::Relu, Activation::Prelu, Activation::Tanh] {
        let varmap = VarMap::new();
        let config = MlpConfig {
            input: 3,
            hidden: vec![8, 8],
            output: 2,
            activation,
        };
        let mlp = Mlp::seeded(&config, &varmap, "net", 7, &dev).unwrap();
        let plain = HostMlp::from_mlp(&mlp).unwrap();
        let st = Standardizer::fit(&data, None, &dev).unwrap();
        st.store(&varmap, &dev).unwrap();
        let model = Standardized::new(mlp, &varmap).unwrap();
        let mut host = suffice::model::host_mlp(&varmap, "net", activation).unwrap();
        assert_eq!(host.weights(), st.fold(&plain).unwrap().weights());
        let x = Tensor::from_vec(
            rows.iter().flatten().copied().collect::<Vec<f32>>(),
            (50, 3),
            &dev,
        )
        .unwrap();
        let y = model.forward(&x).unwrap().to_vec2::<f32>().unwrap();
        for (r, want) in rows.iter().zip(&y) {
            let got = host.forward(r).unwrap();
            for (g, w) in got.iter().zip(want) {
                assert!(
                    (g - w).abs() <= 1e-5 * (1.0 + w.abs()),
                    "{activation:?}: {got:?} vs {want:?}"
                );
            }
        }
    }
}

/// 2000 rows with inputs of order 100 and targets of order 0.01: the case of issue #41,
/// where a default-initialised network starts at errors a hundred times the labels.
fn badly_scaled(dir: &Path, standardize: bool, epochs: usize) -> std::path::PathBuf {
    badly_scaled_at(dir, standardize, epochs, 0.002)
}

fn badly_scaled_at(
    dir: &Path,
    standardize: bool,
    epochs: usize,
    epsilon: f64,
) -> std::path::PathBuf {
    let mut rng = suffice::rng::Rng::seed_from(5);
    let mut csv = String::from("s0,s1,a0,f0,f1\n");
    for _ in 0..2000 {
        let (s0, s1, a) = (
            rng.uniform(-50.0, 50.0),
            rng.uniform(0.0, 200.0),
            rng.uniform(-5.0, 5.0),
        );
        let f0 = 0.01 * (s0 / 10.0).sin() + 0.002 * a;
        let f1 = 0.005 * (s1 / 40.0).cos() * a.tanh();
        csv.push_str(&format!("{s0},{s1},{a},{f0},{f1}\n"));
    }
    std::fs::write(dir.join("scaled.csv"), csv).unwrap();
    let spec = format!(
        "name = \"scaled\"\n\
         [data]\nkind = \"csv\"\npath = \"scaled.csv\"\nstate = [\"s0\", \"s1\"]\n\
         action = [\"a0\"]\ntarget = [\"f0\", \"f1\"]\nheld_out = 0.2\n\
         [model]\nhidden = [32, 32]\nactivation = \"tanh\"\nstandardize = {standardize}\n\
         [problem.objective]\nfunction = {{ kind = \"squared_error\" }}\n\
         [[problem.constraints]]\nname = \"err\"\nfunction = {{ kind = \"error_norm\" }}\n\
         epsilon = {epsilon}\n\
         [solver]\nprimal = {{ kind = \"adam\", lr = 3e-3 }}\n\
         dual = {{ kind = \"gradient_ascent\", lr = 0.1 }}\nbatch_size = 64\n\
         epochs = {epochs}\nseed = 1\n"
    );
    let path = dir.join(format!("scaled_{standardize}_{epochs}_{epsilon}.toml"));
    std::fs::write(&path, spec).unwrap();
    path
}

fn train_json(spec: &Path, out: &Path) -> serde_json::Value {
    let o = suffice()
        .args(["--json", "train"])
        .arg(spec)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", stderr(&o)))
}

/// The held-out value of term `k` in a train `--json` record.
fn held_out(json: &serde_json::Value, k: usize) -> f64 {
    json["held_out"]["terms"][k]["value"]
        .as_f64()
        .unwrap_or_else(|| panic!("{json}"))
}

#[test]
fn a_badly_scaled_target_meets_its_constraint_once_standardised() {
    let dir = tmp("standardize");
    let raw = train_json(&badly_scaled(&dir, false, 30), &dir.join("raw"));
    let std = train_json(&badly_scaled(&dir, true, 30), &dir.join("std"));
    let (raw_err, std_err) = (held_out(&raw, 1), held_out(&std, 1));
    // Measured: 0.0176 without, 7.73e-4 with, against ε = 0.002.
    assert!(raw_err > 0.002 && std_err < 0.002, "{raw_err} {std_err}");
    assert!(held_out(&std, 0) * 10.0 < held_out(&raw, 0), "{raw}\n{std}");
    // `eval` reads the statistics from the checkpoint (it would get others from the
    // held-out rows it scores): the same numbers as the run's own report.
    let o = suffice()
        .args(["--json", "eval"])
        .arg(badly_scaled(&dir, true, 30))
        .arg("--checkpoint")
        .arg(dir.join("std/checkpoint.safetensors"))
        .output()
        .unwrap();
    let eval: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(eval["terms"][1]["value"].as_f64(), Some(std_err), "{eval}");
    // The statistics are not trained: one epoch or thirty, the same stored values (the
    // weights differ).
    let short = train_json(&badly_scaled(&dir, true, 1), &dir.join("short"));
    assert!(held_out(&short, 1) > std_err);
    let load = |run: &str| {
        candle_core::safetensors::load(dir.join(run).join("checkpoint.safetensors"), &Device::Cpu)
            .unwrap()
    };
    let (long, short) = (load("std"), load("short"));
    let mut stats = 0;
    for (name, t) in &long {
        let same = t.to_vec1::<f32>().ok() == short[name].to_vec1::<f32>().ok() && t.rank() == 1;
        if name.starts_with(suffice::model::STATS_PREFIX) {
            assert!(same, "{name} changed in training");
            stats += 1;
        } else if name.starts_with("net.") && t.rank() == 1 {
            assert!(!same, "{name} did not train");
        }
    }
    assert_eq!(stats, 4, "{:?}", long.keys().collect::<Vec<_>>());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_constraint_starting_far_above_its_epsilon_is_diagnosed_as_scale() {
    let dir = tmp("standardize-diagnosis");
    // ε = 0.001: the untrained network's error, 0.18, is over 100 × ε.
    let raw = badly_scaled_at(&dir, false, 30, 0.001);
    let o = suffice().arg("check").arg(&raw).output().unwrap();
    let e = stderr(&o);
    assert!(
        e.contains("starts at") && e.contains("`[model] standardize = true`"),
        "{e}"
    );
    let json = train_json(&raw, &dir.join("raw"));
    let infeasible = &json["report"]["infeasible"][0]["suggestion"];
    let text = infeasible.as_str().unwrap_or_else(|| panic!("{json}"));
    assert!(
        text.contains("It started at") && text.contains("standardize = true"),
        "{text}"
    );
    // Standardised, the same ε is met and nothing is diagnosed.
    let std = train_json(&badly_scaled_at(&dir, true, 30, 0.001), &dir.join("std"));
    assert_eq!(
        json["report"]["infeasible"].as_array().map(Vec::len),
        Some(1)
    );
    assert_eq!(
        std["report"]["infeasible"].as_array().map(Vec::len),
        Some(0),
        "{std}"
    );
    assert!(held_out(&std, 1) < 0.001, "{std}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_model_holding_some_statistics_but_not_all_is_refused_by_name() {
    let dev = Device::Cpu;
    let data =
        Dataset::from_rows(&[[1.0f32], [3.0]], &[[0.0f32], [1.0]], &[[0.1f32], [0.3]]).unwrap();
    let varmap = VarMap::new();
    assert_eq!(Standardizer::stored(&varmap).unwrap(), None);
    Standardizer::fit(&data, None, &dev)
        .unwrap()
        .store(&varmap, &dev)
        .unwrap();
    varmap
        .data()
        .lock()
        .unwrap()
        .remove("standardize.target.scale");
    let e = Standardizer::stored(&varmap).unwrap_err().to_string();
    assert!(e.contains("standardize.target.scale"), "{e}");
    let e = Standardized::new(|x: &Tensor| Ok(x.clone()), &varmap)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("standardize.target.scale"), "{e}");
}
