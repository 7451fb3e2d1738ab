//! What data-parallel training costs (feature `mpi`). Run:
//! `cargo bench --bench collective --features mpi`; it launches itself under `mpirun`.
//!
//! - `mpirun -np 1`: the throughput bench's training step (8 → 128 → 128 → 3 PReLU MLP,
//!   MSE objective, one error-norm constraint, Adam) in one process, against the same step
//!   through `Mpi` at one rank, every reduction made; the two runs step in turn, batch 256
//!   and 4096. The ratio is the MPI path's overhead.
//! - `mpirun -np 1`, one thread: the step by batch, the compute term of docs/scaling.md's
//!   model of the speed-up.
//! - `mpirun -np 2` (one thread per rank): the same step with half the batch on each rank,
//!   next to the same halves trained apart at the same time (the difference is what
//!   sharing costs), and all-reduce times by message size: the model's latency and
//!   bandwidth.
//!
//! Rank 0 prints a table and writes `target/suffice/collective.json`.

use candle_core::Device;
use candle_nn::VarMap;
use std::sync::Arc;
use std::time::{Duration, Instant};
use suffice::collective::{Collective, Mpi, SingleProcess};
use suffice::prelude::*;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn data(rows: usize, seed: u64) -> Result<Dataset> {
    lab::train::uniform_data(rows, [3, 5, 3], seed)
}

type Run = (ModelLearning<Mlp>, PrimalDual);

/// The training run at global batch `batch` over `group`, ten steps in.
fn run(group: Arc<dyn Collective>, batch: usize) -> Result<Run> {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let cfg = MlpConfig {
        hidden: vec![128, 128],
        ..MlpConfig::paper(8, 3)
    };
    let net = Mlp::seeded(&cfg, &vm, "net", 1, &dev)?;
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("error", ErrorNorm, everywhere(), 0.1)
        .build()?;
    // By name: the same order of variables on every rank (`all_vars` is a hash map's).
    let mut learning = ModelLearning::from_varmap(problem, net, &vm, data(16_384, 2)?)?
        .batch_size(batch)
        .seed(3)
        .collective(group)
        .build()?;
    let mut solver = PrimalDualConfig::default().build()?;
    for _ in 0..10 {
        solver.step(&mut learning)?;
    }
    Ok((learning, solver))
}

