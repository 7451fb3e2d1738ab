//! Data larger than memory: a data set file read in place ([`RowFile`]) and written row
//! by row ([`RowWriter`]) trains bit for bit as the same rows in memory, resumes bit for
//! bit, evaluates in chunks to the same numbers, and refuses damaged files with their
//! row and column; the keyed sampler order is a permutation every epoch.

#![allow(clippy::unwrap_used)]

use candle_core::Device;
use candle_nn::VarMap;
use proptest::prelude::{
    ProptestConfig, any, prop_assert, prop_assert_eq, prop_assert_ne, proptest,
};
use std::collections::HashMap;
use std::path::PathBuf;
use suffice::data::{Order, RowFile, RowWriter, Rows, Sampler};
use suffice::prelude::*;
use suffice::solver::checkpoint::{self, Fingerprint};

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("suffice-rows-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `n` rows of 3 state, 1 action and 2 target columns.
fn data(n: usize, seed: u64) -> Dataset {
    let mut rng = Rng::seed_from(seed);
    let mut u = || rng.uniform(-1.0, 1.0) as f32;
    let s: Vec<[f32; 3]> = (0..n).map(|_| [u(), u(), u()]).collect();
    let a: Vec<[f32; 1]> = (0..n).map(|_| [u()]).collect();
    let f: Vec<[f32; 2]> = s
        .iter()
        .zip(&a)
        .map(|(s, a)| [s[0] * s[1] + a[0], (s[2] - a[0]).sin()])
        .collect();
    Dataset::from_rows(&s, &a, &f).unwrap()
}

/// `data` written row by row.
fn write(data: &Dataset, path: &std::path::Path) -> RowFile {
    let names = |b: Block| data.table(b).names().to_vec();
    let mut w = RowWriter::create(
        path,
        names(Block::State),
        names(Block::Action),
        names(Block::Target),
    )
    .unwrap();
    for i in 0..data.len() {
        w.push(
            data.table(Block::State).row(i),
            data.table(Block::Action).row(i),
            data.table(Block::Target).row(i),
        )
        .unwrap();
    }
    w.finish().unwrap()
}

#[test]
fn the_writer_gives_the_bytes_of_save_safetensors_and_the_same_checksum() {
    let dir = temp("bytes");
    let d = data(1000, 1);
    let file = write(&d, &dir.join("rows.safetensors"));
    let bytes = std::fs::read(dir.join("rows.safetensors")).unwrap();
    assert_eq!(bytes, d.to_safetensors(&HashMap::new()).unwrap());
    assert_eq!(Rows::checksum(&file), d.checksum());
    let loaded = file.load().unwrap();
    for b in [Block::State, Block::Action, Block::Target] {
        assert_eq!(loaded.table(b), d.table(b));
    }
    // Any rows, in any order, as in memory.
    let idx = [999, 0, 17, 17, 500];
    let (a, b) = (
        Rows::batch(&file, &idx, &Device::Cpu).unwrap(),
        d.batch(&idx, &Device::Cpu).unwrap(),
    );
    for block in [Block::State, Block::Action, Block::Target, Block::Input] {
        assert_eq!(
            a.block(block).to_vec2::<f32>().unwrap(),
            b.block(block).to_vec2::<f32>().unwrap()
        );
    }
    assert_eq!(a.indices(), idx);
    // No temporary file is left beside it.
    let left: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
    assert_eq!(left.len(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn problem() -> ConstrainedProblem {
    ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("norm", ErrorNorm, everywhere(), 0.05)
        .build()
        .unwrap()
}

/// Trains 40 steps (or 20, checkpoints, and resumes for 20) on `rows`; the weights.
fn train<D: Rows>(rows: D, order: Order, dir: &std::path::Path, split: bool) -> Vec<u8> {
    let make = || {
        let vars = VarMap::new();
        let model = Mlp::seeded(&MlpConfig::paper(4, 2), &vars, "net", 1, &Device::Cpu).unwrap();
        (vars, model)
    };
    let (vars, model) = make();
    let mut learning = ModelLearning::builder(problem(), model, vars.all_vars(), rows)
        .batch_size(32)
        .order(order)
        .seed(3)
        .build()
        .unwrap();
    let mut solver = PrimalDualConfig::default().build().unwrap();
    let ckpt = dir.join("run.ckpt");
    let first = if split { 20 } else { 40 };
    Trainer::new(&mut learning, &mut solver)
        .max_steps(first)
        .checkpoint_every(first, &ckpt, &vars)
        .run()
        .unwrap();
    let (vars, learning, solver) = if split {
        let rows = learning.into_data();
        let (vars2, model2) = make();
        let mut again = ModelLearning::builder(problem(), model2, vars2.all_vars(), rows)
            .batch_size(32)
            .order(order)
            .seed(99)
            .build()
            .unwrap();
        let mut solver2 = PrimalDualConfig::default().build().unwrap();
        checkpoint::resume(&ckpt, &vars2, &mut solver2, &mut again, &Fingerprint::new()).unwrap();
        Trainer::new(&mut again, &mut solver2)
            .max_steps(40)
            .run()
            .unwrap();
        (vars2, again, solver2)
    } else {
        (vars, learning, solver)
    };
    let _ = (learning, solver);
    let path = dir.join("weights.safetensors");
    vars.save(&path).unwrap();
    std::fs::read(path).unwrap()
}

#[test]
fn a_row_file_trains_and_resumes_as_its_rows_in_memory() {
    let dir = temp("train");
    let d = data(500, 2);
    let path = dir.join("rows.safetensors");
    write(&d, &path);
    let memory = train(d.clone(), Order::Keyed, &dir, false);
    assert_eq!(
        train(RowFile::open(&path).unwrap(), Order::Keyed, &dir, false),
        memory
    );
    // Stopped at 20 steps and resumed from the checkpoint: the same 40 steps.
    assert_eq!(
        train(RowFile::open(&path).unwrap(), Order::Keyed, &dir, true),
        memory
    );
    // The stored order is another sequence of batches, kept apart.
    assert_ne!(train(d, Order::Stored, &dir, false), memory);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn whole_data_evaluations_read_in_chunks_give_the_same_numbers() {
    let dir = temp("eval");
    let d = data(20_000, 3);
    let path = dir.join("rows.safetensors");
    let file = write(&d, &path);
    let vars = VarMap::new();
    let model = Mlp::seeded(&MlpConfig::paper(4, 2), &vars, "net", 1, &Device::Cpu).unwrap();
    let learning = ModelLearning::builder(problem(), model, vars.all_vars(), d.clone())
        .build()
        .unwrap();
    assert_eq!(
        learning.evaluate_on(&file).unwrap(),
        learning.evaluate_on(&d).unwrap()
    );
    assert_eq!(
        learning.predict(&file).unwrap(),
        learning.predict(&d).unwrap()
    );
    let rule = suffice::problem::MetRule::default();
    assert_eq!(
        learning.scores(&file, &rule).unwrap().to_string(),
        learning.scores(&d, &rule).unwrap().to_string()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_keyed_checkpoint_stores_no_order_and_is_refused_by_a_stored_run() {
    let dir = temp("ckpt");
    let path = dir.join("rows.safetensors");
    write(&data(300, 4), &path);
    let vars = VarMap::new();
    let model = Mlp::seeded(&MlpConfig::paper(4, 2), &vars, "net", 1, &Device::Cpu).unwrap();
    let mut learning = ModelLearning::builder(
        problem(),
        model,
        vars.all_vars(),
        RowFile::open(&path).unwrap(),
    )
    .batch_size(16)
    .build()
    .unwrap();
    assert_eq!(learning.sampler().map(Sampler::order), Some(Order::Keyed));
    let mut solver = PrimalDualConfig::default().build().unwrap();
    let ckpt = dir.join("run.ckpt");
    Trainer::new(&mut learning, &mut solver)
        .max_steps(5)
        .checkpoint_every(5, &ckpt, &vars)
        .run()
        .unwrap();
    let stored = candle_core::safetensors::load(&ckpt, &Device::Cpu).unwrap();
    assert!(
        !stored.contains_key("__sampler.order"),
        "{:?}",
        stored.keys()
    );
    let vars2 = VarMap::new();
    let model2 = Mlp::seeded(&MlpConfig::paper(4, 2), &vars2, "net", 1, &Device::Cpu).unwrap();
    let mut stored_run = ModelLearning::builder(
        problem(),
        model2,
        vars2.all_vars(),
        RowFile::open(&path).unwrap(),
    )
    .batch_size(16)
    .order(Order::Stored)
    .build()
    .unwrap();
    let mut solver2 = PrimalDualConfig::default().build().unwrap();
    let err = checkpoint::resume(
        &ckpt,
        &vars2,
        &mut solver2,
        &mut stored_run,
        &Fingerprint::new(),
    )
    .unwrap_err();
    assert!(
        err.to_string()
            .contains("order is Keyed, this run's Stored"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn damaged_or_foreign_files_are_refused_with_their_row_and_column() {
    let dir = temp("bad");
    let d = data(100, 5);
    let path = dir.join("rows.safetensors");
    write(&d, &path);
    let good = std::fs::read(&path).unwrap();
    let open = |bytes: &[u8]| {
        std::fs::write(dir.join("x.safetensors"), bytes).unwrap();
        RowFile::open(dir.join("x.safetensors"))
            .unwrap_err()
            .to_string()
    };
    // Cut short, or with bytes after its data.
    let e = open(&good[..good.len() - 4]);
    assert!(e.contains("cut short"), "{e}");
    let mut longer = good.clone();
    longer.extend([0u8; 8]);
    assert!(open(&longer).contains("bytes after its data"));
    // A NaN inside: its row (from 1) and column. The target block is last in the file.
    let mut nan = good.clone();
    let at = nan.len() - 4 * (2 * 100) + 4 * (2 * 41 + 1);
    nan[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = open(&nan);
    assert!(
        e.contains("row 42") && e.contains("`f1`") && e.contains("NaN"),
        "{e}"
    );
    // A header whose sizes overflow, or whose tensors overlap.
    let forge = |json: &str| {
        let mut h = json.to_string();
        while !h.len().is_multiple_of(8) {
            h.push(' ');
        }
        let mut b = (h.len() as u64).to_le_bytes().to_vec();
        b.extend(h.as_bytes());
        b
    };
    let huge = r#"{"state":{"dtype":"F32","shape":[4611686018427387904,1],"data_offsets":[0,0]},"target":{"dtype":"F32","shape":[4611686018427387904,1],"data_offsets":[0,0]}}"#;
    let e = open(&forge(huge));
    assert!(e.contains("holds bytes 0..0"), "{e}");
    let mut overlap = forge(
        r#"{"state":{"dtype":"F32","shape":[2,1],"data_offsets":[0,8]},"target":{"dtype":"F32","shape":[2,1],"data_offsets":[0,8]}}"#,
    );
    overlap.extend([0u8; 8]);
    let e = open(&overlap);
    assert!(e.contains("overlap or leave a gap"), "{e}");
    // Not a data set file at all.
    let e = open(b"PK\x03\x04 a zip, not safetensors");
    assert!(e.contains("header"), "{e}");
    // The writer refuses a NaN and a wrong width, naming the row; nothing is written.
    let mut w = RowWriter::create(
        dir.join("w.safetensors"),
        vec!["s".into()],
        vec![],
        vec!["f".into()],
    )
    .unwrap();
    w.push(&[1.0], &[], &[2.0]).unwrap();
    let e = w
        .push(&[f32::INFINITY], &[], &[2.0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("row 2") && e.contains("`s`"), "{e}");
    let e = w.push(&[1.0, 2.0], &[], &[2.0]).unwrap_err().to_string();
    assert!(e.contains("2 values for 1 columns"), "{e}");
    // A row refused at its target leaves nothing of its state: the file stays whole.
    assert!(w.push(&[5.0], &[], &[f32::NAN]).is_err());
    w.push(&[3.0], &[], &[4.0]).unwrap();
    let done = w.finish().unwrap();
    assert_eq!(
        done.load().unwrap(),
        Dataset::from_safetensors(dir.join("w.safetensors"))
            .unwrap()
            .0
    );
    assert_eq!(
        done.load().unwrap().table(Block::State).values(),
        [1.0, 3.0]
    );
    std::fs::remove_file(dir.join("w.safetensors")).unwrap();
    // A column name the header cannot hold.
    let e = RowWriter::create(
        dir.join("c.safetensors"),
        vec!["a,b".into()],
        vec![],
        vec!["f".into()],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("\"a,b\""), "{e}");
    let w = RowWriter::create(
        dir.join("w.safetensors"),
        vec!["s".into()],
        vec![],
        vec!["f".into()],
    )
    .unwrap();
    drop(w);
    assert!(!dir.join("w.safetensors").exists());
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.ends_with(".tmp")), "{names:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// Every epoch of a keyed sampler visits each row once; a sampler rebuilt from its
    /// parts draws what the original draws.
    #[test]
    fn a_keyed_order_is_a_permutation_every_epoch_and_resumes(
        n in 1usize..3000,
        batch in 1usize..400,
        seed in any::<u64>(),
        cut in 0usize..10,
    ) {
        let mut s = Sampler::with_order(n, batch, seed, Order::Keyed).unwrap();
        let per_epoch = s.batches_per_epoch();
        let mut epochs = Vec::new();
        for _ in 0..2 {
            let mut seen = Vec::with_capacity(n);
            for _ in 0..per_epoch {
                seen.extend_from_slice(s.next_indices());
            }
            let mut sorted = seen.clone();
            sorted.sort_unstable();
            prop_assert_eq!(sorted, (0..n).collect::<Vec<_>>());
            epochs.push(seen);
        }
        if n > 3 {
            prop_assert_ne!(&epochs[0], &epochs[1]);
        }
        for _ in 0..cut {
            s.next_indices();
        }
        let (state, order) = s.to_parts();
        prop_assert!(order.is_empty());
        let mut back = Sampler::from_parts(state, Vec::new()).unwrap();
        prop_assert!(back == s);
        for _ in 0..per_epoch + 1 {
            let a = s.next_indices().to_vec();
            prop_assert_eq!(a, back.next_indices().to_vec());
        }
    }
}

#[test]
fn a_spec_trains_and_evaluates_from_a_file_read_in_place() {
    let dir = temp("spec");
    write(&data(2000, 6), &dir.join("rows.safetensors"));
    data(300, 7)
        .save_safetensors(dir.join("test.safetensors"), &HashMap::new())
        .unwrap();
    let spec = |held_out: f64| {
        format!(
            r#"name = "in_place"
[data]
kind = "safetensors"
path = "rows.safetensors"
in_place = true
held_out = {held_out}
test = "test.safetensors"
[model]
hidden = [16]
[problem.objective]
function = {{ kind = "squared_error" }}
[[problem.constraints]]
name = "norm"
function = {{ kind = "error_norm" }}
epsilon = 0.05
[solver]
primal = {{ kind = "adam", lr = 1e-2 }}
batch_size = 32
steps = 50
"#
        )
    };
    let path = dir.join("spec.toml");
    // Nothing is held out of a file read in place.
    std::fs::write(&path, spec(0.2)).unwrap();
    let err = suffice::spec::Experiment::load(&path, &suffice::spec::Registry::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("data.in_place") && err.contains("held_out = 0"),
        "{err}"
    );
    std::fs::write(&path, spec(0.0)).unwrap();
    let exp = suffice::spec::Experiment::load(&path, &suffice::spec::Registry::default()).unwrap();
    assert_eq!(exp.preflight().unwrap().rows, Some(2000));
    let suffice::spec::RunData {
        train,
        held_out: held,
        ..
    } = exp.load_source_checked(&dir).unwrap();
    assert!(matches!(train, suffice::data::Source::InPlace(_)));
    assert_eq!((train.len(), held.len()), (2000, 0));
    let run = |args: &[&str]| {
        let mut all = vec!["suffice", "--quiet"];
        all.extend_from_slice(args);
        suffice::cli::run(suffice::spec::Registry::default(), all)
    };
    let out = dir.join("out");
    let (spec_s, out_s) = (path.to_str().unwrap(), out.to_str().unwrap());
    let code = run(&["train", spec_s, "--out", out_s]);
    assert!(
        code == std::process::ExitCode::SUCCESS || code == std::process::ExitCode::from(3),
        "{code:?}"
    );
    let report = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(report.contains("test rows (300)"), "{report}");
    let ckpt = out.join("checkpoint.safetensors");
    let stored = candle_core::safetensors::load(&ckpt, &Device::Cpu).unwrap();
    assert!(!stored.contains_key("__sampler.order"));
    // `eval` scores the checkpoint on the test file.
    let code = run(&["eval", spec_s, "--checkpoint", ckpt.to_str().unwrap()]);
    assert!(
        code == std::process::ExitCode::SUCCESS || code == std::process::ExitCode::from(3),
        "{code:?}"
    );
    // 25 steps, then `--resume` to 50: the checkpoint of the run straight through.
    let half = dir.join("half");
    std::fs::write(&path, spec(0.0).replace("steps = 50", "steps = 25")).unwrap();
    run(&["train", spec_s, "--out", half.to_str().unwrap()]);
    std::fs::write(&path, spec(0.0)).unwrap();
    run(&["train", spec_s, "--out", half.to_str().unwrap(), "--resume"]);
    assert_eq!(
        std::fs::read(half.join("checkpoint.safetensors")).unwrap(),
        std::fs::read(&ckpt).unwrap()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
