//! Data-parallel training with the ranks as threads (no MPI needed): two and three ranks
//! against one process for every kind of constraint, update order and an estimator of
//! each kind; a rank whose share of a batch is empty; the ranks bit for bit alike.

#![allow(clippy::unwrap_used)]

use crate::common::threads::Threads;
use candle_core::Device;
use candle_nn::VarMap;
use std::sync::Arc;
use suffice::collective::Collective;
use suffice::prelude::*;

/// Eq. 5 with one constraint of every kind: expectation, equality, rate and, where
/// `pointwise`, pointwise.
fn problem(estimator: Estimator, pointwise: bool) -> ConstrainedProblem {
    let k = norm_at_least(Block::Target, 0.1).unwrap();
    let mut b = ConstrainedProblem::builder()
        .objective(NormalizedError::new(), k)
        .constraint("expectation", ErrorNorm, k.not(), 0.01)
        .equality("equality", ErrorNorm, everywhere(), 0.05)
        .rate("rate", ErrorNorm, k.not(), 0.02, 0.01, 0.05)
        .estimator(estimator);
    if pointwise {
        b = b.pointwise("pointwise", ErrorNorm, k.not(), 0.02);
    }
    b.build().unwrap()
}

#[derive(Clone, Copy, Debug)]
struct Setting {
    estimator: Estimator,
    order: UpdateOrder,
    augmented: bool,
}

/// Weights, λ and μ after `steps` steps at global batch `batch` on 129 rows (so the
/// last batch of each epoch is one row: with several ranks, some hold none of it).
fn train(setting: Setting, group: Option<Threads>, batch: usize, steps: u64) -> Vec<f64> {
    let dev = Device::Cpu;
    let data = suffice::data::synthetic::multiscale(129, 5).unwrap();
    let vm = VarMap::new();
    let cfg = MlpConfig {
        hidden: vec![16, 16],
        ..MlpConfig::paper(3, 3)
    };
    let net = Mlp::seeded(&cfg, &vm, "net", 4, &dev).unwrap();
    // Extragradient takes no pointwise constraints.
    let pointwise = !matches!(setting.order, UpdateOrder::Extragradient);
    let mut builder =
        ModelLearning::from_varmap(problem(setting.estimator, pointwise), net, &vm, data)
            .unwrap()
            .batch_size(batch)
            .seed(9);
    if let Some(g) = group {
        builder = builder.collective(Arc::new(g) as Arc<dyn Collective>);
    }
    let mut learning = builder.build().unwrap();
    let mut solver = PrimalDualConfig {
        primal: PrimalConfig::adam(3e-3),
        dual: if setting.augmented {
            DualConfig::AugmentedLagrangian { rho: 2.0 }
        } else {
            DualConfig::GradientAscent { lr: 0.5 }
        },
        order: setting.order,
        pointwise_lr: 5.0,
        ..Default::default()
    }
    .build()
    .unwrap();
    Trainer::new(&mut learning, &mut solver)
        .max_steps(steps)
        .run()
        .unwrap();
    let mut out: Vec<f64> = suffice::model::vars_by_name(&vm)
        .unwrap()
        .into_iter()
        .flat_map(|(_, v)| {
            let t = v.as_tensor().flatten_all().unwrap();
            t.to_vec1::<f32>().unwrap().into_iter().map(f64::from)
        })
        .collect();
    out.extend(solver.lambda());
    out.extend(solver.pointwise_multipliers().iter().flatten());
    out
}

/// Every rank's result, rank 0 first.
fn on_ranks(setting: Setting, ranks: usize, batch: usize, steps: u64) -> Vec<Vec<f64>> {
    std::thread::scope(|s| {
        let handles: Vec<_> = Threads::group(ranks)
            .into_iter()
            .map(|g| s.spawn(move || train(setting, Some(g), batch, steps)))
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn largest_difference(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / x.abs().max(1.0))
        .fold(0.0, f64::max)
}

#[test]
fn ranks_as_threads_equal_one_process_for_every_kind_of_term_and_update_order() {
    let settings = [
        (Estimator::Joint, UpdateOrder::Simultaneous, false),
        (Estimator::Conditional, UpdateOrder::Alternating, true),
        (Estimator::Joint, UpdateOrder::Extragradient, false),
    ];
    for (estimator, order, augmented) in settings {
        let setting = Setting {
            estimator,
            order,
            augmented,
        };
        // 60 steps of 64 rows: about 30 epochs, each ending in a batch of one row.
        let one = train(setting, None, 64, 60);
        for ranks in [2, 3] {
            let all = on_ranks(setting, ranks, 64, 60);
            for (r, other) in all.iter().enumerate().skip(1) {
                assert!(
                    other == &all[0],
                    "{setting:?}: rank {r} differs from rank 0"
                );
            }
            let worst = largest_difference(&one, &all[0]);
            assert!(worst <= 1e-6, "{setting:?}, {ranks} ranks: {worst:e} off");
            assert!(worst > 0.0, "{setting:?}, {ranks} ranks: the same bits");
        }
    }
}

#[test]
fn a_batch_smaller_than_the_world_is_refused_by_name() {
    let mut group = Threads::group(3).into_iter();
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(3, 3), &vm, "net", 4, &dev).unwrap();
    let data = suffice::data::synthetic::multiscale(10, 5).unwrap();
    let e = ModelLearning::from_varmap(problem(Estimator::Joint, true), net, &vm, data)
        .unwrap()
        .batch_size(2)
        .collective(Arc::new(group.next().unwrap()))
        .build()
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("batch_size") && e.contains("3 ranks"), "{e}");
}

#[test]
fn ranks_that_list_their_variables_in_another_order_are_refused_at_the_start() {
    let results: Vec<String> = std::thread::scope(|s| {
        let handles: Vec<_> = Threads::group(2)
            .into_iter()
            .map(|g| {
                s.spawn(move || {
                    let dev = Device::Cpu;
                    let vm = VarMap::new();
                    let cfg = MlpConfig {
                        hidden: vec![8],
                        ..MlpConfig::paper(3, 3)
                    };
                    let net = Mlp::seeded(&cfg, &vm, "net", 4, &dev).unwrap();
                    let mut vars: Vec<_> = suffice::model::vars_by_name(&vm)
                        .unwrap()
                        .into_iter()
                        .map(|(_, v)| v)
                        .collect();
                    // Rank 1 sums its gradients by another order than rank 0's.
                    if g.rank() == 1 {
                        vars.reverse();
                    }
                    let data = suffice::data::synthetic::multiscale(64, 5).unwrap();
                    let mut learning =
                        ModelLearning::builder(problem(Estimator::Joint, false), net, vars, data)
                            .batch_size(16)
                            .collective(Arc::new(g))
                            .build()
                            .unwrap();
                    let mut solver = PrimalDualConfig::default().build().unwrap();
                    Trainer::new(&mut learning, &mut solver)
                        .max_steps(5)
                        .run()
                        .err()
                        .map(|e| e.to_string())
                        .unwrap_or_default()
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for e in results {
        assert!(
            e.contains("at the start") && e.contains("the ranks differ"),
            "{e}"
        );
    }
}
