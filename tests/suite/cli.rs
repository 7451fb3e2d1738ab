//! The `suffice` command line, through the built binary.

#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::Command;

fn suffice() -> Command {
    Command::new(env!("CARGO_BIN_EXE_suffice"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("suffice-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn check_accepts_the_shipped_specs_and_rejects_a_bad_one() {
    // cartpole.toml names a user's model, function and generator: only the program that
    // registers them (examples/custom_model, tested there) takes it; this binary refuses
    // it at the key, naming what is registered.
    let user = PathBuf::from("constraints/cartpole.toml");
    let o = suffice().arg("check").arg(&user).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cartpole.toml:8:1: `data.generator`: no data generator named `cartpole` (registered: multiscale)"),
        "{err}"
    );
    // pendulum_episodes.toml names a base only examples/episodes registers (tested there):
    // refused here at its key.
    let episodes = PathBuf::from("constraints/pendulum_episodes.toml");
    let o = suffice().arg("check").arg(&episodes).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("`data.residual`: no analytic base named `faulty_pendulum`"),
        "{err}"
    );
    let specs: Vec<PathBuf> = std::fs::read_dir("constraints")
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml") && *p != user && *p != episodes)
        .collect();
    let out = suffice().arg("check").args(&specs).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter(|l| l.starts_with("ok"))
            .count(),
        specs.len()
    );

    let dir = tmp("bad");
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace("epsilon = 0.05", "epsilon = -1");
    std::fs::write(&bad, text).unwrap();
    let out = suffice()
        .args(["--json", "check"])
        .arg(&bad)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let msg = v[0]["error"].as_str().unwrap();
    assert!(
        msg.contains("bad.toml:") && msg.contains("problem.constraints[0].epsilon"),
        "{msg}"
    );
}

