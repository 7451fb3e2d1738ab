//! The cart-pole spec through the user's registry: check, train, eval, and a run with
//! validation resumed to the same bytes.

#![allow(clippy::unwrap_used)]

use super::registry;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("suffice-custom-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn run(args: &[&str]) -> ExitCode {
    suffice::cli::run(
        registry(),
        std::iter::once("custom_model").chain(args.iter().copied()),
    )
}

fn code(c: ExitCode) -> String {
    format!("{c:?}")
}

/// The shipped spec, smaller: 2 000 rows, `steps` steps, in `dir`.
fn spec(dir: &Path, steps: u64, extra: &str) -> PathBuf {
    let text = std::fs::read_to_string("constraints/cartpole.toml")
        .unwrap()
        .replace("samples = 20000", "samples = 2000")
        .replace("samples = 5000", "samples = 500")
        .replace("epochs = 40", &format!("steps = {steps}"))
        .replace("validation = { every = 100, keep_best = true }", extra);
    let path = dir.join("cartpole.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn the_users_spec_checks_trains_and_evaluates_through_its_registry() {
    assert_eq!(
        code(run(&["check", "constraints/cartpole.toml"])),
        code(ExitCode::SUCCESS)
    );
    let dir = tmp("train");
    let s = spec(&dir, 60, "validation = { every = 20, keep_best = true }");
    let out = dir.join("out");
    let c = run(&[
        "--quiet",
        "train",
        s.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(matches!(
        code(c).as_str(),
        "ExitCode(unix_exit_status(0))" | "ExitCode(unix_exit_status(3))"
    ));
    let text = std::fs::read_to_string(out.join("report.txt")).unwrap();
    for part in [
        "held-out rows (200)",
        "test rows (500)",
        "`angle_weighted`",
        "`near_goal`",
        "validation  3 scorings",
    ] {
        assert!(text.contains(part), "{part}:\n{text}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(json["test"]["rows"], 500);
    assert_eq!(json["test"]["terms"][1]["name"], "near_goal");
    // The final and the best model both evaluate on the test rows.
    for ck in ["checkpoint.safetensors", "best.safetensors"] {
        let path = out.join(ck);
        if ck == "best.safetensors" && json["report"]["validation"]["kept"].is_null() {
            assert!(!path.exists());
            continue;
        }
        let c = run(&[
            "--quiet",
            "eval",
            s.to_str().unwrap(),
            "--checkpoint",
            path.to_str().unwrap(),
        ]);
        assert!(matches!(
            code(c).as_str(),
            "ExitCode(unix_exit_status(0))" | "ExitCode(unix_exit_status(3))"
        ));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_validated_run_resumed_ends_as_the_uninterrupted_one() {
    let dir = tmp("resume");
    let plan = "validation = { every = 10, patience = 3, keep_best = true }";
    let whole = dir.join("whole");
    let cut = dir.join("cut");
    let long = spec(&dir, 400, plan);
    let long = {
        let p = dir.join("long.toml");
        std::fs::rename(&long, &p).unwrap();
        p
    };
    let short = spec(&dir, 30, plan);
    let train = |s: &Path, out: &Path, more: &[&str]| {
        let mut args = vec![
            "--quiet",
            "train",
            s.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--checkpoint-every",
            "10",
        ];
        args.extend_from_slice(more);
        run(&args)
    };
    train(&long, &whole, &[]);
    train(&short, &cut, &[]);
    train(&long, &cut, &["--resume"]);
    let report = |o: &Path| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(o.join("report.json")).unwrap()).unwrap()
    };
    let (a, b) = (report(&whole), report(&cut));
    assert_eq!(
        a["report"]["validation"]["best"],
        b["report"]["validation"]["best"]
    );
    assert_eq!(
        a["report"]["validation"]["scorings"],
        b["report"]["validation"]["scorings"]
    );
    assert_eq!(a["report"]["steps"], b["report"]["steps"]);
    assert_eq!(a["report"]["stop"], b["report"]["stop"]);
    for f in ["checkpoint.safetensors", "best.safetensors"] {
        assert_eq!(
            std::fs::read(whole.join(f)).ok(),
            std::fs::read(cut.join(f)).ok(),
            "{f}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
