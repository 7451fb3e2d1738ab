//! `Experiment::run`, the library's one run of a spec: the same files as `suffice train`,
//! the record it returns equal to the one it writes, resume and stop through options.

#![allow(clippy::unwrap_used)]

use crate::common::cli::{spec, stderr, tmp, train};
use std::path::Path;
use std::sync::atomic::AtomicBool;
use suffice::run::{RunOptions, Section};
use suffice::spec::{Experiment, Registry};

fn load(path: &Path) -> Experiment {
    Experiment::load(path, &Registry::default()).unwrap()
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A folder's `report.json` without what differs between two identical runs: the
/// folder's name and the wall-clock timings.
fn untimed(folder: &Path) -> serde_json::Value {
    let text = String::from_utf8(read(&folder.join("report.json"))).unwrap();
    let text = text.replace(&folder.display().to_string(), "<out>");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let report = v["report"].as_object_mut().unwrap();
    report.remove("seconds");
    report.remove("samples_per_second");
    v
}

#[test]
fn the_library_run_writes_what_suffice_train_writes() {
    let dir = tmp("run-same-files");
    // Validation with the best model kept, so every output is written.
    let s = spec(
        &dir,
        "run",
        &[("steps = 5", "steps = 30\nvalidation = { every = 10 }")],
    );
    let text = std::fs::read_to_string(&s).unwrap();
    assert!(text.contains("held_out"), "the small spec holds rows out");
    let (cli, lib) = (dir.join("cli"), dir.join("lib"));
    let o = train(&s, &cli, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let record = load(&s).run(RunOptions::default().out(&lib)).unwrap();
    for f in [
        "checkpoint.safetensors",
        "metrics.csv",
        "best.safetensors",
        "training.png",
    ] {
        assert_eq!(read(&cli.join(f)), read(&lib.join(f)), "{f}");
    }
    assert_eq!(untimed(&cli), untimed(&lib));
    // What the program reads is what the folder holds.
    assert_eq!(
        serde_json::to_string_pretty(&record.json())
            .unwrap()
            .as_bytes(),
        read(&lib.join("report.json"))
    );
    assert_eq!(record.text().as_bytes(), read(&lib.join("report.txt")));
    assert!(record.written && !record.resumed && !record.interrupted());
    assert_eq!(record.report.steps, 30);
    assert_eq!(record.history.records.len(), 30);
    assert_eq!(
        record.checkpoint.as_deref(),
        Some(lib.join("checkpoint.safetensors").as_path())
    );
    let held = record.held_out.as_ref().expect("held-out scores");
    assert!(held.rows > 0);
    // The model returned is the trained one: it scores on the held-out rows as recorded.
    let exp = load(&s);
    let (_, rows) = exp.load_checked().unwrap();
    let scored = exp
        .evaluate_new_rows(&record.model, &rows, &candle_core::Device::Cpu)
        .unwrap();
    assert_eq!(&scored, held);
}

#[test]
fn a_library_run_resumes_to_the_uninterrupted_runs_bytes() {
    let dir = tmp("run-resume");
    let short = spec(&dir, "short", &[("steps = 5", "steps = 20")]);
    let long = spec(&dir, "long", &[("steps = 5", "steps = 40")]);
    let (once, twice) = (dir.join("once"), dir.join("twice"));
    load(&long).run(RunOptions::default().out(&once)).unwrap();
    let first = load(&short).run(RunOptions::default().out(&twice)).unwrap();
    assert_eq!(first.report.steps, 20);
    // Resuming without a checkpoint's changed parts allowed is refused, naming the field.
    let changed = spec(
        &dir,
        "changed",
        &[
            ("steps = 5", "steps = 40"),
            ("batch_size = ", "batch_size = 1"),
        ],
    );
    let err = load(&changed)
        .run(RunOptions::default().out(&twice).resume(&[]))
        .unwrap_err()
        .to_string();
    assert!(err.contains("solver.batch_size"), "{err}");
    let resumed = load(&long)
        .run(RunOptions::default().out(&twice).resume(&[]))
        .unwrap();
    assert!(resumed.resumed);
    assert_eq!(resumed.report.steps, 40);
    assert_eq!(
        resumed.history.records.len(),
        40,
        "the log's steps before the checkpoint"
    );
    for f in ["checkpoint.safetensors", "metrics.csv"] {
        assert_eq!(read(&once.join(f)), read(&twice.join(f)), "{f}");
    }
    // A part allowed to change is let through.
    let device = load(&long)
        .run(RunOptions::default().out(&twice).resume(&[Section::Device]))
        .unwrap();
    assert!(device.resumed);
}

#[test]
fn a_stop_flag_ends_the_run_with_its_record_written() {
    let dir = tmp("run-stop");
    let s = spec(&dir, "run", &[("steps = 5", "steps = 1000")]);
    let out = dir.join("out");
    let stop = AtomicBool::new(true);
    let record = load(&s)
        .run(RunOptions::default().out(&out).stop_when(&stop))
        .unwrap();
    assert!(record.interrupted());
    assert!(record.report.steps < 1000);
    for f in ["checkpoint.safetensors", "report.json", "report.txt"] {
        assert!(out.join(f).is_file(), "{f}");
    }
    // A second run in the same folder while none holds it is fine; the record says fresh.
    let again = load(&s)
        .run(RunOptions::default().out(&out).stop_when(&stop))
        .unwrap();
    assert!(!again.resumed);
}

/// `constraints/small_csv.toml` with its rows given by the program (`kind = "given"`).
fn given_spec(dir: &Path) -> Experiment {
    let text = std::fs::read_to_string(spec(dir, "file", &[])).unwrap();
    let start = text.find("[data]").unwrap();
    let end = text.find("[model]").unwrap();
    let text = format!(
        "{}[data]\nkind = \"given\"\nheld_out = 0.25\n\n{}",
        &text[..start],
        &text[end..]
    );
    Experiment::parse(&text, &dir.join("given.toml"), &Registry::default()).unwrap()
}

#[test]
fn given_rows_train_as_the_file_and_are_gated_as_a_file_is() {
    let dir = tmp("run-given");
    let file = spec(&dir, "file", &[]);
    let rows = suffice::data::Dataset::from_csv(
        "constraints/data/small.csv",
        &suffice::data::Columns {
            state: vec!["s0".into(), "s1".into()],
            action: vec!["a0".into()],
            target: vec!["f0".into(), "f1".into()],
        },
    )
    .unwrap();
    let mut exp = given_spec(&dir);
    // Nothing given: refused, naming the data section.
    let err = exp
        .run(RunOptions::default().out(dir.join("none")))
        .unwrap_err();
    assert!(err.to_string().contains("none were given"), "{err}");
    exp.set_rows(rows.clone(), None).unwrap();
    exp.run(RunOptions::default().out(dir.join("given")))
        .unwrap();
    load(&file)
        .run(RunOptions::default().out(dir.join("file")))
        .unwrap();
    let ck = "checkpoint.safetensors";
    assert_eq!(
        read(&dir.join("given").join(ck)),
        read(&dir.join("file").join(ck))
    );
    // Rows for a spec that names its own data file are refused.
    let err = load(&file).set_rows(rows.clone(), None).unwrap_err();
    assert!(err.to_string().contains("names its own data"), "{err}");
    // Test rows of other widths are refused before training, not when scored at the end.
    let (s, a) = (
        rows.table(suffice::data::Block::State),
        rows.table(suffice::data::Block::Action),
    );
    let narrow = suffice::data::Dataset::new(
        s.clone(),
        a.clone(),
        suffice::data::Table::new(vec!["f0".into()], vec![0.5; rows.len()]).unwrap(),
    )
    .unwrap();
    let mut exp = given_spec(&dir);
    exp.set_rows(rows, Some(narrow)).unwrap();
    let out = dir.join("narrow");
    let err = exp
        .run(RunOptions::default().out(&out))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("data.test") && err.contains("target has 1 columns"),
        "{err}"
    );
    assert!(!out.join(ck).exists());
}

#[test]
fn a_finished_run_resumed_does_nothing_and_says_so() {
    let dir = tmp("run-finished");
    let edit = "steps = 3000\nvalidation = { every = 5, patience = 1 }";
    let s = spec(&dir, "run", &[("steps = 5", edit)]);
    let out = dir.join("out");
    let first = load(&s).run(RunOptions::default().out(&out)).unwrap();
    assert_eq!(first.report.stop, suffice::solver::StopReason::EarlyStopped);
    assert!(first.report.steps < 3000);
    let files = ["checkpoint.safetensors", "metrics.csv", "best.safetensors"];
    let before: Vec<Vec<u8>> = files.iter().map(|f| read(&out.join(f))).collect();
    for _ in 0..2 {
        let again = load(&s)
            .run(RunOptions::default().out(&out).resume(&[]))
            .unwrap();
        assert!(again.resumed);
        assert_eq!(again.report.steps, first.report.steps, "no step is taken");
        assert_eq!(again.report.stop, suffice::solver::StopReason::EarlyStopped);
        assert!(
            again
                .notes
                .iter()
                .any(|n| n.contains("nothing was trained")),
            "{:?}",
            again.notes
        );
        let after: Vec<Vec<u8>> = files.iter().map(|f| read(&out.join(f))).collect();
        assert_eq!(before, after, "the finished run's files are as they were");
    }
    // A raised limit extends it: training goes on from the checkpoint.
    let longer = spec(
        &dir,
        "longer",
        &[("steps = 5", &edit.replace("3000", "5000"))],
    );
    let extended = load(&longer)
        .run(RunOptions::default().out(&out).resume(&[]))
        .unwrap();
    assert!(extended.report.steps > first.report.steps);
    assert!(
        extended
            .notes
            .iter()
            .all(|n| !n.contains("nothing was trained"))
    );
}

/// `suffice train SPEC --set …` trains the spec with those values, as the library's
/// `load_with` reads it: a seed sweep without edited copies.
#[test]
fn the_command_line_sets_spec_values() {
    let dir = tmp("run-set");
    let s = spec(&dir, "run", &[]);
    let o = train(
        &s,
        &dir.join("cli"),
        &["--set", "solver.steps=7", "--set", "solver.seed=4"],
    );
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let overrides = [
        suffice::spec::parse_override("solver.steps=7").unwrap(),
        suffice::spec::parse_override("solver.seed=4").unwrap(),
    ];
    let exp = Experiment::load_with(&s, &Registry::default(), &overrides).unwrap();
    let record = exp.run(RunOptions::default().out(dir.join("lib"))).unwrap();
    assert_eq!(record.report.steps, 7);
    let ck = "checkpoint.safetensors";
    assert_eq!(
        read(&dir.join("cli").join(ck)),
        read(&dir.join("lib").join(ck))
    );
    // The seed is the spec's 3 otherwise: another checkpoint.
    let steps = [suffice::spec::parse_override("solver.steps=7").unwrap()];
    Experiment::load_with(&s, &Registry::default(), &steps)
        .unwrap()
        .run(RunOptions::default().out(dir.join("plain")))
        .unwrap();
    assert_ne!(
        read(&dir.join("plain").join(ck)),
        read(&dir.join("lib").join(ck))
    );
    let o = train(&s, &dir.join("bad"), &["--set", "solver.batch_size=0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("solver.batch_size"), "{}", stderr(&o));
}

#[test]
fn the_kept_model_is_scored_beside_the_last_and_said_to_be_which() {
    let dir = tmp("run-kept");
    let s = spec(
        &dir,
        "run",
        &[("steps = 5", "steps = 60\nvalidation = { every = 10 }")],
    );
    let out = dir.join("out");
    let record = load(&s).run(RunOptions::default().out(&out)).unwrap();
    let v = record.report.validation.as_ref().unwrap();
    let best = v.best.as_ref().unwrap();
    let kept = record
        .kept
        .as_ref()
        .expect("a feasible scoring keeps a model");
    assert_eq!(kept.step, best.step);
    assert_eq!(kept.file, out.join("best.safetensors"));
    // The kept model's held-out objective is the one validation recorded for it.
    assert_eq!(kept.held_out.objective(), best.objective);
    // The kept model, read back from its file by `eval`, scores the same.
    let o = crate::common::cli::suffice()
        .args(["--json", "eval"])
        .arg(&s)
        .arg("--checkpoint")
        .arg(&kept.file)
        .output()
        .unwrap();
    let e: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(e["data"], "held-out");
    assert_eq!(serde_json::json!(kept.held_out.terms), e["terms"]);
    let text = record.text();
    assert!(
        text.contains("held-out rows (100), the last model:"),
        "{text}"
    );
    assert!(
        text.contains(&format!(
            "the kept model (best.safetensors, step {})",
            best.step
        )),
        "{text}"
    );
    assert_eq!(record.json()["kept"]["step"], best.step);

    // A tolerance no scoring meets: no model kept, and a note says the scores are the last's.
    let tight = spec(
        &dir,
        "tight",
        &[
            ("steps = 5", "steps = 20\nvalidation = { every = 10 }"),
            ("epsilon = 0.05", "epsilon = 1e-9"),
        ],
    );
    let out = dir.join("tight-out");
    let record = load(&tight).run(RunOptions::default().out(&out)).unwrap();
    assert!(record.kept.is_none());
    assert!(!out.join("best.safetensors").exists());
    assert!(
        record
            .notes
            .iter()
            .any(|n| n.contains("no best model was written")),
        "{:?}",
        record.notes
    );
    assert!(!record.text().contains("the last model"));
}
