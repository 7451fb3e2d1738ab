//! Devices: names in specs and on the command line, the device-generic path (what a GPU
//! runs) against the fused CPU one, and every piece of resumed state on the model's device.

#![allow(clippy::unwrap_used)]

use crate::common;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use suffice::device::DeviceSpec;
use suffice::prelude::*;
use suffice::spec::{Experiment, Registry};

fn problem() -> ConstrainedProblem {
    common::eq5_problem()
}

fn setup(seed: u64) -> (VarMap, ModelLearning<Mlp>, PrimalDual) {
    let varmap = VarMap::new();
    let cfg = MlpConfig {
        input: 3,
        hidden: vec![16, 16],
        output: 3,
        activation: Activation::Prelu,
    };
    let net = Mlp::seeded(&cfg, &varmap, "net", seed, &Device::Cpu).unwrap();
    let data = suffice::data::synthetic::multiscale(300, 4).unwrap();
    let learning =
        ModelLearning::new(problem(), net, varmap.all_vars(), data, 32, 9, &Device::Cpu).unwrap();
    let solver = PrimalDualConfig {
        primal: PrimalConfig::adam(3e-3),
        lambda0: 0.1,
        ..Default::default()
    }
    .build()
    .unwrap();
    (varmap, learning, solver)
}

/// The variables by name, as host values.
fn weights(varmap: &VarMap) -> Vec<(String, Vec<f32>)> {
    let data = varmap.data().lock().unwrap();
    let mut w: Vec<_> = data
        .iter()
        .map(|(k, v)| {
            let t = v.as_tensor().flatten_all().unwrap();
            (k.clone(), t.to_vec1::<f32>().unwrap())
        })
        .collect();
    w.sort_by(|a, b| a.0.cmp(&b.0));
    w
}

fn train(steps: u64) -> (Vec<(String, Vec<f32>)>, History) {
    let (varmap, mut learning, mut solver) = setup(5);
    let mut hist = History::default();
    Trainer::new(&mut learning, &mut solver)
        .max_steps(steps)
        .observe(&mut hist)
        .run()
        .unwrap();
    (weights(&varmap), hist)
}

#[test]
fn device_names_parse_and_an_unbuilt_backend_names_its_feature() {
    for (text, want) in [
        ("cpu", DeviceSpec::Cpu),
        ("cuda", DeviceSpec::Cuda(0)),
        ("cuda:3", DeviceSpec::Cuda(3)),
        ("metal", DeviceSpec::Metal),
    ] {
        let d: DeviceSpec = text.parse().unwrap();
        assert_eq!(d, want);
        assert_eq!(d.to_string().parse::<DeviceSpec>().unwrap(), d);
    }
    for bad in [
        "",
        "gpu",
        "cuda:",
        "cuda:-1",
        "cuda:x",
        "CPU",
        "cuda:99999999999999999999",
    ] {
        let e = bad.parse::<DeviceSpec>().unwrap_err().to_string();
        assert!(e.contains("\"cpu\", \"cuda:N\" or \"metal\""), "{bad}: {e}");
    }
    assert!(DeviceSpec::Cpu.open().unwrap().is_cpu());
    if !cfg!(feature = "cuda") {
        let e = DeviceSpec::Cuda(0).open().unwrap_err().to_string();
        assert!(e.contains("`cuda` feature"), "{e}");
    }
    if !cfg!(feature = "metal") {
        let e = DeviceSpec::Metal.open().unwrap_err().to_string();
        assert!(e.contains("`metal` feature"), "{e}");
    }
}

fn spec_with(device_line: &str) -> String {
    format!(
        r#"name = "dev"
{device_line}
[data]
kind = "generated"
generator = "multiscale"
samples = 64
[model]
hidden = [8]
[problem.objective]
function = {{ kind = "squared_error" }}
[solver]
primal = {{ kind = "adam", lr = 1e-3 }}
dual = {{ kind = "gradient_ascent", lr = 0.05 }}
batch_size = 16
steps = 2
"#
    )
}