/// Seconds per training step at global batch `batch` over `group`.
fn step_seconds(group: Arc<dyn Collective>, batch: usize, steps: u64) -> Result<f64> {
    let (mut learning, mut solver) = run(group.clone(), batch)?;
    // Every rank starts the clock together.
    group.sum_f64(&mut [0.0])?;
    let t = Instant::now();
    for _ in 0..steps {
        solver.step(&mut learning)?;
    }
    let mut s = [t.elapsed().as_secs_f64() / steps as f64];
    // The slowest rank's time is the step's.
    let mut all = vec![0.0; group.size()];
    all[group.rank()] = s[0];
    group.sum_f64(&mut all)?;
    s[0] = all.iter().copied().fold(0.0, f64::max);
    Ok(s[0])
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of one f32 all-reduce of `len` entries.
fn allreduce_seconds(group: &dyn Collective, len: usize, reps: usize) -> Result<f64> {
    let mut buf = vec![1.0f32; len];
    group.sum_f32(&mut buf)?;
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps {
        let t = Instant::now();
        group.sum_f32(&mut buf)?;
        times.push(t.elapsed().as_secs_f64());
    }
    Ok(median(times))
}

fn one_rank(mpi: Arc<Mpi>) -> Result<serde_json::Value> {
    let mut rows = Vec::new();
    for (batch, steps) in [(256usize, 300u64), (4096, 40)] {
        // Step by step in turn, each side first every other step: this machine's speed
        // drifts within seconds, and a step is short enough that both see the same.
        let (mut a, mut b) = (
            run(Arc::new(SingleProcess), batch)?,
            run(mpi.clone(), batch)?,
        );
        let (mut single, mut through) = (Vec::new(), Vec::new());
        let timed = |r: &mut Run| -> Result<f64> {
            let t = Instant::now();
            r.1.step(&mut r.0)?;
            Ok(t.elapsed().as_secs_f64())
        };
        for k in 0..steps * 10 {
            if k % 2 == 0 {
                single.push(timed(&mut a)?);
                through.push(timed(&mut b)?);
            } else {
                through.push(timed(&mut b)?);
                single.push(timed(&mut a)?);
            }
        }
        let total = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let (s, m) = (total(&single), total(&through));
        let ratio = m / s;
        // The spread: the same ratio over each tenth of the steps.
        let tenths: Vec<f64> = single
            .chunks(steps as usize)
            .zip(through.chunks(steps as usize))
            .map(|(x, y)| total(y) / total(x))
            .collect();
        let (lo, hi) = tenths
            .iter()
            .fold((f64::MAX, 0.0f64), |(l, h), &r| (l.min(r), h.max(r)));
        println!(
            "batch {batch:>5}: one process {:>8.1} µs/step, MPI at one rank {:>8.1} µs/step: \
             {ratio:.3}× ({} steps each in turn; over each tenth {lo:.3}–{hi:.3})",
            s * 1e6,
            m * 1e6,
            steps * 10,
        );
        rows.push(serde_json::json!({
            "batch": batch, "single_us": s * 1e6, "mpi_one_rank_us": m * 1e6, "ratio": ratio,
            "ratio_by_tenth": tenths,
        }));
    }
    Ok(serde_json::json!({ "one_rank": rows }))
}

/// One process's step by batch, at whatever threads the launch gave it: the compute
/// term of the speed-up model.
fn compute_curve() -> Result<serde_json::Value> {
    let mut rows = Vec::new();
    for batch in [64usize, 128, 256, 512, 1024, 2048, 4096] {
        let steps = (40_000 / batch).clamp(20, 400) as u64;
        let t = median(
            (0..3)
                .map(|_| step_seconds(Arc::new(SingleProcess), batch, steps))
                .collect::<Result<Vec<_>>>()?,
        );
        println!("batch {batch:>5}, one process: {:>8.1} µs/step", t * 1e6);
        rows.push(serde_json::json!({ "batch": batch, "us": t * 1e6 }));
    }
    Ok(serde_json::json!({ "compute": rows }))
}

fn two_ranks(mpi: Arc<Mpi>) -> Result<serde_json::Value> {
    let lead = mpi.rank() == 0;
    let mut steps_out = Vec::new();
    for (batch, steps) in [(256usize, 300u64), (4096, 40)] {
        // Interleaved: the ranks' step, and the same work with nothing shared (each rank
        // a process of its own on half the batch, both at once, as the cores are shared).
        let (mut together, mut apart) = (Vec::new(), Vec::new());
        for _ in 0..5 {
            together.push(step_seconds(mpi.clone(), batch, steps)?);
            let alone = step_seconds(Arc::new(SingleProcess), batch / 2, steps)?;
            let mut both = vec![0.0; 2];
            both[mpi.rank()] = alone;
            mpi.sum_f64(&mut both)?;
            apart.push(both[0].max(both[1]));
        }
        let (t, a) = (median(together), median(apart));
        if lead {
            println!(
                "batch {batch:>5} on 2 ranks ({} rows each, 1 thread each): {:>8.1} µs/step; \
                 the same halves with nothing shared: {:>8.1} µs/step; overhead {:>6.1} µs",
                batch / 2,
                t * 1e6,
                a * 1e6,
                (t - a) * 1e6
            );
        }
        steps_out.push(serde_json::json!({
            "batch": batch, "two_ranks_us": t * 1e6, "halves_apart_us": a * 1e6,
        }));
    }
    let mut sizes = Vec::new();
    for len in [1usize, 16, 256, 4096, 18_054, 65_536, 1 << 20] {
        let reps = if len >= 1 << 20 { 20 } else { 200 };
        let t = allreduce_seconds(&*mpi, len, reps)?;
        if lead {
            println!("all-reduce of {len:>8} f32 on 2 ranks: {:>9.1} µs", t * 1e6);
        }
        sizes.push(serde_json::json!({ "floats": len, "bytes": 4 * len, "us": t * 1e6 }));
    }
    Ok(serde_json::json!({ "two_ranks": steps_out, "allreduce": sizes }))
}

/// Runs this bench under `mpirun -np n`, `threads` per rank; rank 0's JSON line.
fn launch(n: usize, threads: Option<usize>, extra: &[&str]) -> Result<serde_json::Value> {
    let me = std::env::current_exe().map_err(|e| Error::io("<this bench>", e))?;
    let mut c = std::process::Command::new("mpirun");
    c.args([
        "--oversubscribe",
        "--bind-to",
        "none",
        "-np",
        &n.to_string(),
    ])
    .env("OMPI_ALLOW_RUN_AS_ROOT", "1")
    .env("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    .arg(&me)
    .arg("--ranks")
    .args(extra);
    if let Some(t) = threads {
        c.env("RAYON_NUM_THREADS", t.to_string());
    }
    let out = c
        .stderr(std::process::Stdio::inherit())
        .output()
        .map_err(|e| Error::io("mpirun", e))?;
    let text = String::from_utf8_lossy(&out.stdout);
    let mut json = None;
    for line in text.lines() {
        match line.strip_prefix("JSON ") {
            Some(j) => json = serde_json::from_str(j).ok(),
            None => println!("{line}"),
        }
    }
    match (out.status.success(), json) {
        (true, Some(j)) => Ok(j),
        _ => Err(Error::invalid(
            "mpirun",
            format!("the run failed: {}", out.status),
        )),
    }
}

fn main() -> Result<()> {
    if std::env::args().any(|a| a == "--ranks") {
        let mpi = Mpi::init(Duration::from_secs(120))?;
        let curve = std::env::args().any(|a| a == "--compute");
        let doc = match mpi.size() {
            1 if curve => compute_curve()?,
            1 => one_rank(mpi.clone())?,
            _ => two_ranks(mpi.clone())?,
        };
        if mpi.rank() == 0 {
            println!("JSON {doc}");
        }
        return Ok(());
    }
    println!("one rank against one process (the MPI path's overhead):");
    let one = launch(1, None, &[])?;
    println!("one process, one thread, by batch (the compute term of the model):");
    let curve = launch(1, Some(1), &["--compute"])?;
    println!("two ranks on this machine (correctness is the tests'; this is the cost):");
    let two = launch(2, Some(1), &[])?;
    let doc = serde_json::json!({ "one": one, "compute": curve, "two": two });
    let dir = std::path::Path::new("target/suffice");
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let path = dir.join("collective.json");
    std::fs::write(&path, doc.to_string()).map_err(|e| Error::io(&path, e))?;
    println!("written to {}", path.display());
    Ok(())
}
