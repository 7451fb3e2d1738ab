//! Training against `ε − margin`: a fixed margin trains exactly as the tighter ε does
//! (the report still judges ε), `"auto"` sets the held-out bound's half-width at each
//! scoring and resumes to the same bytes, and bad margins are refused at their key.

#![allow(clippy::unwrap_used)]

use crate::common::cli::{spec, stderr, suffice, tmp};
use std::path::Path;
use suffice::run::RunOptions;
use suffice::spec::{Experiment, Registry};

fn load(path: &Path) -> Experiment {
    Experiment::load(path, &Registry::default()).unwrap()
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn a_fixed_margin_trains_as_the_tighter_epsilon_and_reports_the_users() {
    let dir = tmp("margin-fixed");
    // Binary fractions: ε − margin is exactly the tighter ε.
    let with = spec(
        &dir,
        "with",
        &[
            ("steps = 5", "steps = 40"),
            ("epsilon = 0.05", "epsilon = 0.0625\nmargin = 0.03125"),
        ],
    );
    let tight = spec(
        &dir,
        "tight",
        &[
            ("steps = 5", "steps = 40"),
            ("epsilon = 0.05", "epsilon = 0.03125"),
        ],
    );
    let (a, b) = (dir.join("a"), dir.join("b"));
    let ra = load(&with).run(RunOptions::default().out(&a)).unwrap();
    let rb = load(&tight).run(RunOptions::default().out(&b)).unwrap();
    assert_eq!(read(&a.join("metrics.csv")), read(&b.join("metrics.csv")));
    assert_eq!(
        ra.report.constraints[0].value,
        rb.report.constraints[0].value
    );
    assert_eq!(ra.report.constraints[0].epsilon, 0.0625);
    assert_eq!(
        ra.held_out.as_ref().unwrap().constraints()[0].epsilon,
        Some(0.0625)
    );
    assert!(
        ra.notes
            .iter()
            .any(|n| n.contains("trained against ε − margin = 0.0312500")),
        "{:?}",
        ra.notes
    );
    assert!(rb.notes.iter().all(|n| !n.contains("margin")));
}

#[test]
fn an_auto_margin_is_the_held_out_half_width_and_resumes_to_the_same_bytes() {
    let dir = tmp("margin-auto");
    let edit = |steps: u64| {
        (
            "steps = 5".to_string(),
            format!("steps = {steps}\nvalidation = {{ every = 10 }}"),
        )
    };
    let auto = ("epsilon = 0.05", "epsilon = 0.05\nmargin = \"auto\"");
    let (e60, e30) = (edit(60), edit(30));
    let long = spec(&dir, "long", &[(&e60.0, &e60.1), auto]);
    let short = spec(&dir, "short", &[(&e30.0, &e30.1), auto]);
    let once = dir.join("once");
    let r = load(&long).run(RunOptions::default().out(&once)).unwrap();
    let v = r.report.validation.as_ref().unwrap();
    let last = v.last.as_ref().unwrap();
    let units = last.constraints()[0].units.unwrap();
    let expected = suffice::problem::half_width(&units, 0.95).unwrap();
    assert!(expected > 0.0);
    // The second constraint has no margin.
    assert_eq!(v.margins, [expected, 0.0]);
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("held-out bound's half-width")),
        "{:?}",
        r.notes
    );
    // Stopped at 30 and resumed to 60: the margins come back with the checkpoint.
    let twice = dir.join("twice");
    load(&short).run(RunOptions::default().out(&twice)).unwrap();
    let resumed = load(&long)
        .run(RunOptions::default().out(&twice).resume(&[]))
        .unwrap();
    assert!(resumed.resumed);
    for f in ["metrics.csv", "checkpoint.safetensors"] {
        assert_eq!(read(&once.join(f)), read(&twice.join(f)), "{f}");
    }
}

#[test]
fn bad_margins_are_refused_at_their_key() {
    let dir = tmp("margin-bad");
    let cases = [
        ("margin = 0.05", "expected 0 ≤ margin < ε"),
        ("margin = -0.01", "expected 0 ≤ margin < ε"),
        ("margin = \"auto\"", "add `[solver.validation]`"),
    ];
    for (i, (line, message)) in cases.iter().enumerate() {
        let s = spec(
            &dir,
            &format!("bad{i}"),
            &[("epsilon = 0.05", &format!("epsilon = 0.05\n{line}"))],
        );
        let o = suffice().arg("check").arg(&s).output().unwrap();
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{line}: {err}");
        assert!(
            err.contains("problem.constraints[0].margin") && err.contains(message),
            "{line}: {err}"
        );
    }
    // A word other than "auto": located at its line, saying what is expected.
    let s = spec(
        &dir,
        "word",
        &[("epsilon = 0.05", "epsilon = 0.05\nmargin = \"automatic\"")],
    );
    let o = suffice().arg("check").arg(&s).output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("word.toml:29:") && err.contains("expected a number ≥ 0 below ε, or \"auto\""),
        "{err}"
    );
}
