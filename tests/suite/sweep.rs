//! `suffice train --seed N` and `--seeds A..B`, through the built binary: the sweep's
//! folder, its per-seed records, and its table recomputed from them.

#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn suffice() -> Command {
    Command::new(env!("CARGO_BIN_EXE_suffice"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("suffice-sweep-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `small_csv.toml` at 10 steps, its data by absolute path, its runs under `dir`.
fn spec(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let data = std::fs::canonicalize("constraints/data/small.csv").unwrap();
    let text = std::fs::read_to_string("constraints/small_csv.toml")
        .unwrap()
        .replace("data/small.csv", &data.display().to_string())
        .replace("epochs = 20", "steps = 10")
        .replace("dir = \"../target/suffice/runs\"", "dir = \"runs\"");
    let s = dir.join("small.toml");
    std::fs::write(&s, text).unwrap();
    s
}

fn read(p: &Path) -> Vec<u8> {
    std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn a_seed_trains_into_its_own_folder_as_the_same_run_set_by_key() {
    let dir = tmp("seed");
    let s = spec(&dir);
    let o = suffice()
        .args(["--quiet", "train"])
        .arg(&s)
        .args(["--seed", "5"])
        .output()
        .unwrap();
    assert!(
        matches!(o.status.code(), Some(0 | 3)),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let seeded = dir.join("runs/small_csv-seed-5");
    let by_key = dir.join("by-key");
    let o = suffice()
        .args(["--quiet", "train"])
        .arg(&s)
        .args(["--set", "solver.seed=5", "--out"])
        .arg(&by_key)
        .output()
        .unwrap();
    assert!(matches!(o.status.code(), Some(0 | 3)));
    for f in ["checkpoint.safetensors", "metrics.csv"] {
        assert_eq!(read(&seeded.join(f)), read(&by_key.join(f)), "{f}");
    }
    // Another seed trains another model.
    let other = dir.join("other");
    suffice()
        .args(["--quiet", "train"])
        .arg(&s)
        .args(["--seed", "6", "--out"])
        .arg(&other)
        .output()
        .unwrap();
    assert_ne!(
        read(&seeded.join("metrics.csv")),
        read(&other.join("metrics.csv"))
    );
    // --seed and --seeds together are refused by the parser.
    let o = suffice()
        .arg("train")
        .arg(&s)
        .args(["--seed", "1", "--seeds", "0..2"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_sweep_writes_every_seeds_run_and_a_table_its_records_recompute() {
    let dir = tmp("seeds");
    let s = spec(&dir);
    let o = suffice()
        .args(["--json", "train"])
        .arg(&s)
        .args(["--seeds", "2..=4"])
        .output()
        .unwrap();
    assert!(
        matches!(o.status.code(), Some(0 | 3)),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let out = dir.join("runs/small_csv-seeds-2-4");
    assert_eq!(PathBuf::from(v["out"].as_str().unwrap()), out);
    let seeds: Vec<u64> = v["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["seed"].as_u64().unwrap())
        .collect();
    assert_eq!(seeds, [2, 3, 4]);
    for seed in 2..=4 {
        // Each seed's run is the run `--seed` would make.
        let one = dir.join(format!("one-{seed}"));
        suffice()
            .args(["--quiet", "train"])
            .arg(&s)
            .args(["--seed", &seed.to_string(), "--out"])
            .arg(&one)
            .output()
            .unwrap();
        let folder = out.join(format!("seed-{seed}"));
        assert_eq!(
            read(&folder.join("checkpoint.safetensors")),
            read(&one.join("checkpoint.safetensors"))
        );
    }
    // The table's held-out means and counts, recomputed from sweep.csv.
    let csv = String::from_utf8(read(&out.join("sweep.csv"))).unwrap();
    let rows: Vec<Vec<&str>> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.iter().filter(|r| r[1] == "held_out").count(), 3 * 3);
    for s in v["summary"].as_array().unwrap() {
        let (part, term) = (s["part"].as_str().unwrap(), s["term"].as_str().unwrap());
        let mine: Vec<&Vec<&str>> = rows
            .iter()
            .filter(|r| r[1] == part && r[2] == term)
            .collect();
        let values: Vec<f64> = mine.iter().map(|r| r[3].parse().unwrap()).collect();
        let mean = values.iter().sum::<f64>() / values.len() as f64;
        assert!(
            (mean - s["mean"].as_f64().unwrap()).abs() < 1e-12,
            "{part} {term}"
        );
        let sd = (values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / 2.0).sqrt();
        assert!((sd - s["sd"].as_f64().unwrap()).abs() < 1e-12);
        // t_{0.975} with 2 degrees of freedom is 4.302653.
        let lo = s["interval"][0].as_f64().unwrap();
        assert!((mean - lo - 4.302_653 * sd / 3f64.sqrt()).abs() < 1e-6);
        if part == "held_out" && term != "objective" {
            let met = mine.iter().filter(|r| r[5] == "met").count();
            let sure = mine
                .iter()
                .filter(|r| r[6] == "met_with_confidence")
                .count();
            assert_eq!(s["met"].as_u64(), Some(met as u64));
            assert_eq!(s["met_with_confidence"].as_u64(), Some(sure as u64));
        }
    }
    let table = String::from_utf8(read(&out.join("sweep.txt"))).unwrap();
    assert!(table.starts_with("3 seeds (2, 3, 4)"), "{table}");
    // Resumed, the finished runs stay as they are and the table is the same.
    let before = read(&out.join("sweep.csv"));
    let o = suffice()
        .args(["--quiet", "train"])
        .arg(&s)
        .args(["--seeds", "2..5", "--resume"])
        .output()
        .unwrap();
    assert!(
        matches!(o.status.code(), Some(0 | 3)),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(read(&out.join("sweep.csv")), before);
    // No seed in the range is an error of the parser.
    let o = suffice()
        .arg("train")
        .arg(&s)
        .args(["--seeds", "3..3"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("holds no seed"));
    let _ = std::fs::remove_dir_all(&dir);
}