#[test]
fn a_specs_device_is_read_checked_and_overridden() {
    let reg = Registry::default();
    let file = std::path::Path::new("dev.toml");
    let exp = Experiment::parse(&spec_with(""), file, &reg).unwrap();
    assert_eq!(exp.spec().device, DeviceSpec::Cpu);
    assert!(exp.device().unwrap().is_cpu());

    // A name that is no device: a spec error at its line.
    let e = Experiment::parse(&spec_with("device = \"tpu\""), file, &reg)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("dev.toml:2") && e.contains("\"tpu\""), "{e}");

    if !cfg!(feature = "cuda") {
        // A device this build lacks: parsed, then refused where it is opened, located.
        let mut exp = Experiment::parse(&spec_with("device = \"cuda:1\""), file, &reg).unwrap();
        assert_eq!(exp.spec().device, DeviceSpec::Cuda(1));
        let e = exp.device().unwrap_err().to_string();
        assert!(
            e.contains("dev.toml:2") && e.contains("`cuda` feature"),
            "{e}"
        );
        // The command line's choice wins.
        exp.set_device(DeviceSpec::Cpu);
        assert!(exp.device().unwrap().is_cpu());
        exp.set_device(DeviceSpec::Cuda(0));
        assert!(exp.device().unwrap_err().to_string().contains("--device"));
    }
}

#[test]
fn the_device_generic_path_trains_as_the_fused_one_does() {
    let (fused, hist_fused) = train(60);
    let (generic, hist_generic) = suffice::ops::generic_ops(|| train(60));
    let mut largest = 0f32;
    for ((name, a), (_, b)) in fused.iter().zip(&generic) {
        for (x, y) in a.iter().zip(b) {
            largest = largest.max((x - y).abs());
        }
        assert_eq!(a.len(), b.len(), "{name}");
    }
    // The same steps, rounded in another order: close, and not the same bits (which
    // would mean both runs took one path).
    assert!(largest < 1e-4, "weights differ by {largest}");
    assert!(largest > 0.0, "both runs took the same path");
    for (a, b) in hist_fused.records.iter().zip(&hist_generic.records) {
        assert!((a.objective - b.objective).abs() < 1e-4 * (1.0 + a.objective.abs()));
        for (x, y) in a.lambda.iter().zip(&b.lambda) {
            assert!((x - y).abs() < 1e-4, "λ {x} vs {y} at step {}", a.step);
        }
    }
    // The switch is scoped: the fused path is back afterwards.
    assert_eq!(train(60).0, fused);
}

#[test]
fn a_resume_puts_every_state_tensor_on_the_models_device_and_dtype() {
    let dir = std::env::temp_dir().join(format!("suffice-dev-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("mid.st");
    let (varmap, mut learning, mut solver) = setup(5);
    Trainer::new(&mut learning, &mut solver)
        .max_steps(7)
        .checkpoint_every(1000, path.clone(), &varmap)
        .run()
        .unwrap();
    let (varmap2, mut learning2, mut solver2) = setup(6);
    suffice::solver::checkpoint::resume(
        &path,
        &varmap2,
        &mut solver2,
        &mut learning2,
        &Default::default(),
    )
    .unwrap();
    let opt = solver2.optimizer().unwrap();
    assert_eq!(opt.steps(), 7);
    let moments = solver2.state().moments;
    assert_eq!(moments.len(), opt.vars().len());
    let on_model = |t: &Tensor, like: &Tensor| {
        t.device().same_device(like.device())
            && t.dtype() == like.dtype()
            && t.dims() == like.dims()
    };
    for (v, (m, s)) in opt.vars().iter().zip(&moments) {
        assert!(on_model(m, v.as_tensor()) && on_model(s, v.as_tensor()));
        assert_eq!(v.dtype(), DType::F32);
        // Copies, not views of the loaded file: Adam updates them in place.
        assert!(m.id() != v.as_tensor().id());
    }
    assert_eq!(weights(&varmap2), weights(&varmap));
    // One more step from the resumed state equals one more step of the original run.
    for (l, s) in [(&mut learning, &mut solver), (&mut learning2, &mut solver2)] {
        s.step(l).unwrap();
    }
    assert_eq!(weights(&varmap2), weights(&varmap));
    std::fs::remove_dir_all(&dir).unwrap();
}
