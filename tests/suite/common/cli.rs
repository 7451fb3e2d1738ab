//! The built `suffice` binary on copies of the small shipped spec, for the command-line
//! tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn suffice() -> Command {
    Command::new(env!("CARGO_BIN_EXE_suffice"))
}

/// A fresh folder; the counter keeps two test modules' folders of one name apart (they
/// run in one process).
pub fn tmp(name: &str) -> PathBuf {
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let pid = std::process::id();
    let d = std::env::temp_dir().join(format!("suffice-attack-{pid}-{k}-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// `constraints/small_csv.toml` with its data named absolutely, `steps` steps, and edits.
pub fn spec(dir: &Path, name: &str, edits: &[(&str, &str)]) -> PathBuf {
    let data = std::fs::canonicalize("constraints/data/small.csv").unwrap();
    let mut text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace("data/small.csv", &data.display().to_string())
        .replace("epochs = 20", "steps = 5")
        // A copied spec keeps its outputs beside it (its own `../target` would leave).
        .replace("dir = \"../target/suffice/runs\"", "dir = \"runs\"");
    for (from, to) in edits {
        assert!(text.contains(from), "{from}");
        text = text.replace(from, to);
    }
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

pub fn train(spec: &Path, out: &Path, extra: &[&str]) -> Output {
    train_with(&mut suffice(), spec, out, extra)
}

/// `train` through a launcher (`mpirun … suffice`) or any command ending in the binary.
pub fn train_with(command: &mut Command, spec: &Path, out: &Path, extra: &[&str]) -> Output {
    command
        .args(["--quiet", "train"])
        .arg(spec)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

pub fn eval(spec: &Path, checkpoint: &Path) -> Output {
    suffice()
        .args(["--quiet", "eval"])
        .arg(spec)
        .arg("--checkpoint")
        .arg(checkpoint)
        .output()
        .unwrap()
}

/// A trained run of the small spec: (spec, output folder, checkpoint).
pub fn trained(name: &str) -> (PathBuf, PathBuf, PathBuf) {
    let dir = tmp(name);
    let s = spec(&dir, "run", &[]);
    let out = dir.join("out");
    let o = train(&s, &out, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let ck = out.join("checkpoint.safetensors");
    (s, out, ck)
}

/// `suffice --quiet CMD SPEC ARGS…` in this process, with the default registry; asserts
/// that it succeeded.
pub fn run_in_process(cmd: &str, spec: &Path, args: &[&str]) {
    let mut all = vec!["suffice", "--quiet", cmd, spec.to_str().unwrap()];
    all.extend_from_slice(args);
    let code = suffice::cli::run(suffice::spec::Registry::default(), all);
    assert_eq!(
        code,
        std::process::ExitCode::SUCCESS,
        "{cmd} {}",
        spec.display()
    );
}

/// `train SPEC --out OUT` in this process; the run's report.
pub fn train_in_process(spec: &Path, out: &Path) -> String {
    run_in_process("train", spec, &["--out", out.to_str().unwrap()]);
    std::fs::read_to_string(out.join("report.txt")).unwrap()
}
