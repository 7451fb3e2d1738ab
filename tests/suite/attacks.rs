//! The adversarial pass of issue #13, one test per attack: bad data, bad specs, damaged or
//! foreign checkpoints, shared folders. The command-line ones go through the built binary.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use std::collections::HashMap;
use std::path::Path;
use std::process::Command;
use suffice::prelude::*;

use crate::common;
use common::cli::{eval, spec, stderr, suffice, tmp, train, trained};

/// Rewrites a checkpoint as a damaged-but-consistent file would be: tensors and header
/// edited, the checksum recomputed the way the format defines it.
fn reseal(
    path: &Path,
    edit_tensor: impl Fn(&str, Tensor) -> Tensor,
    edit_header: impl Fn(String) -> String,
) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let meta = meta.metadata().clone().unwrap();
    let (_, text) = meta["suffice"].split_once('\n').unwrap();
    let text = edit_header(text.to_string());
    let mut tensors: Vec<(String, Tensor)> =
        candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
            .unwrap()
            .into_iter()
            .map(|(k, t)| {
                let t = edit_tensor(&k, t);
                (k, t)
            })
            .collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let mut h = crc32fast::Hasher::new();
    h.update(text.as_bytes());
    for (name, t) in &tensors {
        use safetensors::View;
        h.update(name.as_bytes());
        h.update(format!("{:?}{:?}", t.dtype(), t.shape()).as_bytes());
        h.update(&t.data());
    }
    let meta = HashMap::from([(
        "suffice".to_string(),
        format!("# crc32 {:08x}\n{text}", h.finalize()),
    )]);
    let out =
        safetensors::tensor::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))
            .unwrap();
    std::fs::write(path, out).unwrap();
}

#[test]
fn attack_1_a_nan_weight_is_refused_by_eval_not_printed_as_zero() {
    let (s, _, ck) = trained("nan-weight");
    reseal(
        &ck,
        |name, t| {
            if name == "net.l0.weight" {
                let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
                v[3] = f32::NAN;
                Tensor::from_vec(v, t.shape(), &Device::Cpu).unwrap()
            } else {
                t
            }
        },
        |h| h,
    );
    let o = eval(&s, &ck);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("`net.l0.weight` holds a non-finite value"),
        "{}",
        stderr(&o)
    );
    assert!(o.stdout.is_empty());
}

