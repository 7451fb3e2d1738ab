//! A validated run killed (`SIGKILL`) at any moment and resumed, again and again, ends
//! with the uninterrupted run's bytes, including kills after it stopped early; and once it
//! has ended, `--resume` trains nothing more.

#![allow(clippy::unwrap_used)]

use crate::common::cli::{stderr, suffice, tmp};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

/// The small CSV spec with validation every 20 steps, patience 3: it stops early
/// (at step 1280 here) well before its 4000-step limit.
fn validated_spec(dir: &Path) -> PathBuf {
    std::fs::copy("constraints/data/small.csv", dir.join("small.csv")).unwrap();
    let text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace("data/small.csv", "small.csv")
        .replace(
            "epochs = 20",
            "steps = 4000\nvalidation = { every = 20, patience = 3, keep_best = true }",
        )
        .replace("dir = \"../target/suffice/runs\"", "dir = \"runs\"");
    let path = dir.join("validated.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn run(spec: &Path, out: &Path) -> Command {
    let mut c = suffice();
    c.args(["--quiet", "train"])
        .arg(spec)
        .arg("--out")
        .arg(out)
        .args(["--checkpoint-every", "10", "--resume"]);
    c.stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    c
}

const COMPARED: [&str; 3] = ["checkpoint.safetensors", "best.safetensors", "metrics.csv"];

#[test]
fn a_validated_run_killed_at_any_moment_ends_as_the_uninterrupted_one() {
    let dir = tmp("kill-any");
    let spec = validated_spec(&dir);
    let (whole, killed) = (dir.join("whole"), dir.join("killed"));
    let started = Instant::now();
    let o = run(&spec, &whole).output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let length = started.elapsed();
    let report = std::fs::read_to_string(whole.join("report.txt")).unwrap();
    assert!(report.contains("EarlyStopped"), "{report}");
    // Each run killed 20–220 ms after its start (a fixed sequence), resumed, killed
    // again, until one ends by itself; then three more resumes of the ended run, killed
    // at the same moments if still running.
    let _ = length;
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let (mut kills, mut ended) = (0, None);
    for i in 0..60 {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        let at = Duration::from_millis(20 + state % 200);
        let mut child = run(&spec, &killed).spawn().unwrap();
        let t = Instant::now();
        while t.elapsed() < at && child.try_wait().unwrap().is_none() {
            std::thread::sleep(Duration::from_millis(2));
        }
        if let Some(status) = child.try_wait().unwrap() {
            let o = child.wait_with_output().unwrap();
            assert_eq!(status.code(), Some(0), "{}", stderr(&o));
            let first = *ended.get_or_insert(i);
            if i >= first + 3 {
                break;
            }
            continue;
        }
        child.kill().unwrap();
        let _ = child.wait();
        kills += 1;
    }
    assert!(
        kills >= 3 && ended.is_some(),
        "{kills} kills, ended: {ended:?}"
    );
    let ended_before_kill = ended.unwrap_or(0);
    eprintln!("kills {kills}, ended at try {ended_before_kill}");
    // Then to the end, and once more after it.
    for _ in 0..2 {
        let o = run(&spec, &killed).output().unwrap();
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    }
    for f in COMPARED {
        let (a, b) = (
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(killed.join(f)).unwrap(),
        );
        assert!(
            a == b,
            "{f} differs after {kills} kills (the run ended in try {ended_before_kill})"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
