//! A region no row lies in, through the built binary: `check` refuses it when it read
//! every row and warns when it read only the first ones; `train` refuses it before the
//! first step, naming the spec's key.

#![allow(clippy::unwrap_used)]

use crate::common::cli::{spec, stderr, suffice, tmp, train};

/// No target's norm is below 1e-9 in small.csv: the constraint's region is empty.
const EMPTY: (&str, &str) = (
    "{ kind = \"norm_below\", block = \"target\", delta = 0.1 }",
    "{ kind = \"norm_below\", block = \"target\", delta = 1e-9 }",
);

#[test]
fn check_warns_on_the_first_rows_and_train_refuses_before_its_first_step() {
    let dir = tmp("empty-region");
    let s = spec(&dir, "empty", &[EMPTY]);
    let o = suffice().arg("check").arg(&s).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("warning") && stderr(&o).contains("`small_label_error`"),
        "{}",
        stderr(&o)
    );
    let out = dir.join("out");
    let o = train(&s, &out, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("`problem.constraints[0].region`")
            && err.contains("no training row (of 300) lies in the region of `small_label_error`"),
        "{err}"
    );
    assert!(!out.join("checkpoint.safetensors").exists());
    assert!(!out.join("metrics.csv").exists());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn check_refuses_a_region_empty_in_all_of_a_small_data_set() {
    let dir = tmp("empty-region-small");
    std::fs::create_dir_all(&dir).unwrap();
    // The first 40 rows: check reads them all.
    let text = std::fs::read_to_string("constraints/data/small.csv").unwrap();
    let head: Vec<&str> = text.lines().take(41).collect();
    let data = dir.join("forty.csv");
    std::fs::write(&data, head.join("\n") + "\n").unwrap();
    let s = spec(
        &dir,
        "small",
        &[EMPTY, ("held_out = 0.25", "held_out = 0.25")],
    );
    let o = suffice()
        .arg("check")
        .arg(&s)
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("`problem.constraints[0].region`: no row (of 40) lies in the region"),
        "{}",
        stderr(&o)
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A region around one training row: measured in training, empty in the held-out rows,
/// so validation could never find every constraint met; the run refuses to start.
#[test]
fn validation_over_a_region_no_held_out_row_lies_in_is_refused() {
    use suffice::data::Block;
    use suffice::spec::{Experiment, Registry, parse_override};
    let dir = tmp("empty-held-out");
    let s = spec(
        &dir,
        "v",
        &[("steps = 5", "steps = 20\nvalidation = { every = 5 }")],
    );
    let exp = Experiment::load(&s, &Registry::default()).unwrap();
    let (train_rows, _) = exp.load_checked().unwrap();
    let row = train_rows.table(Block::State).row(0).to_vec();
    let (lo, hi): (Vec<f64>, Vec<f64>) = row
        .iter()
        .map(|v| (f64::from(*v) - 1e-6, f64::from(*v) + 1e-6))
        .unzip();
    let region = format!(
        "problem.constraints[0].region={{ kind = \"box\", block = \"state\", lower = {lo:?}, upper = {hi:?} }}"
    );
    let exp = Experiment::load_with(
        &s,
        &Registry::default(),
        &[parse_override(&region).unwrap()],
    )
    .unwrap();
    let err = exp
        .run(suffice::run::RunOptions::default().out(dir.join("out")))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`problem.constraints[0].region`")
            && err.contains("no held-out row (of 100) lies in the region")
            && err.contains("validation could never"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
