//! Runs a user can trust: bit-exact resume, determinism, bad data and non-finite values
//! refused with their location, infeasible tolerances diagnosed.

#![allow(clippy::unwrap_used)]

use crate::common;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use suffice::prelude::*;
use suffice::solver::UpdateOrder;

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("suffice-rel-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn problem() -> ConstrainedProblem {
    common::eq5_problem()
}

struct Run {
    varmap: VarMap,
    learning: ModelLearning<Mlp>,
    solver: PrimalDual,
}

fn setup(problem: ConstrainedProblem, data: Dataset) -> Run {
    let varmap = VarMap::new();
    let cfg = MlpConfig {
        input: 3,
        hidden: vec![16, 16],
        output: 3,
        activation: Activation::Prelu,
    };
    let net = Mlp::seeded(&cfg, &varmap, "net", 5, &Device::Cpu).unwrap();
    let learning =
        ModelLearning::new(problem, net, varmap.all_vars(), data, 32, 9, &Device::Cpu).unwrap();
    let solver = PrimalDualConfig {
        primal: PrimalConfig::adam(3e-3),
        dual: DualConfig::NuPi {
            lr: 0.5,
            ki: 1.0,
            kp: 2.0,
            nu: 0.3,
        },
        lambda0: 0.1,
        order: UpdateOrder::Alternating,
        ..Default::default()
    }
    .build()
    .unwrap();
    Run {
        varmap,
        learning,
        solver,
    }
}

fn data() -> Dataset {
    suffice::data::synthetic::multiscale(300, 4).unwrap()
}

#[test]
fn resume_equals_uninterrupted_bit_for_bit() {
    let dir = tmp("resume");
    // N + M steps in one go.
    let mut a = setup(problem(), data());
    let mut hist_a = History::default();
    Trainer::new(&mut a.learning, &mut a.solver)
        .max_steps(80)
        .observe(&mut hist_a)
        .run()
        .unwrap();
    suffice::solver::checkpoint::save(
        &dir.join("a.st"),
        &a.varmap,
        &a.solver,
        a.learning.sampler(),
        &Default::default(),
    )
    .unwrap();

    // N steps, save, then a fresh process-like start that loads and runs M more.
    let mut b = setup(problem(), data());
    let mut hist_b = History::default();
    Trainer::new(&mut b.learning, &mut b.solver)
        .max_steps(37)
        .observe(&mut hist_b)
        .checkpoint_every(1000, dir.join("mid.st"), &b.varmap)
        .run()
        .unwrap();
    let mut c = setup(problem(), data());
    suffice::solver::checkpoint::resume(
        &dir.join("mid.st"),
        &c.varmap,
        &mut c.solver,
        &mut c.learning,
        &Default::default(),
    )
    .unwrap();
    assert_eq!(c.solver.steps(), 37);
    Trainer::new(&mut c.learning, &mut c.solver)
        .max_steps(80)
        .observe(&mut hist_b)
        .run()
        .unwrap();
    suffice::solver::checkpoint::save(
        &dir.join("c.st"),
        &c.varmap,
        &c.solver,
        c.learning.sampler(),
        &Default::default(),
    )
    .unwrap();

    assert_eq!(hist_a.records, hist_b.records, "same steps, same records");
    let (x, y) = (
        std::fs::read(dir.join("a.st")).unwrap(),
        std::fs::read(dir.join("c.st")).unwrap(),
    );
    assert!(x == y, "the checkpoints differ");
}

#[test]
fn determinism_two_runs_with_one_seed_give_equal_bytes() {
    let dir = tmp("det");
    for name in ["one", "two"] {
        let mut r = setup(problem(), data());
        let mut log = suffice::solver::CsvLog::new(dir.join(format!("{name}.csv")));
        Trainer::new(&mut r.learning, &mut r.solver)
            .max_steps(50)
            .observe(&mut log)
            .checkpoint_every(25, dir.join(format!("{name}.st")), &r.varmap)
            .run()
            .unwrap();
    }
    for ext in ["csv", "st"] {
        let one = std::fs::read(dir.join(format!("one.{ext}"))).unwrap();
        assert!(
            one == std::fs::read(dir.join(format!("two.{ext}"))).unwrap(),
            "{ext} differs"
        );
    }
}

#[test]
fn bad_data_files_are_refused_with_their_location() {
    let dir = tmp("bad");
    let cols = Columns::new(["x"], ["u"], ["y"]);
    let cases = [
        ("nan.csv", "x,u,y\n1,2,3\n4,5,nan\n", "row 3, column `y`"),
        ("inf.csv", "x,u,y\n1,inf,3\n", "row 2, column `u`"),
        (
            "width.csv",
            "x,u,y\n1,2,3\n1,2\n",
            "row 3, column `<row>`: expected 3 fields, found 2",
        ),
        (
            "text.csv",
            "x,u,y\n1,two,3\n",
            "row 2, column `u`: `two` is not a number",
        ),
        ("missing.csv", "x,y\n1,3\n", "row 1, column `u`"),
    ];
    for (file, text, want) in cases {
        let path = dir.join(file);
        std::fs::write(&path, text).unwrap();
        let msg = Dataset::from_csv(&path, &cols).unwrap_err().to_string();
        assert!(msg.contains(file) && msg.contains(want), "{file}: {msg}");
    }
    let msg = Dataset::from_csv(dir.join("absent.csv"), &cols)
        .unwrap_err()
        .to_string();
    assert!(msg.contains("absent.csv"), "{msg}");
}

