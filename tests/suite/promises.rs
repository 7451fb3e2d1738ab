//! Issue #20, "every promise of a run holds": each defect reproduced, through the built
//! binary where a user meets it. Every test here failed before its fix.

#![allow(clippy::unwrap_used)]

use crate::common;

use common::Qp;
use common::cli::{eval, spec, stderr, suffice, tmp, train, trained};
use suffice::prelude::*;

/// `suffice eval` with its table on standard output.
fn loud_eval(spec: &std::path::Path, checkpoint: &std::path::Path) -> std::process::Output {
    suffice()
        .arg("eval")
        .arg(spec)
        .arg("--checkpoint")
        .arg(checkpoint)
        .output()
        .unwrap()
}

/// The small spec with a pointwise constraint `‖φ − f‖ ≤ epsilon` at every sample.
const POINTWISE: &str = "[[problem.pointwise]]\nname = \"tight\"\nfunction = { kind = \"error_norm\" }\nepsilon = 1e-9\n\n[solver]";

#[test]
fn a_pointwise_constraint_violated_everywhere_fails_train_and_eval() {
    let dir = tmp("pointwise-gate");
    let s = spec(&dir, "pw", &[("[solver]", POINTWISE)]);
    let out = dir.join("out");
    let o = train(&s, &out, &[]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let report = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(
        report.contains("pointwise  tight") && report.contains("NOT met"),
        "{report}"
    );
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["report"]["pointwise"][0]["satisfied"], false);

    let ck = out.join("checkpoint.safetensors");
    let o = suffice()
        .args(["--json", "eval"])
        .arg(&s)
        .arg("--checkpoint")
        .arg(&ck)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(doc["all_met"], false);
    let terms = doc["terms"].as_array().unwrap();
    let tight = terms.iter().find(|t| t["name"] == "tight").unwrap();
    assert_eq!(tight["kind"], "pointwise");
    assert_eq!(tight["verdict"], "not_met");
    assert!(tight["violated"].as_u64().unwrap() > 0);
    let text = loud_eval(&s, &ck);
    let printed = String::from_utf8_lossy(&text.stdout);
    assert!(
        printed.contains("tight") && printed.contains("at every sample"),
        "{printed}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_pointwise_constraint_takes_no_sense_dual_or_negative_epsilon() {
    let dir = tmp("pointwise-fields");
    for (name, edit, field) in [
        (
            "sense",
            "epsilon = 1e-9\nsense = \"equal\"",
            "problem.pointwise[0].sense",
        ),
        (
            "dual",
            "epsilon = 1e-9\ndual = { kind = \"gradient_ascent\", lr = 0.1 }",
            "problem.pointwise[0].dual",
        ),
        ("negative", "epsilon = -0.5", "problem.pointwise[0].epsilon"),
    ] {
        let text = POINTWISE.replace("epsilon = 1e-9", edit);
        let s = spec(&dir, name, &[("[solver]", &text)]);
        let o = suffice().arg("check").arg(&s).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{name}: {}", stderr(&o));
        assert!(stderr(&o).contains(field), "{name}: {}", stderr(&o));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn stacked_estimates_are_reported_and_judged() {
    // min ‖x − c‖² s.t. x₀ ≤ 0.2, −x₁ ≤ 0.5, 0.3 Σx ≤ 0.1 — all three stacked in one tensor.
    let mut qp = Qp::three_rows();
    qp.stacked = true;
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.05),
        dual: DualConfig::GradientAscent { lr: 0.3 },
        ..PrimalDualConfig::default()
    }
    .build()
    .unwrap();
    let report = Trainer::new(&mut qp, &mut pd).max_steps(3).run().unwrap();
    assert_eq!(report.constraints.len(), 3);
    let x = qp.x();
    let second = report.constraints[1].value;
    assert!((second + x[1]).abs() < 1e-12, "{second} vs {}", -x[1]);
}

#[test]
fn resume_refuses_changed_settings_and_data_naming_each_field() {
    let (s, out, _) = trained("resume-fields");
    let dir = out.parent().unwrap().to_path_buf();
    for (name, edits, field) in [
        (
            "lr",
            vec![("lr = 3e-3", "lr = 1e-3")],
            "`solver.primal.lr` is `0.001` here, `0.003` in the checkpoint",
        ),
        (
            "sgd",
            vec![("kind = \"adam\"", "kind = \"sgd\"")],
            "`solver.primal.kind` is `\"sgd\"` here, `\"adam\"` in the checkpoint",
        ),
        (
            "seed",
            vec![("seed = 3", "seed = 4")],
            "`split.seed` is `4` here, `3` in the checkpoint",
        ),
        (
            "atol",
            vec![("seed = 3", "seed = 3\nfeasibility = { atol = 1e-3 }")],
            "`solver.feasibility.atol` is `0.001` here, `0.000001` in the checkpoint",
        ),
    ] {
        let changed = spec(&dir, name, &edits);
        let o = train(&changed, &out, &["--resume"]);
        assert_eq!(o.status.code(), Some(2), "{name}: {}", stderr(&o));
        assert!(stderr(&o).contains(field), "{name}: {}", stderr(&o));
    }
    // The same rows with targets ×1000: the data's checksum differs.
    let csv = std::fs::read_to_string("constraints/data/small.csv").unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    let cols: Vec<&str> = header.split(',').collect();
    let mut scaled = format!("{header}\n");
    for line in lines.filter(|l| !l.is_empty()) {
        let row: Vec<String> = line
            .split(',')
            .zip(&cols)
            .map(|(v, c)| match c.starts_with('f') {
                true => (v.parse::<f64>().unwrap() * 1000.0).to_string(),
                false => v.to_string(),
            })
            .collect();
        scaled.push_str(&row.join(","));
        scaled.push('\n');
    }
    let data = dir.join("scaled.csv");
    std::fs::write(&data, scaled).unwrap();
    let o = train(&s, &out, &["--resume", "--data", data.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("`data.training_rows`"),
        "{}",
        stderr(&o)
    );
    // Asked for, a change goes through.
    let lr = spec(&dir, "lr", &[("lr = 3e-3", "lr = 1e-3")]);
    let o = train(&lr, &out, &["--resume", "--allow-changed", "solver"]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
}

#[test]
fn eval_calls_rows_held_out_only_when_the_run_held_them_out() {
    let (_, out, ck) = trained("held-out");
    let dir = out.parent().unwrap();
    let other = spec(dir, "seed4", &[("seed = 3", "seed = 4")]);
    let o = eval(&other, &ck);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("held-out rows are not the ones its run held out")
            && err.contains("`split.seed` is `4` here, `3` in the checkpoint"),
        "{err}"
    );
    // All of the data as training rows, but not this run's: not called its training rows.
    let all = spec(dir, "all", &[("held_out = 0.25", "held_out = 0.0")]);
    let o = loud_eval(&all, &ck);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let printed = String::from_utf8_lossy(&o.stdout);
    assert!(
        printed.contains("other (not the run's training data)"),
        "{printed}"
    );
}

#[test]
fn eval_labels_a_rate_constraint_by_its_indicator() {
    let dir = tmp("rate-label");
    let s = spec(
        &dir,
        "rate",
        &[(
            "epsilon = 0.05\n",
            "epsilon = 0.05\nrate = { threshold = 0.1, width = 0.05 }\n",
        )],
    );
    let out = dir.join("out");
    let o = train(&s, &out, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let o = suffice()
        .args(["--json", "eval"])
        .arg(&s)
        .arg("--checkpoint")
        .arg(out.join("checkpoint.safetensors"))
        .output()
        .unwrap();
    let doc: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let term = &doc["terms"][1];
    assert_eq!(term["name"], "small_label_error");
    let f = term["function"].as_str().unwrap();
    assert!(f.starts_with("1[") && !f.contains("hinge"), "{f}");
    let share = term["value"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&share), "{share}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_name_with_a_comma_and_quotes_survives_the_log_and_resume() {
    let dir = tmp("csv-name");
    let name = "small, \\\"label\\\" error";
    let edit = format!("name = \"{name}\"");
    let s = spec(&dir, "comma", &[("name = \"small_label_error\"", &edit)]);
    let out = dir.join("out");
    let o = train(&s, &out, &["--checkpoint-every", "2"]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let longer = spec(
        &dir,
        "comma",
        &[
            ("name = \"small_label_error\"", &edit),
            ("steps = 5", "steps = 8"),
        ],
    );
    let o = train(&longer, &out, &["--resume", "--checkpoint-every", "2"]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let mut rdr = csv::Reader::from_path(out.join("metrics.csv")).unwrap();
    let header = rdr.headers().unwrap().clone();
    assert_eq!(&header[3], "small, \"label\" error");
    let rows: Vec<csv::StringRecord> = rdr.records().map(|r| r.unwrap()).collect();
    assert_eq!(rows.len(), 8);
    assert!(rows.iter().all(|r| r.len() == header.len()));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_name_with_a_line_break_or_a_bidi_mark_is_refused() {
    let dir = tmp("bidi-name");
    for (label, name) in [("newline", "a\\nb"), ("bidi", "err\u{202e}or")] {
        let edit = format!("name = \"{name}\"");
        let s = spec(&dir, label, &[("name = \"small_label_error\"", &edit)]);
        let o = suffice().arg("check").arg(&s).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{label}: {}", stderr(&o));
        assert!(
            stderr(&o).contains("problem.constraints[0].name"),
            "{label}: {}",
            stderr(&o)
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn resuming_a_finished_infeasible_run_keeps_its_record() {
    let dir = tmp("finished");
    let s = spec(
        &dir,
        "tight",
        &[
            ("epsilon = 0.05", "epsilon = 1e-9"),
            ("steps = 5", "steps = 40"),
        ],
    );
    let out = dir.join("out");
    let o = train(&s, &out, &["--checkpoint-every", "10"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let report = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(
        report.contains("infeasible: `small_label_error`"),
        "{report}"
    );
    let plot = std::fs::read(out.join("training.png")).unwrap();
    let o = train(&s, &out, &["--resume", "--checkpoint-every", "10"]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    let again = std::fs::read_to_string(out.join("report.txt")).unwrap();
    // Equal but for the first line's wall time.
    let body = |t: &str| t.lines().skip(1).collect::<Vec<_>>().join("\n");
    assert_eq!(body(&again), body(&report));
    assert!(std::fs::read(out.join("training.png")).unwrap() == plot);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_resumed_run_diagnoses_the_second_half_of_the_whole_run() {
    // x₀ ≤ −1 and x₀ ≥ 1: infeasible, λ grows without end.
    let make = || {
        let qp = Qp::new(
            vec![0.0, 0.0],
            vec![vec![1.0, 0.0], vec![-1.0, 0.0]],
            vec![-1.0, -1.0],
            &[0.0, 0.0],
        );
        let pd = PrimalDualConfig {
            primal: PrimalConfig::sgd(0.05),
            dual: DualConfig::GradientAscent { lr: 0.1 },
            ..PrimalDualConfig::default()
        }
        .build()
        .unwrap();
        (qp, pd)
    };
    let (mut qp, mut pd) = make();
    let whole = Trainer::new(&mut qp, &mut pd).max_steps(40).run().unwrap();
    assert!(!whole.infeasible.is_empty());
    // The same run stopped at step 17, then resumed with its earlier records.
    let (mut qp, mut pd) = make();
    let mut first = History::default();
    Trainer::new(&mut qp, &mut pd)
        .max_steps(17)
        .observe(&mut first)
        .run()
        .unwrap();
    let resumed = Trainer::new(&mut qp, &mut pd)
        .max_steps(40)
        .earlier(first.records)
        .run()
        .unwrap();
    assert_eq!(resumed.infeasible, whole.infeasible);
    assert_eq!(resumed.constraints, whole.constraints);
}

/// A model whose output is a strided view (a narrow of a wider tensor).
struct Strided(Mlp);

impl candle_nn::Module for Strided {
    fn forward(&self, x: &candle_core::Tensor) -> candle_core::Result<candle_core::Tensor> {
        let y = self.0.forward(x)?;
        let w = y.dim(1)?;
        candle_core::Tensor::cat(&[&y, &y], 1)?.narrow(1, 0, w)
    }
}

#[test]
fn a_model_with_a_strided_output_trains_on_a_region() {
    let mut rng = Rng::seed_from(1);
    let rows: Vec<([f32; 1], [f32; 1], [f32; 2])> = (0..64)
        .map(|_| {
            let x = rng.uniform(-1.0, 1.0) as f32;
            ([x], [0.5], [x, 2.0 * x])
        })
        .collect();
    let (s, a, f): (Vec<_>, Vec<_>, Vec<_>) =
        rows.into_iter()
            .fold((vec![], vec![], vec![]), |mut acc, (s, a, f)| {
                acc.0.push(s);
                acc.1.push(a);
                acc.2.push(f);
                acc
            });
    let data = Dataset::from_rows(&s, &a, &f).unwrap();
    let k = norm_at_least(Block::Target, 0.5).unwrap();
    let problem = ConstrainedProblem::builder()
        .objective(ErrorNorm, k)
        .constraint("rest", ErrorNorm, k.not(), 0.5)
        .build()
        .unwrap();
    let vars = candle_nn::VarMap::new();
    let dev = candle_core::Device::Cpu;
    let net = Mlp::seeded(&MlpConfig::paper(2, 2), &vars, "net", 0, &dev).unwrap();
    let mut learning =
        ModelLearning::new(problem, Strided(net), vars.all_vars(), data, 16, 0, &dev).unwrap();
    let mut solver = PrimalDualConfig::default().build().unwrap();
    let report = Trainer::new(&mut learning, &mut solver)
        .max_steps(3)
        .run()
        .unwrap();
    assert!(report.objective.is_finite());
}

#[test]
fn an_unreachable_equality_is_not_told_to_loosen_its_tolerance() {
    // x₀ = 1 and x₀ = −1 at once.
    let mut qp = Qp::new(
        vec![0.0, 0.0],
        vec![vec![1.0, 0.0], vec![1.0, 0.0]],
        vec![1.0, -1.0],
        &[0.0, 0.0],
    )
    .with_equalities(&[0, 1]);
    let mut pd = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.05),
        dual: DualConfig::GradientAscent { lr: 0.1 },
        ..PrimalDualConfig::default()
    }
    .build()
    .unwrap();
    let report = Trainer::new(&mut qp, &mut pd).max_steps(60).run().unwrap();
    assert!(!report.infeasible.is_empty());
    for d in &report.infeasible {
        assert!(
            !d.suggestion.contains("loosen") && d.suggestion.contains("target"),
            "{}",
            d.suggestion
        );
    }
}

#[test]
fn a_planted_or_foreign_log_is_refused_on_resume() {
    let (s, out, _) = trained("planted-log");
    let log = out.join("metrics.csv");
    std::fs::write(&log, "step,objective,lagrangian,a,lambda_a\n1,0,0,0,0\n").unwrap();
    let o = train(&s, &out, &["--resume"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("1 constraint columns for a run with 2"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_file(&log).unwrap();
    let made = std::process::Command::new("mkfifo")
        .arg(&log)
        .status()
        .unwrap();
    assert!(made.success());
    let o = train(&s, &out, &["--resume"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("a FIFO"), "{}", stderr(&o));
}

#[test]
fn a_closed_pipe_or_a_full_disk_on_standard_output_is_not_a_panic() {
    let (s, _, ck) = trained("stdout");
    let mut child = suffice()
        .arg("eval")
        .arg(&s)
        .arg("--checkpoint")
        .arg(&ck)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // The reader goes away before anything is written (`eval … | head` at its end).
    drop(child.stdout.take());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(141), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    let full = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/full")
        .unwrap();
    let o = suffice()
        .arg("eval")
        .arg(&s)
        .arg("--checkpoint")
        .arg(&ck)
        .stdout(full)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("No space left"), "{}", stderr(&o));
}

#[test]
fn things_planted_in_the_output_folder_are_refused_before_training() {
    let (s, out, _) = trained("planted");
    let bad = |o: &std::process::Output, what: &str| {
        assert_eq!(o.status.code(), Some(2), "{}", stderr(o));
        assert!(stderr(o).contains(what), "{}", stderr(o));
    };
    // A link as the log the run reads back.
    let log = out.join("metrics.csv");
    std::fs::remove_file(&log).unwrap();
    std::os::unix::fs::symlink("/etc/hostname", &log).unwrap();
    bad(&train(&s, &out, &["--resume"]), "a link is in the place");
    std::fs::remove_file(&log).unwrap();
    // A folder where the checkpoint goes: found before 5 steps, not after.
    let ck = out.join("checkpoint.safetensors");
    std::fs::remove_file(&ck).unwrap();
    std::fs::create_dir(&ck).unwrap();
    std::fs::remove_file(out.join("report.txt")).unwrap();
    bad(&train(&s, &out, &[]), "a folder is in the place");
    assert!(!out.join("report.txt").exists());
    std::fs::remove_dir(&ck).unwrap();
    // A FIFO as the lock: refused, not waited on.
    let lock = out.join(".lock");
    std::fs::remove_file(&lock).unwrap();
    assert!(
        std::process::Command::new("mkfifo")
            .arg(&lock)
            .status()
            .unwrap()
            .success()
    );
    bad(&train(&s, &out, &[]), "a FIFO");
    std::fs::remove_file(&lock).unwrap();
    // A temporary that a killed writer left is removed at the next start.
    let stale = out.join(".report.txt.4242.0.000000001.tmp");
    std::fs::write(&stale, vec![0u8; 1 << 20]).unwrap();
    let o = train(&s, &out, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    assert!(!stale.exists());
}

#[test]
fn a_sparse_file_as_checkpoint_or_data_is_refused_by_its_first_bytes() {
    let (s, _, _) = trained("sparse-ck");
    let dir = s.parent().unwrap();
    let sparse = dir.join("sparse.safetensors");
    std::fs::File::create(&sparse)
        .unwrap()
        .set_len(1 << 40)
        .unwrap();
    // Refused after its 8-byte header length, not after reading 1 TiB.
    let o = eval(&s, &sparse);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("a header of 0 bytes"), "{}", stderr(&o));
    let err = Dataset::from_safetensors(&sparse).unwrap_err().to_string();
    assert!(err.contains("a header of 0 bytes"), "{err}");
}

#[test]
fn check_finds_what_train_and_eval_would_refuse() {
    let dir = tmp("check-all");
    let check = |name: &str, edits: &[(&str, &str)], field: &str| {
        let s = spec(&dir, name, edits);
        let o = suffice().arg("check").arg(&s).output().unwrap();
        assert_eq!(o.status.code(), Some(1), "{name}: {}", stderr(&o));
        assert!(stderr(&o).contains(field), "{name}: {}", stderr(&o));
    };
    // A held-out fraction that leaves no training row.
    check(
        "held",
        &[("held_out = 0.25", "held_out = 0.999")],
        "data.held_out",
    );
    // A test file without one of the target columns.
    let test = dir.join("test.csv");
    std::fs::write(&test, "s0,s1,a0,f0\n0.1,0.2,0.3,0.4\n").unwrap();
    let line = format!("held_out = 0.25\ntest = \"{}\"", test.display());
    check("test", &[("held_out = 0.25", &line)], "data.test");
    // A dual rule that cannot take an equality.
    check(
        "rule",
        &[(
            "epsilon = 1.0",
            "epsilon = 1.0\nsense = \"equal\"\ndual = { kind = \"resilient\", lr = 0.05, lr_u = 0.05, cost = { kind = \"quadratic\", alpha = 1.0 } }",
        )],
        "problem.constraints[1].sense",
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_run_stopped_by_a_signal_resumes_to_the_same_bytes() {
    let dir = tmp("signal");
    for attempt in 0..4u32 {
        let steps = 5000 * 4u64.pow(attempt);
        let s = spec(&dir, "long", &[("steps = 5", &format!("steps = {steps}"))]);
        let (cut, whole) = (dir.join("cut"), dir.join("whole"));
        let _ = std::fs::remove_dir_all(&cut);
        let child = suffice()
            .args(["--quiet", "train"])
            .arg(&s)
            .arg("--out")
            .arg(&cut)
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        std::thread::sleep(std::time::Duration::from_millis(400));
        let sent = std::process::Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap();
        assert!(sent.success());
        let o = child.wait_with_output().unwrap();
        if o.status.code() != Some(130) {
            // Finished before the signal came: try a longer run.
            assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
            continue;
        }
        assert!(stderr(&o).contains("interrupted at step"), "{}", stderr(&o));
        let report = std::fs::read_to_string(cut.join("report.txt")).unwrap();
        assert!(report.contains("Interrupted"), "{report}");
        let o = train(&s, &cut, &["--resume"]);
        assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
        let o = train(&s, &whole, &[]);
        assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
        for f in ["checkpoint.safetensors", "metrics.csv", "training.png"] {
            let (a, b) = (
                std::fs::read(cut.join(f)).unwrap(),
                std::fs::read(whole.join(f)).unwrap(),
            );
            assert!(a == b, "{f} differs");
        }
        // The reports differ only in the wall time and the rate.
        let body = |t: String| t.lines().skip(1).collect::<Vec<_>>().join("\n");
        let read = |d: &std::path::Path| std::fs::read_to_string(d.join("report.txt")).unwrap();
        assert_eq!(body(read(&cut)), body(read(&whole)));
        let json = |d: &std::path::Path| {
            let mut v: serde_json::Value =
                serde_json::from_slice(&std::fs::read(d.join("report.json")).unwrap()).unwrap();
            for k in ["seconds", "samples_per_second"] {
                v["report"][k] = serde_json::Value::Null;
            }
            v["out"] = serde_json::Value::Null;
            v
        };
        assert_eq!(json(&cut), json(&whole));
        std::fs::remove_dir_all(&dir).unwrap();
        return;
    }
    panic!("every run finished before the signal");
}

#[test]
fn links_out_of_the_spec_folder_do_not_count_as_inside() {
    let dir = tmp("links");
    let outside = tmp("links-outside");
    let secret = outside.join("secret.csv");
    std::fs::copy("constraints/data/small.csv", &secret).unwrap();
    std::os::unix::fs::symlink(&secret, dir.join("linked.csv")).unwrap();
    let real = std::fs::canonicalize("constraints/data/small.csv").unwrap();
    let real = real.display().to_string();
    let s = spec(&dir, "linked", &[(real.as_str(), "linked.csv")]);
    let o = suffice().arg("check").arg(&s).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("through a link"), "{}", stderr(&o));
    // The output folder as a link out: nothing is written there.
    let plain = spec(&dir, "plain", &[]);
    std::os::unix::fs::symlink(&outside, dir.join("runs")).unwrap();
    let o = suffice()
        .args(["--quiet", "train"])
        .arg(&plain)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("through a link"), "{}", stderr(&o));
    assert!(!outside.join("small_csv").exists());
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&outside).unwrap();
}
