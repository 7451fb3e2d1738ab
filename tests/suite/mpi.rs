//! Data-parallel training under `mpirun` (feature `mpi`): two ranks with half a batch each
//! against one process with the whole batch, for every kind of constraint; resume; a rank
//! that dies or hangs.
#![allow(clippy::unwrap_used)]

use crate::common::cli::{stderr, suffice, tmp, train_with as train};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::time::{Duration, Instant};

/// `mpirun -np N` of the built binary (root is allowed: CI runs as root).
fn mpirun(n: usize) -> Command {
    let mut c = Command::new("mpirun");
    c.args(["--oversubscribe", "-np", &n.to_string()])
        .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
        .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
        .arg(env!("CARGO_BIN_EXE_suffice"));
    c
}

/// The small CSV data beside a spec of every kind of term: with `joint`, an expectation,
/// an equality and a pointwise constraint under gradient ascent; else the conditional
/// estimator with an expectation and a rate constraint under the augmented Lagrangian
/// (a penalty that is not linear in the estimates).
fn spec(dir: &Path, joint: bool, steps: u64) -> PathBuf {
    std::fs::copy("constraints/data/small.csv", dir.join("small.csv")).unwrap();
    let second = if joint {
        r#"[[problem.constraints]]
name = "equality"
function = { kind = "huber", delta = 0.5 }
region = { kind = "box", block = "state", lower = [0.0, -1.0], upper = [1.0, 1.0] }
epsilon = 0.002
sense = "equal"

[[problem.pointwise]]
name = "pointwise"
function = { kind = "error_norm" }
region = { kind = "norm_below", block = "target", delta = 0.1 }
epsilon = 0.02
"#
    } else {
        r#"[[problem.constraints]]
name = "rate"
function = { kind = "error_norm" }
region = { kind = "norm_below", block = "target", delta = 0.1 }
rate = { threshold = 0.02, width = 0.01 }
epsilon = 0.05
"#
    };
    let (estimator, dual) = if joint {
        ("joint", r#"{ kind = "gradient_ascent", lr = 0.5 }"#)
    } else {
        (
            "conditional",
            r#"{ kind = "augmented_lagrangian", rho = 2.0 }"#,
        )
    };
    let text = format!(
        r#"name = "mpi"
[data]
kind = "csv"
path = "small.csv"
state = ["s0", "s1"]
action = ["a0"]
target = ["f0", "f1"]
held_out = 0.25

[model]
hidden = [32, 32]
activation = "prelu"

[problem]
estimator = "{estimator}"

[problem.objective]
function = {{ kind = "normalized_error" }}
region = {{ kind = "norm_at_least", block = "target", delta = 0.1 }}

[[problem.constraints]]
name = "expectation"
function = {{ kind = "error_norm" }}
region = {{ kind = "norm_below", block = "target", delta = 0.1 }}
epsilon = 0.01

{second}
[solver]
primal = {{ kind = "adam", lr = 3e-3 }}
dual = {dual}
pointwise_lr = 5.0
batch_size = 64
steps = {steps}
seed = 3

[outputs]
dir = "runs"
"#
    );
    let path = dir.join(if joint {
        "joint.toml"
    } else {
        "conditional.toml"
    });
    std::fs::write(&path, text).unwrap();
    path
}

/// A checkpoint's weights and pointwise multipliers by name, and its λ.
fn state(path: &Path) -> (BTreeMap<String, Vec<f64>>, Vec<f64>) {
    let bytes = std::fs::read(path).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let text = &meta.metadata().as_ref().unwrap()["suffice"];
    // The header's `lambda = [...]` line (its generator state is beyond toml's integers).
    let line = text.lines().find(|l| l.starts_with("lambda = [")).unwrap();
    let lambda = line["lambda = [".len()..line.len() - 1]
        .split(", ")
        .map(|v| v.parse().unwrap())
        .collect();
    let tensors = candle_core::safetensors::load_buffer(&bytes, &candle_core::Device::Cpu).unwrap();
    let values = tensors
        .into_iter()
        .filter(|(k, _)| !k.starts_with("__adam") && !k.starts_with("__sampler"))
        .map(|(k, t)| {
            let v = t
                .to_dtype(candle_core::DType::F64)
                .unwrap()
                .flatten_all()
                .unwrap();
            (k, v.to_vec1::<f64>().unwrap())
        })
        .collect();
    (values, lambda)
}

/// The largest `|a − b| / max(1, |a|)` over the weights, λ and the pointwise multipliers.
fn largest_difference(a: &Path, b: &Path) -> f64 {
    let ((wa, la), (wb, lb)) = (state(a), state(b));
    assert_eq!(wa.keys().collect::<Vec<_>>(), wb.keys().collect::<Vec<_>>());
    assert_eq!(la.len(), lb.len());
    let rel = |x: f64, y: f64| (x - y).abs() / x.abs().max(1.0);
    let mut worst = la
        .iter()
        .zip(&lb)
        .map(|(x, y)| rel(*x, *y))
        .fold(0.0, f64::max);
    for (k, x) in &wa {
        assert_eq!(x.len(), wb[k].len(), "{k}");
        worst = x
            .iter()
            .zip(&wb[k])
            .map(|(x, y)| rel(*x, *y))
            .fold(worst, f64::max);
    }
    worst
}

#[test]
fn two_ranks_with_half_a_batch_equal_one_process_for_every_kind_of_constraint() {
    for joint in [true, false] {
        let dir = tmp(if joint {
            "mpi-joint"
        } else {
            "mpi-conditional"
        });
        let s = spec(&dir, joint, 100);
        let (one, two) = (dir.join("one"), dir.join("two"));
        let o = train(&mut suffice(), &s, &one, &[]);
        assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
        let o = train(&mut mpirun(2), &s, &two, &[]);
        assert!(
            o.status.success() || o.status.code() == Some(3),
            "{}",
            stderr(&o)
        );
        let ck = "checkpoint.safetensors";
        let worst = largest_difference(&one.join(ck), &two.join(ck));
        eprintln!("joint {joint}: largest relative difference {worst:.3e}");
        assert!(
            worst <= 1e-6,
            "joint {joint}: the ranks' run is {worst:e} off"
        );
        // Not bit-equal either: the two runs really summed different partial sums.
        assert!(
            worst > 0.0,
            "joint {joint}: identical bits, so nothing was shared out"
        );
        // Rank 0 wrote the record, with the global batch's samples.
        let report = std::fs::read_to_string(two.join("report.json")).unwrap();
        assert!(report.contains("\"steps\": 100"), "{report}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// The processes of the run writing to `out` that MPI gave a rank, as `(rank, pid)`.
fn ranks(out: &Path) -> Vec<(usize, u32)> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let cmdline = std::fs::read(entry.path().join("cmdline")).unwrap_or_default();
        let environ = std::fs::read(entry.path().join("environ")).unwrap_or_default();
        let here = String::from_utf8_lossy(&cmdline).contains(&*out.to_string_lossy());
        let rank = environ
            .split(|&b| b == 0)
            .filter_map(|kv| std::str::from_utf8(kv).ok())
            .find_map(|kv| kv.strip_prefix("OMPI_COMM_WORLD_RANK="))
            .and_then(|r| r.parse().ok());
        if let (true, Some(rank)) = (here, rank) {
            found.push((rank, pid));
        }
    }
    found
}

/// Waits for `path` (at most a minute).
fn wait_for(path: &Path) {
    let start = Instant::now();
    while !path.exists() && start.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(path.exists(), "no {}", path.display());
}

/// The launcher's exit, within `limit` (else it is killed and the test fails).
fn ends_within(mut child: Child, limit: Duration) -> Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > limit {
            let _ = child.kill();
            panic!("the run did not end within {limit:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn signal(pid: u32, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &pid.to_string()])
        .status()
        .unwrap();
    assert!(ok.success(), "kill {sig} {pid}");
}

/// A long run of two ranks with a checkpoint every 20 steps, started in the background.
fn long_run(dir: &Path, out: &Path, extra: &[&str]) -> Child {
    let s = spec(dir, true, 1_000_000);
    mpirun(2)
        .args(["--quiet", "train"])
        .arg(&s)
        .arg("--out")
        .arg(out)
        .args(["--checkpoint-every", "20"])
        .args(extra)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

/// The checkpoint a broken run left loads: `suffice eval` reads it.
fn still_valid(dir: &Path, checkpoint: &Path) {
    let o = suffice()
        .args(["--quiet", "eval"])
        .arg(dir.join("joint.toml"))
        .arg("--checkpoint")
        .arg(checkpoint)
        .output()
        .unwrap();
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
}

#[test]
fn a_rank_that_hangs_or_dies_ends_the_run_with_an_error_and_the_checkpoint_stays_valid() {
    for (sig, name) in [("-STOP", "hangs"), ("-KILL", "dies")] {
        let dir = tmp(&format!("mpi-{name}"));
        let out = dir.join("out");
        let child = long_run(&dir, &out, &["--collective-timeout", "2"]);
        let ck = out.join("checkpoint.safetensors");
        wait_for(&ck);
        let pid = ranks(&out)
            .into_iter()
            .find_map(|(rank, pid)| (rank == 1).then_some(pid))
            .expect("rank 1's process");
        signal(pid, sig);
        let o = ends_within(child, Duration::from_secs(60));
        assert!(!o.status.success(), "a run with a {name} rank succeeded");
        if sig == "-STOP" {
            // The timeout on collectives named what failed.
            let err = stderr(&o);
            assert!(err.contains("across ranks failed"), "{err}");
        }
        still_valid(&dir, &ck);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[test]
fn a_stopped_run_resumes_bit_exact_on_as_many_ranks_and_is_refused_on_another_number() {
    let dir = tmp("mpi-resume");
    // Long enough that the signal lands before the end, even on a fast machine.
    let s = spec(&dir, true, 8_000);
    let (whole, stopped) = (dir.join("whole"), dir.join("stopped"));
    let every = ["--checkpoint-every", "20"];
    let o = train(&mut mpirun(2), &s, &whole, &every);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    // SIGTERM to the launcher reaches both ranks, perhaps at different steps: they stop
    // at the same one, write the checkpoint and the record.
    let child = mpirun(2)
        .args(["--quiet", "train"])
        .arg(&s)
        .arg("--out")
        .arg(&stopped)
        .args(every)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let ck = stopped.join("checkpoint.safetensors");
    wait_for(&ck);
    signal(child.id(), "-TERM");
    let o = ends_within(child, Duration::from_secs(60));
    assert!(!o.status.success(), "{}", stderr(&o));
    let report = std::fs::read_to_string(stopped.join("report.json")).unwrap();
    assert!(report.contains("\"stop\": \"interrupted\""), "{report}");
    let resume = [every.as_slice(), &["--resume"]].concat();
    let o = train(&mut mpirun(2), &s, &stopped, &resume);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    for f in ["checkpoint.safetensors", "metrics.csv"] {
        let (a, b) = (
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(stopped.join(f)).unwrap(),
        );
        assert!(a == b, "{f} differs after resume");
    }
    // One process may not take over a checkpoint of two ranks.
    let o = train(&mut suffice(), &s, &stopped, &["--resume"]);
    assert_eq!(o.status.code(), Some(2));
    let err = stderr(&o);
    assert!(
        err.contains("world_size") && err.contains("2 rank"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_standardised_model_trains_on_two_ranks_as_in_one_process() {
    // Every rank holds the training rows, so every rank takes the same statistics.
    let dir = tmp("mpi-standardize");
    let s = spec(&dir, true, 100);
    let text = std::fs::read_to_string(&s).unwrap();
    assert!(text.contains("[model]\n"), "{text}");
    std::fs::write(
        &s,
        text.replace("[model]\n", "[model]\nstandardize = true\n"),
    )
    .unwrap();
    let (one, two) = (dir.join("one"), dir.join("two"));
    let o = train(&mut suffice(), &s, &one, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let o = train(&mut mpirun(2), &s, &two, &[]);
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let ck = "checkpoint.safetensors";
    let ((a, _), (b, _)) = (state(&one.join(ck)), state(&two.join(ck)));
    let stats: Vec<&String> = a.keys().filter(|k| k.starts_with("standardize.")).collect();
    assert_eq!(stats.len(), 4, "{:?}", a.keys().collect::<Vec<_>>());
    for k in stats {
        assert_eq!(a[k], b[k], "{k}");
    }
    // The partial sums add in another order (f32 rounding); measured 1.5e-6 after 100
    // steps, a little above the unstandardised run's, as the network's inputs and
    // outputs are of order one here.
    let worst = largest_difference(&one.join(ck), &two.join(ck));
    assert!(worst <= 1e-5, "the ranks' run is {worst:e} off");
    assert!(worst > 0.0, "identical bits, so nothing was shared out");
    let _ = std::fs::remove_dir_all(&dir);
}
