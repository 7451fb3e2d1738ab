//! `check` and `train` name a constraint that starts orders of magnitude above its ε (a
//! matter of scale: ε and the dual step act in h's units), and stay quiet on the shipped
//! spec.

use crate::common::cli::{spec, stderr, suffice, tmp};

#[test]
fn check_warns_of_a_constraint_starting_far_above_its_epsilon() {
    let dir = tmp("scale");
    let quiet = spec(&dir, "quiet", &[]);
    let o = suffice().arg("check").arg(&quiet).output().expect("check");
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(!stderr(&o).contains("starts at"), "{}", stderr(&o));
    let tight = spec(&dir, "tight", &[("epsilon = 0.05", "epsilon = 1e-6")]);
    let o = suffice().arg("check").arg(&tight).output().expect("check");
    assert_eq!(
        o.status.code(),
        Some(0),
        "a warning, not an error: {}",
        stderr(&o)
    );
    let e = stderr(&o);
    assert!(
        e.contains("warning:")
            && e.contains("`small_label_error` starts at")
            && e.contains("its ε = 1e-6")
            && e.contains("The dual step and ε")
            && !e.contains("edge_huber"),
        "{e}"
    );
    let o = suffice()
        .args(["--json", "check"])
        .arg(&tight)
        .output()
        .expect("check");
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON");
    let far = &json[0]["far_above_epsilon"];
    assert_eq!(far[0]["name"], "small_label_error", "{json}");
    let (value, eps) = (far[0]["value"].as_f64(), far[0]["epsilon"].as_f64());
    assert!(
        value.is_some_and(|v| v > 100.0 * 1e-6) && eps == Some(1e-6),
        "{json}"
    );
    // `train` says the same before its first step, as a note of the run.
    let o = suffice()
        .arg("train")
        .arg(&tight)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .expect("train");
    assert!(
        stderr(&o).contains("note: on the first 64 training rows, `small_label_error` starts at"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).expect("cleanup");
}

#[test]
fn the_relative_dual_rule_needs_a_positive_epsilon_and_says_so_at_its_key() {
    let dir = tmp("relative");
    let dual = "dual = { kind = \"nu_pi\", lr = 0.05, ki = 1.0, kp = 0.5, nu = 0.5 }";
    let ok = spec(
        &dir,
        "ok",
        &[(dual, "dual = { kind = \"relative\", lr = 0.03 }")],
    );
    let o = suffice().arg("check").arg(&ok).output().expect("check");
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let zero = spec(
        &dir,
        "zero",
        &[
            (dual, "dual = { kind = \"relative\", lr = 0.03 }"),
            ("epsilon = 0.05", "epsilon = 0.0"),
        ],
    );
    let o = suffice().arg("check").arg(&zero).output().expect("check");
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        e.contains("problem.constraints[0].epsilon") && e.contains("units of ε"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).expect("cleanup");
}