#[test]
fn non_finite_training_stops_with_its_step_and_keeps_the_last_checkpoint() {
    let dir = tmp("nan");
    let calls = Arc::new(AtomicUsize::new(0));
    let counter = calls.clone();
    // An objective that turns NaN on its 8th evaluation (step 8: simultaneous updates
    // evaluate once per step).
    let poisoned = move |p: &Tensor, b: &Batch| -> Result<Tensor> {
        let e = p.sub(b.target())?.sqr()?.sum(1)?;
        if counter.fetch_add(1, Ordering::SeqCst) + 1 >= 8 {
            Ok(e.affine(f64::NAN, 0.0)?)
        } else {
            Ok(e)
        }
    };
    let problem = ConstrainedProblem::builder()
        .objective(poisoned, everywhere())
        .build()
        .unwrap();
    let mut r = setup(problem, data());
    r.solver = PrimalDualConfig::default().build().unwrap();
    let err = Trainer::new(&mut r.learning, &mut r.solver)
        .max_steps(20)
        .checkpoint_every(5, dir.join("ck.st"), &r.varmap)
        .run()
        .unwrap_err();
    match err {
        Error::NonFinite { step, quantity } => {
            assert_eq!((step, quantity.as_str()), (8, "objective"))
        }
        e => panic!("{e}"),
    }
    // The checkpoint of step 5 loads into a fresh run.
    let mut fresh = setup(
        ConstrainedProblem::unconstrained(SquaredError, everywhere()),
        data(),
    );
    let mut solver = PrimalDualConfig::default().build().unwrap();
    suffice::solver::checkpoint::resume(
        &dir.join("ck.st"),
        &fresh.varmap,
        &mut solver,
        &mut fresh.learning,
        &Default::default(),
    )
    .unwrap();
    assert_eq!(solver.steps(), 5);
}

#[test]
fn an_epsilon_the_data_cannot_meet_is_diagnosed() {
    // Labels that are pure noise: no model gets the mean error near 0.001.
    let data = common::noise_labels(200, 3);
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("tight", ErrorNorm, everywhere(), 0.001)
        .build()
        .unwrap();
    let varmap = VarMap::new();
    let cfg = MlpConfig {
        input: 2,
        hidden: vec![8],
        output: 3,
        activation: Activation::Relu,
    };
    let net = Mlp::seeded(&cfg, &varmap, "", 1, &Device::Cpu).unwrap();
    let mut learning =
        ModelLearning::new(problem, net, varmap.all_vars(), data, 50, 1, &Device::Cpu).unwrap();
    let mut solver = PrimalDualConfig {
        dual: DualConfig::GradientAscent { lr: 0.1 },
        ..Default::default()
    }
    .build()
    .unwrap();
    let report = Trainer::new(&mut learning, &mut solver)
        .max_steps(200)
        .run()
        .unwrap();
    assert!(!report.feasible());
    assert_eq!(report.infeasible.len(), 1, "{report}");
    let d = &report.infeasible[0];
    assert_eq!(d.name, "tight");
    assert_eq!(d.epsilon, 0.001);
    assert!(d.best > 0.5 && d.lambda.1 > d.lambda.0);
    assert!(d.suggestion.contains("loosen ε"), "{}", d.suggestion);
    assert!(report.to_string().contains("infeasible: `tight`"));
}

/// Trains at batch 4096 (four row shards of the fused MLP) and prints a checksum of the
/// checkpoint; run in a child process per thread count by the test below.
fn thread_count_child() {
    let dir = tmp(&format!(
        "threads-{}",
        std::env::var("RAYON_NUM_THREADS").unwrap_or_default()
    ));
    let varmap = VarMap::new();
    let net = Mlp::seeded(&MlpConfig::paper(3, 3), &varmap, "net", 5, &Device::Cpu).unwrap();
    let data = suffice::data::synthetic::multiscale(4096, 4).unwrap();
    let mut learning = ModelLearning::new(
        problem(),
        net,
        varmap.all_vars(),
        data,
        4096,
        9,
        &Device::Cpu,
    )
    .unwrap();
    let mut solver = PrimalDualConfig::default().build().unwrap();
    let file = dir.join("run.st");
    Trainer::new(&mut learning, &mut solver)
        .max_steps(3)
        .checkpoint_every(3, &file, &varmap)
        .run()
        .unwrap();
    let bytes = std::fs::read(&file).unwrap();
    // FNV-1a over the checkpoint's bytes.
    let hash = bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    });
    println!("CHECKSUM {hash:016x}");
}

#[test]
fn determinism_one_and_two_threads_give_equal_bytes_at_a_sharded_batch() {
    if std::env::var_os("SUFFICE_THREADS_CHILD").is_some() {
        return thread_count_child();
    }
    let exe = std::env::current_exe().unwrap();
    // The test's name in the suite binary: its module path without the crate.
    let name = "reliability::determinism_one_and_two_threads_give_equal_bytes_at_a_sharded_batch";
    let checksum = |threads: &str| {
        let out = std::process::Command::new(&exe)
            .args(["--exact", name, "--nocapture", "--test-threads=1"])
            .env("SUFFICE_THREADS_CHILD", "1")
            .env("RAYON_NUM_THREADS", threads)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(out.status.success(), "child failed: {text}");
        let line = text
            .lines()
            .find_map(|l| l.split_once("CHECKSUM ").map(|(_, h)| h.trim().to_string()));
        line.unwrap_or_else(|| panic!("no checksum in: {text}"))
    };
    assert_eq!(checksum("1"), checksum("2"));
}
