//! Pointwise constraints: `h ≤ ε` for every sample in a region, one multiplier per sample.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor, Var};
use suffice::prelude::*;

/// `min c²  s.t.  t_j − c ≤ 0` for every sample `j`: the solution is `c* = max_j t_j`, and
/// with the estimate `(1/N) Σ μ_j (t_j − c)` only the largest sample's multiplier is
/// positive, at `μ* = 2 N c*`.
#[test]
fn per_sample_multipliers_reach_the_known_solution() {
    let dev = Device::Cpu;
    let t: Vec<f32> = vec![0.3, 1.7, 0.9, 1.2, 0.1, 1.69, 0.5, 1.0];
    let n = t.len();
    let rows: Vec<[f32; 1]> = t.iter().map(|&v| [v]).collect();
    let data = Dataset::from_rows(&rows, &rows, &rows).unwrap();
    let c = Var::from_tensor(&Tensor::new(&[[0.0f32]], &dev).unwrap()).unwrap();
    let ct = c.as_tensor().clone();
    let model = move |x: &Tensor| ct.broadcast_as((x.dim(0)?, 1));
    let problem = ConstrainedProblem::builder()
        .objective(
            |p: &Tensor, _: &Batch| -> Result<Tensor> { Ok(p.sqr()?.sum(1)?) },
            everywhere(),
        )
        .pointwise(
            "above_every_label",
            |p: &Tensor, b: &Batch| -> Result<Tensor> { Ok(b.target().sub(p)?.sum(1)?) },
            everywhere(),
            0.0,
        )
        .build()
        .unwrap();
    let mut learning =
        ModelLearning::new(problem, model, vec![c.clone()], data, n, 0, &dev).unwrap();
    let mut solver = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.02),
        pointwise_lr: 0.5,
        ..Default::default()
    }
    .build()
    .unwrap();
    let report = Trainer::new(&mut learning, &mut solver)
        .max_steps(20_000)
        .run()
        .unwrap();
    let c_star = 1.7f64;
    let c_end = c
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()[0] as f64;
    assert!((c_end - c_star).abs() < 1e-3, "c = {c_end}");
    let mu = &solver.pointwise_multipliers()[0];
    assert_eq!(mu.len(), n);
    assert!(
        (mu[1] - 2.0 * n as f64 * c_star).abs() < 0.05 * 2.0 * n as f64 * c_star,
        "μ = {mu:?}"
    );
    for (j, m) in mu.iter().enumerate() {
        if j != 1 {
            assert!(*m < 1e-3, "μ[{j}] = {m}");
        }
    }
    let p = &report.pointwise[0];
    assert_eq!((p.in_region, p.active), (n, 1));
    assert!(p.max.abs() < 1e-3 && p.max_multiplier > 20.0);
}

#[test]
fn pointwise_multipliers_stay_non_negative_and_survive_a_checkpoint() {
    let data = suffice::data::synthetic::multiscale(200, 2).unwrap();
    let problem = ConstrainedProblem::builder()
        .objective(ErrorNorm, everywhere())
        .pointwise(
            "small",
            ErrorNorm,
            norm_below(Block::Target, 0.1).unwrap(),
            0.01,
        )
        .build()
        .unwrap();
    let vm = candle_nn::VarMap::new();
    let cfg = MlpConfig {
        input: 3,
        hidden: vec![8],
        output: 3,
        activation: Activation::Relu,
    };
    let net = Mlp::seeded(&cfg, &vm, "", 1, &Device::Cpu).unwrap();
    let mut l = ModelLearning::new(
        problem.clone(),
        net,
        vm.all_vars(),
        data.clone(),
        32,
        1,
        &Device::Cpu,
    )
    .unwrap();
    let mut pd = PrimalDualConfig {
        pointwise_lr: 5.0,
        ..Default::default()
    }
    .build()
    .unwrap();
    let report = Trainer::new(&mut l, &mut pd).max_steps(60).run().unwrap();
    let mu = &pd.pointwise_multipliers()[0];
    assert!(mu.iter().all(|m| *m >= 0.0) && mu.iter().any(|m| *m > 0.0));
    assert!(report.pointwise[0].in_region > 0);
    let dir = std::env::temp_dir().join(format!("suffice-pw-{}", std::process::id()));
    let path = dir.join("ck.st");
    suffice::solver::checkpoint::save(&path, &vm, &pd, l.sampler(), &Default::default()).unwrap();
    let vm2 = candle_nn::VarMap::new();
    let net2 = Mlp::seeded(&cfg, &vm2, "", 9, &Device::Cpu).unwrap();
    let mut l2 =
        ModelLearning::new(problem, net2, vm2.all_vars(), data, 32, 1, &Device::Cpu).unwrap();
    let mut pd2 = PrimalDualConfig {
        pointwise_lr: 5.0,
        ..Default::default()
    }
    .build()
    .unwrap();
    suffice::solver::checkpoint::resume(&path, &vm2, &mut pd2, &mut l2, &Default::default())
        .unwrap();
    assert_eq!(pd2.pointwise_multipliers(), pd.pointwise_multipliers());
    let _ = std::fs::remove_dir_all(&dir);
}