#[test]
fn train_writes_its_outputs_and_eval_reads_the_checkpoint() {
    let dir = tmp("train");
    let out = suffice()
        .args(["--quiet", "train", "constraints/small_csv.toml", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        matches!(out.status.code(), Some(0) | Some(3)),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.stdout.is_empty(),
        "--quiet printed {}",
        String::from_utf8_lossy(&out.stdout)
    );
    for f in [
        "checkpoint.safetensors",
        "metrics.csv",
        "report.json",
        "report.txt",
        "training.png",
    ] {
        assert!(
            dir.join(f).metadata().map(|m| m.len() > 0).unwrap_or(false),
            "{f} missing"
        );
    }
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("report.json")).unwrap()).unwrap();
    // 300 training rows in batches of 64, 20 epochs.
    assert_eq!(report["report"]["steps"], 100);
    assert_eq!(report["report"]["constraints"].as_array().unwrap().len(), 2);
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(metrics.lines().count(), 101);
    assert!(
        metrics.starts_with("step,objective,lagrangian,small_label_error,lambda_small_label_error")
    );

    let out = suffice()
        .args([
            "--json",
            "eval",
            "constraints/small_csv.toml",
            "--checkpoint",
        ])
        .arg(dir.join("checkpoint.safetensors"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["rows"], 100);
    let terms = v["terms"].as_array().unwrap();
    assert_eq!(terms.len(), 3);
    // The held-out constraint values equal what `train` reported for the held-out data.
    let held = report["held_out"]["terms"].as_array().unwrap();
    assert_eq!(held.len(), terms.len());
    for (h, t) in held.iter().zip(terms) {
        assert_eq!(h["name"], t["name"]);
        let (a, b) = (t["value"].as_f64().unwrap(), h["value"].as_f64().unwrap());
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
        // Each constraint's bound on new rows, the same from train and eval, above its
        // value; the objective has none.
        assert_eq!(h["certificate"], t["certificate"]);
        if h["kind"] == "objective" {
            assert!(h.get("certificate").is_none());
            continue;
        }
        let c = &h["certificate"];
        assert_eq!(c["level"], 0.95);
        assert_eq!(c["method"], "student_t");
        assert!(c["upper"].as_f64().unwrap() >= b, "{c}");
        let want = if c["upper"].as_f64().unwrap() <= h["epsilon"].as_f64().unwrap() {
            "met_with_confidence"
        } else if h["verdict"] == "met" {
            "met_on_these_rows_only"
        } else {
            "not_met"
        };
        assert_eq!(c["confidence"], want, "{h}");
    }
    let confident = held
        .iter()
        .skip(1)
        .all(|t| t["certificate"]["confidence"] == "met_with_confidence");
    assert_eq!(v["all_met_with_confidence"], confident);
    assert_eq!(report["held_out"]["all_met_with_confidence"], confident);
    // A confidence level outside (0, 1) is refused at its key.
    let bad = tmp("confidence");
    std::fs::create_dir_all(&bad).unwrap();
    let spec = bad.join("spec.toml");
    let text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace(
            "data/small.csv",
            &std::fs::canonicalize("constraints/data/small.csv")
                .unwrap()
                .display()
                .to_string(),
        )
        .replace(
            "estimator = \"joint\"",
            "estimator = \"joint\"\nconfidence = 1.5",
        );
    std::fs::write(&spec, text).unwrap();
    let o = suffice().arg("check").arg(&spec).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(err.contains("`problem.confidence`"), "{err}");
    let _ = std::fs::remove_dir_all(&bad);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_missing_data_file_is_an_error_not_a_panic() {
    let dir = tmp("missing");
    std::fs::create_dir_all(&dir).unwrap();
    let spec = dir.join("s.toml");
    let text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace("data/small.csv", "data/none.csv");
    std::fs::write(&spec, text).unwrap();
    let out = suffice()
        .arg("train")
        .arg(&spec)
        .arg("--out")
        .arg(dir.join("out"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("none.csv"), "{err}");
    // Without --out the copied spec's `../target/suffice/runs` would leave its folder.
    let out = suffice().arg("train").arg(&spec).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("`outputs.dir`"));
}

#[test]
fn a_killed_run_resumes_to_the_same_result() {
    let dir = tmp("kill");
    std::fs::create_dir_all(&dir).unwrap();
    let spec = dir.join("long.toml");
    let text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace(
            "data/small.csv",
            &std::fs::canonicalize("constraints/data/small.csv")
                .unwrap()
                .display()
                .to_string(),
        )
        .replace("epochs = 20", "steps = 3000");
    std::fs::write(&spec, text).unwrap();
    let (whole, killed) = (dir.join("whole"), dir.join("killed"));
    let run = |out: &PathBuf, resume: bool| {
        let mut c = suffice();
        c.args(["--quiet", "train"])
            .arg(&spec)
            .arg("--out")
            .arg(out)
            .args(["--checkpoint-every", "100"]);
        if resume {
            c.arg("--resume");
        }
        c
    };
    let status = run(&whole, false).status().unwrap();
    assert!(matches!(status.code(), Some(0) | Some(3)));

    let mut child = run(&killed, false).spawn().unwrap();
    let ck = killed.join("checkpoint.safetensors");
    let started = std::time::Instant::now();
    while !ck.exists() && started.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(ck.exists(), "no checkpoint before the kill");
    // No half-written file is ever left behind: only whole outputs or temporaries.
    let status = run(&killed, true).status().unwrap();
    assert!(matches!(status.code(), Some(0) | Some(3)));
    for f in ["checkpoint.safetensors", "metrics.csv", "training.png"] {
        let (a, b) = (
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(killed.join(f)).unwrap(),
        );
        assert!(a == b, "{f} differs after resume");
    }
    // The report too, but for its first line's wall time.
    let body = |d: &PathBuf| {
        let t = std::fs::read_to_string(d.join("report.txt")).unwrap();
        t.lines().skip(1).collect::<Vec<_>>().join("\n")
    };
    assert_eq!(body(&whole), body(&killed));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_gates_on_its_constraints_and_reads_the_specs_test_file() {
    let dir = tmp("gate");
    std::fs::create_dir_all(&dir).unwrap();
    let data = std::fs::canonicalize("constraints/data/small.csv").unwrap();
    // The last hundred rows as a separate test file.
    let text = std::fs::read_to_string(&data).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let test = dir.join("test.csv");
    std::fs::write(
        &test,
        format!("{}\n{}\n", lines[0], lines[301..].join("\n")),
    )
    .unwrap();
    let spec = |name: &str, epsilon: &str| {
        let s = dir.join(format!("{name}.toml"));
        let text = std::fs::read_to_string("constraints/small_csv.toml")
            .unwrap()
            .replace("data/small.csv", &data.display().to_string())
            .replace("held_out = 0.25", "held_out = 0.25\ntest = \"test.csv\"")
            .replace("epochs = 20", "steps = 20")
            .replace("epsilon = 0.05", epsilon);
        std::fs::write(&s, text).unwrap();
        s
    };
    let loose = spec("loose", "epsilon = 0.05");
    let out = dir.join("out");
    let o = suffice()
        .args(["--json", "train"])
        .arg(&loose)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(v["report"]["seconds"].as_f64().unwrap() > 0.0);
    assert!(v["report"]["samples_per_second"].as_f64().unwrap() > 0.0);
    let ck = out.join("checkpoint.safetensors");
    let eval = |s: &PathBuf| {
        suffice()
            .args(["--json", "eval"])
            .arg(s)
            .arg("--checkpoint")
            .arg(&ck)
            .output()
            .unwrap()
    };
    let o = eval(&loose);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        (v["data"].as_str(), v["rows"].as_u64()),
        (Some("test"), Some(100))
    );
    let met = v["all_met"].as_bool().unwrap();
    assert_eq!(o.status.code(), Some(if met { 0 } else { 3 }));
    // A tolerance no 20-step model meets: eval says so and exits 3.
    let o = eval(&spec("tight", "epsilon = 1e-9"));
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["terms"][1]["verdict"], "not_met");
    assert_eq!(v["all_met"], false);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn device_flags_are_checked_before_any_work() {
    // A name that is no device: clap's usage error (exit 2), naming the forms.
    let out = suffice()
        .args(["train", "constraints/small_csv.toml", "--device", "tpu"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cuda:N"));
    if cfg!(feature = "cuda") {
        return;
    }
    // A device this build lacks: an error that names the feature, and nothing written.
    let dir = tmp("device");
    let out = suffice()
        .args([
            "train",
            "constraints/small_csv.toml",
            "--device",
            "cuda:0",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--device") && err.contains("`cuda` feature"),
        "{err}"
    );
    assert!(
        !dir.exists(),
        "the output folder was made before the device was opened"
    );
    let out = suffice()
        .args([
            "--quiet",
            "train",
            "constraints/small_csv.toml",
            "--device",
            "cpu",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(matches!(out.status.code(), Some(0) | Some(3)));
    assert!(dir.join("checkpoint.safetensors").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