#[test]
fn attack_1_negative_adam_second_moments_are_refused_at_resume_naming_the_tensor() {
    let (s, out, ck) = trained("negative-moments");
    reseal(
        &ck,
        |name, t| {
            if name.starts_with("__adam.v.") {
                (t.ones_like().unwrap() * -1.0).unwrap()
            } else {
                t
            }
        },
        |h| h,
    );
    let o = train(&s, &out, &["--resume"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("optimizer.v[0]") && e.contains("second moment") && e.contains("negative"),
        "{e}"
    );
}

#[test]
fn attack_1_a_diverging_last_step_is_an_error_and_saves_nothing() {
    let dir = tmp("diverge");
    let s = spec(
        &dir,
        "lr",
        &[("lr = 3e-3", "lr = 1e30"), ("steps = 5", "steps = 1")],
    );
    let out = dir.join("out");
    let o = train(&s, &out, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("non-finite"), "{}", stderr(&o));
    assert!(!out.join("checkpoint.safetensors").exists());
    assert!(!out.join("report.json").exists());
}

#[test]
fn attack_2_a_twelve_million_row_sampler_checkpoints_and_resumes() {
    let dir = tmp("large");
    let n = 12_000_000;
    let mut sampler = Sampler::new(n, 256, 7).unwrap();
    sampler.next_indices();
    let var = candle_core::Var::from_tensor(
        &Tensor::zeros(2, candle_core::DType::F32, &Device::Cpu).unwrap(),
    )
    .unwrap();
    struct Big(candle_core::Var, Sampler);
    impl StochasticProblem for Big {
        fn constraint_names(&self) -> Vec<String> {
            Vec::new()
        }
        fn tolerances(&self) -> Vec<f64> {
            Vec::new()
        }
        fn params(&self) -> Vec<candle_core::Var> {
            vec![self.0.clone()]
        }
        fn draw(&mut self) -> Result<()> {
            Ok(())
        }
        fn evaluate(&self) -> Result<Evaluation> {
            Ok(Evaluation::new(
                self.0.as_tensor().sqr()?.sum_all()?,
                Vec::new(),
            ))
        }
        fn sampler(&self) -> Option<&Sampler> {
            Some(&self.1)
        }
        fn restore_sampler(&mut self, s: Sampler) -> Result<()> {
            self.1 = s;
            Ok(())
        }
    }
    let varmap = candle_nn::VarMap::new();
    varmap
        .data()
        .lock()
        .unwrap()
        .insert("w".into(), var.clone());
    let problem = Big(var, sampler.clone());
    let mut solver = PrimalDualConfig::default().build().unwrap();
    solver.init(&problem).unwrap();
    let path = dir.join("big.st");
    let fp = suffice::solver::checkpoint::Fingerprint::new().with("data", "12M rows");
    suffice::solver::checkpoint::save(&path, &varmap, &solver, problem.sampler(), &fp).unwrap();
    let fresh = candle_core::Var::from_tensor(
        &Tensor::ones(2, candle_core::DType::F32, &Device::Cpu).unwrap(),
    )
    .unwrap();
    let varmap2 = candle_nn::VarMap::new();
    varmap2
        .data()
        .lock()
        .unwrap()
        .insert("w".into(), fresh.clone());
    let mut back = Big(fresh, Sampler::new(1, 1, 0).unwrap());
    let mut solver2 = PrimalDualConfig::default().build().unwrap();
    suffice::solver::checkpoint::resume(&path, &varmap2, &mut solver2, &mut back, &fp).unwrap();
    assert!(back.1 == sampler, "the sampler came back different");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Resuming `out` with its spec after `edit` rewrites the checkpoint's header.
fn resume_after(
    name: &str,
    edit: impl Fn(String) -> String,
    tensor: impl Fn(&str, Tensor) -> Tensor,
) -> String {
    let (s, out, ck) = trained(name);
    reseal(&ck, tensor, edit);
    let o = train(&s, &out, &["--resume"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    stderr(&o)
}

#[test]
fn attack_3_a_sampler_order_one_entry_short_is_an_error_not_a_panic() {
    let err = resume_after(
        "short",
        |h| h,
        |name, t| {
            if name == "__sampler.order" {
                t.narrow(0, 0, t.dim(0).unwrap() - 1).unwrap()
            } else {
                t
            }
        },
    );
    assert!(
        err.contains("order holds 299 entries for 300 samples"),
        "{err}"
    );
}

#[test]
fn attack_3_batch_size_zero_and_a_nan_rule_state_are_refused() {
    let err = resume_after(
        "bs0",
        |h| h.replace("batch_size = 64", "batch_size = 0"),
        |_, t| t,
    );
    assert!(err.contains("batch size 0"), "{err}");
    let err = resume_after(
        "rule-nan",
        |h| {
            let start = h.find("rule = [[").unwrap();
            let end = start + h[start..].find("]]").unwrap();
            format!("{}rule = [[nan, nan{}", &h[..start], &h[end..])
        },
        |_, t| t,
    );
    assert!(err.contains("dual rule's state"), "{err}");
}

#[test]
fn attack_3_a_flipped_bit_and_a_foreign_file_are_refused() {
    let (s, out, ck) = trained("flip");
    let mut bytes = std::fs::read(&ck).unwrap();
    let n = bytes.len();
    bytes[n - 3] ^= 0x10;
    std::fs::write(&ck, &bytes).unwrap();
    let o = eval(&s, &ck);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("damaged"), "{}", stderr(&o));
    std::fs::write(&ck, b"\x08\x00\x00\x00\x00\x00\x00\x00{}      ").unwrap();
    let o = train(&s, &out, &["--resume"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("not a suffice checkpoint"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn attack_3_another_runs_checkpoint_is_refused_with_what_differs() {
    let (s, out, ck) = trained("foreign");
    // A tanh model of the same shape: every weight fits, the activation does not.
    let tanh = spec(
        out.parent().unwrap(),
        "tanh",
        &[("activation = \"prelu\"", "activation = \"tanh\"")],
    );
    let o = eval(&tanh, &ck);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(
        err.contains("belongs to another run") && err.contains("`model`"),
        "{err}"
    );
    // Same model, another problem: eval accepts it, --resume does not.
    let other = spec(
        out.parent().unwrap(),
        "eps",
        &[("epsilon = 0.05", "epsilon = 0.07")],
    );
    assert_eq!(eval(&other, &ck).status.code(), Some(0));
    let o = train(&other, &out, &["--resume"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o)
            .contains("`problem.constraints[0].epsilon` is `0.07` here, `0.05` in the checkpoint"),
        "{}",
        stderr(&o)
    );
    assert_eq!(eval(&s, &ck).status.code(), Some(0));
}

#[test]
fn attack_3_a_shape_mismatch_names_the_variable() {
    let (_, out, ck) = trained("shape");
    let wide = spec(
        out.parent().unwrap(),
        "wide",
        &[("hidden = [32, 32]", "hidden = [64, 32]")],
    );
    let o = eval(&wide, &ck);
    assert_eq!(o.status.code(), Some(2));
    // The fingerprint catches it first; the library's own check names the variable.
    assert!(stderr(&o).contains("`model`"), "{}", stderr(&o));
    let cfg = |h: usize| suffice::model::MlpConfig {
        input: 3,
        hidden: vec![h],
        output: 2,
        activation: Activation::Tanh,
    };
    let vm = candle_nn::VarMap::new();
    Mlp::seeded(&cfg(32), &vm, "net", 1, &Device::Cpu).unwrap();
    let path = out.join("lib.st");
    let solver = PrimalDualConfig::default().build().unwrap();
    suffice::solver::checkpoint::save(&path, &vm, &solver, None, &Default::default()).unwrap();
    let vm2 = candle_nn::VarMap::new();
    Mlp::seeded(&cfg(64), &vm2, "net", 1, &Device::Cpu).unwrap();
    let err = suffice::solver::checkpoint::load_weights(&path, &vm2, &Default::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`net.l0.bias` is [32] in the checkpoint, [64] in this model"),
        "{err}"
    );
}

#[test]
fn attack_5_a_shared_spec_cannot_write_or_read_outside_its_folders() {
    let dir = tmp("contain");
    let cases = [
        (
            spec(
                &dir,
                "name",
                &[("name = \"small_csv\"", "name = \"../../x\"")],
            ),
            "`name`",
        ),
        (
            spec(
                &dir,
                "abs",
                &[("dir = \"runs\"", "dir = \"/tmp/elsewhere\"")],
            ),
            "`outputs.dir`",
        ),
        (
            spec(&dir, "up", &[("dir = \"runs\"", "dir = \"a/../../b\"")]),
            "`outputs.dir`",
        ),
    ];
    for (s, field) in &cases {
        let o = suffice().arg("check").arg(s).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{}", s.display());
        assert!(stderr(&o).contains(field), "{}", stderr(&o));
    }
    let text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace("data/small.csv", "../../../../../../../../etc/passwd");
    let s = dir.join("passwd.toml");
    std::fs::write(&s, text).unwrap();
    let o = suffice().arg("train").arg(&s).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("`data.path`") && !stderr(&o).contains("root:"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn attack_5_two_runs_on_one_folder_and_planted_links() {
    let dir = tmp("lock");
    let s = spec(&dir, "run", &[]);
    let out = dir.join("out");
    let held = suffice::io::RunFolder::lock(&out).unwrap();
    let o = train(&s, &out, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("another run is writing"),
        "{}",
        stderr(&o)
    );
    drop(held);
    // A link planted where an output goes is replaced, its target left alone.
    let victim = dir.join("victim.txt");
    std::fs::write(&victim, "keep").unwrap();
    std::os::unix::fs::symlink(&victim, out.join("report.txt")).unwrap();
    let o = train(&s, &out, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep");
    assert!(!out.join("report.txt").is_symlink());
    // An output folder that cannot be made is found before any training.
    let o = train(&s, &victim.join("sub"), &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("victim.txt"), "{}", stderr(&o));
}

#[test]
fn attack_6_files_that_are_not_csv_text_are_refused_quickly() {
    let dir = tmp("files");
    let s = spec(&dir, "run", &[]);
    let fifo = dir.join("fifo.csv");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let sparse = dir.join("sparse.csv");
    std::fs::File::create(&sparse)
        .unwrap()
        .set_len(1 << 30)
        .unwrap();
    let bom = dir.join("bom.csv");
    let small = std::fs::read_to_string("constraints/data/small.csv").unwrap();
    std::fs::write(&bom, format!("\u{feff}{}", small.replace("\n", "\r\n"))).unwrap();
    for (data, want) in [
        (fifo.as_path(), "not a regular file"),
        (Path::new("/dev/zero"), "not a regular file"),
        (sparse.as_path(), "row 1, column `<file>`: a NUL byte"),
    ] {
        let o = suffice()
            .arg("check")
            .arg(&s)
            .arg("--data")
            .arg(data)
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(1), "{}", data.display());
        let err = stderr(&o);
        assert!(err.contains(want) && err.len() < 400, "{err}");
    }
    let o = suffice()
        .arg("check")
        .arg(&s)
        .arg("--data")
        .arg(&bom)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn attack_6_check_is_a_dry_run_of_columns_widths_and_memory() {
    let dir = tmp("dry");
    let cases = [
        (
            spec(
                &dir,
                "col",
                &[("state = [\"s0\", \"s1\"]", "state = [\"s0\", \"sX\"]")],
            ),
            "column `sX`",
        ),
        (
            spec(
                &dir,
                "box",
                &[(
                    "lower = [0.5, -1.0], upper = [1.0, 1.0]",
                    "lower = [0.5, -1.0, 0.0], upper = [1.0, 1.0, 1.0]",
                )],
            ),
            "problem.constraints[1]",
        ),
        (
            spec(
                &dir,
                "huge",
                &[("hidden = [32, 32]", "hidden = [1000000000]")],
            ),
            "`model.hidden`",
        ),
    ];
    for (s, want) in &cases {
        let o = suffice().arg("check").arg(s).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{}", s.display());
        assert!(stderr(&o).contains(want), "{}", stderr(&o));
    }
    let o = train(&cases[2].0, &dir.join("out"), &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("training needs about"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn a_data_file_larger_than_memory_is_refused_before_it_is_read() {
    let dir = tmp("sparse");
    let s = spec(&dir, "sparse", &[]);
    // A 1 TiB sparse file: reading it would take hours; its size alone refuses it.
    let data = dir.join("huge.csv");
    std::fs::File::create(&data)
        .unwrap()
        .set_len(1 << 40)
        .unwrap();
    let out = train(&s, &dir.join("out"), &["--data", data.to_str().unwrap()]);
    let err = stderr(&out);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("may take up to") && err.contains("huge.csv"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn attack_6_held_out_rows_replaced_by_training_rows_are_refused() {
    let dir = tmp("held-out-swap");
    let csv = dir.join("data.csv");
    std::fs::copy("constraints/data/small.csv", &csv).unwrap();
    let shipped = std::fs::canonicalize("constraints/data/small.csv").unwrap();
    let s = spec(
        &dir,
        "run",
        &[(&shipped.display().to_string(), &csv.display().to_string())],
    );
    let out = dir.join("out");
    let o = train(&s, &out, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let ck = out.join("checkpoint.safetensors");
    let o = eval(&s, &ck);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    // The spec's split (seed 3, a quarter of 400 rows held out), and every held-out row
    // overwritten with a training row: the training rows are unchanged.
    let mut order: Vec<usize> = (0..400).collect();
    Rng::seed_from(3).shuffle(&mut order);
    let (held, kept) = order.split_at(100);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    for (&h, &t) in held.iter().zip(kept) {
        lines[1 + h] = lines[1 + t].clone();
    }
    std::fs::write(&csv, lines.join("\n") + "\n").unwrap();
    for o in [eval(&s, &ck), train(&s, &out, &["--resume"])] {
        assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
        assert!(stderr(&o).contains("data.held_out_rows"), "{}", stderr(&o));
    }
}
