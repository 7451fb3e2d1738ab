//! Training on a data set larger than the memory a run may use: 20 M rows (8 inputs,
//! 4 targets: 960 MB) written row by row to a data set file, then trained in place
//! ([`RowFile`], keyed sampler order) and, beside it, the same rows loaded into memory
//! (what `Dataset` does, stored order), each in its own process so each peak RSS is its
//! own. Both with the defaults (batch 256, Adam 1e-3, the paper's MLP, one constraint).
//!
//! The same number of frames is also written as a LeRobot data set (episodes of 1000
//! frames, one Parquet file each), made into transitions a file at a time
//! ([`suffice::data::episodes::Transitions::lerobot_to_files`]) and trained in place.
//!
//! `cargo bench --bench out_of_core` (`-- --rows N --steps S` to change the size). It
//! prints one table and exits with an error if the in-place run's peak RSS is not below
//! a tenth of the data's size: the bound this benchmark checks. Where util-linux's
//! `prlimit` exists, the in-place run is also allowed only a quarter of the data's size
//! in address space, and the in-memory run is tried under the same limit (it fails).

use candle_core::Device;
use candle_nn::VarMap;
use std::time::Instant;
use suffice::data::{RowFile, RowWriter, Rows};
use suffice::prelude::*;

#[cfg(feature = "cli")]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

const STATE: usize = 6;
const ACTION: usize = 2;
const TARGET: usize = 4;

/// Peak resident memory of this process so far, in bytes (`VmHWM`).
fn peak_rss() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kib| kib * 1024)
}

/// Smooth dynamics-like rows: `f(s, a)` from a fixed random map of the inputs.
fn generate(path: &std::path::Path, rows: usize) -> Result<()> {
    let names = |p: &str, n: usize| (0..n).map(|j| format!("{p}{j}")).collect::<Vec<_>>();
    let mut w = RowWriter::create(
        path,
        names("s", STATE),
        names("a", ACTION),
        names("f", TARGET),
    )?;
    let mut rng = Rng::seed_from(1);
    let (mut s, mut a, mut f) = ([0f32; STATE], [0f32; ACTION], [0f32; TARGET]);
    for _ in 0..rows {
        for v in s.iter_mut().chain(a.iter_mut()) {
            *v = rng.uniform(-1.0, 1.0) as f32;
        }
        for (k, y) in f.iter_mut().enumerate() {
            *y = (s[k] * s[k + 1]).sin()
                + 0.3 * a[k % ACTION] * s[k + 2]
                + 0.01 * rng.normal() as f32;
        }
        w.push(&s, &a, &f)?;
    }
    w.finish().map(|_| ())
}

/// The time of the first and the last step (the run's start and end also scan the data:
/// the rate counts steps only).
#[derive(Default)]
struct Clock(Option<Instant>, Option<Instant>, u64);

impl Observer for Clock {
    fn observe(&mut self, r: &StepRecord) -> Result<()> {
        let now = Instant::now();
        self.0.get_or_insert(now);
        self.1 = Some(now);
        self.2 = r.step;
        Ok(())
    }
}

/// Trains `steps` steps on `rows` and evaluates on all of it; what a line of the table
/// needs.
fn train<D: Rows>(rows: D, steps: u64) -> Result<(f64, f64, f64)> {
    let vars = VarMap::new();
    let model = Mlp::seeded(
        &MlpConfig::paper(rows.dim(Block::Input), rows.dim(Block::Target)),
        &vars,
        "net",
        1,
        &Device::Cpu,
    )?;
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("error", ErrorNorm, everywhere(), 0.1)
        .build()?;
    let mut learning = ModelLearning::builder(problem, model, vars.all_vars(), rows)
        .batch_size(256)
        .seed(2)
        .build()?;
    let mut solver = PrimalDualConfig::default().build()?;
    let mut clock = Clock::default();
    Trainer::new(&mut learning, &mut solver)
        .max_steps(steps)
        .observe(&mut clock)
        .run()?;
    let (Some(first), Some(last)) = (clock.0, clock.1) else {
        return Err(Error::invalid("steps", "no step was taken"));
    };
    let rate = 256.0 * (steps - 1) as f64 / (last - first).as_secs_f64();
    let t = Instant::now();
    let (objective, _) = learning.evaluate_on(learning.data())?;
    let eval_s = t.elapsed().as_secs_f64();
    Ok((rate, eval_s, objective))
}

/// The same kind of rows as a LeRobot data set: episodes of 1000 frames, the state and
/// action lists of [`generate`]'s widths (the target is the change of state).
fn generate_lerobot(dir: &std::path::Path, frames: usize) -> Result<()> {
    let _ = std::fs::remove_dir_all(dir);
    // Written a thousand episodes at a time, so the generator's memory stays small too.
    let (per, block) = (1000usize, 1000usize);
    let mut rng = Rng::seed_from(3);
    let episodes = frames.div_ceil(per);
    let mut e0 = 0;
    while e0 < episodes {
        let e1 = (e0 + block).min(episodes);
        let (mut state, mut action, mut episode) = (vec![], vec![], vec![]);
        for e in e0..e1 {
            let mut s = [0f32; STATE];
            for v in &mut s {
                *v = rng.uniform(-1.0, 1.0) as f32;
            }
            for _ in 0..per.min(frames - e * per) {
                let a = [rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32];
                state.extend_from_slice(&s);
                action.extend_from_slice(&a);
                episode.push(e as i64);
                for (k, v) in s.iter_mut().enumerate() {
                    *v = (*v + 0.05 * a[k % ACTION]).clamp(-1.0, 1.0);
                }
            }
        }
        let frames = suffice::data::lerobot::Frames {
            state: &state,
            state_dim: STATE,
            action: &action,
            action_dim: ACTION,
            episode: &episode,
            fps: 50,
        };
        let part = dir.with_extension(format!("part{e0}"));
        suffice::data::lerobot::write(&part, &frames)?;
        merge(&part, dir)?;
        e0 = e1;
    }
    Ok(())
}

/// Moves the episode files of the data set `part` into `dir` and keeps a `meta/` that
/// counts them all.
fn merge(part: &std::path::Path, dir: &std::path::Path) -> Result<()> {
    let io = |e: std::io::Error| Error::io(part, e);
    for chunk in std::fs::read_dir(part.join("data")).map_err(io)? {
        let chunk = chunk.map_err(io)?.path();
        let to = dir.join("data").join(chunk.file_name().unwrap_or_default());
        std::fs::create_dir_all(&to).map_err(io)?;
        for f in std::fs::read_dir(&chunk).map_err(io)? {
            let f = f.map_err(io)?.path();
            std::fs::rename(&f, to.join(f.file_name().unwrap_or_default())).map_err(io)?;
        }
    }
    let info = std::fs::read_to_string(part.join("meta/info.json")).map_err(io)?;
    let count = |text: &str, key: &str| -> usize {
        text.split(&format!("\"{key}\": "))
            .nth(1)
            .and_then(|r| r.split(|c: char| !c.is_ascii_digit()).next())
            .and_then(|n| n.parse().ok())
            .unwrap_or(0)
    };
    let merged = match std::fs::read_to_string(dir.join("meta/info.json")) {
        Ok(old) => {
            let (e, f) = (count(&old, "total_episodes"), count(&old, "total_frames"));
            info.replacen(
                &format!("\"total_episodes\": {}", count(&info, "total_episodes")),
                &format!("\"total_episodes\": {}", e + count(&info, "total_episodes")),
                1,
            )
            .replacen(
                &format!("\"total_frames\": {}", count(&info, "total_frames")),
                &format!("\"total_frames\": {}", f + count(&info, "total_frames")),
                1,
            )
        }
        Err(_) => info,
    };
    std::fs::create_dir_all(dir.join("meta")).map_err(io)?;
    std::fs::write(dir.join("meta/info.json"), merged).map_err(io)?;
    std::fs::remove_dir_all(part).map_err(io)
}

/// Bytes of the files under `dir`.
fn folder_bytes(dir: &std::path::Path) -> u64 {
    std::fs::read_dir(dir).map_or(0, |entries| {
        entries
            .filter_map(|e| e.ok())
            .map(|e| match e.file_type() {
                Ok(t) if t.is_dir() => folder_bytes(&e.path()),
                _ => e.metadata().map_or(0, |m| m.len()),
            })
            .sum()
    })
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn child(phase: &str, path: &std::path::Path, rows: usize, steps: u64) -> Result<()> {
    let t = Instant::now();
    match phase {
        "generate" => {
            generate(path, rows)?;
            println!(
                "result generate {:.1} {}",
                t.elapsed().as_secs_f64(),
                peak_rss()
            );
        }
        "lerobot-generate" => {
            generate_lerobot(&path.with_extension("lerobot"), rows)?;
            println!(
                "result lerobot-generate {:.1} {}",
                t.elapsed().as_secs_f64(),
                peak_rss()
            );
        }
        "lerobot" => {
            let columns = suffice::data::episodes::EpisodeColumns {
                state: vec!["observation.state".into()],
                action: vec!["action".into()],
                episode: "episode_index".into(),
                order: Some("frame_index".into()),
                done: Some("next.done".into()),
            };
            let out = path.with_extension("transitions.safetensors");
            let w = suffice::data::episodes::Transitions::lerobot_to_files(
                path.with_extension("lerobot"),
                &columns,
                suffice::data::episodes::Label::Delta,
                1,
                &Ok,
                &out,
                None,
            )?;
            let convert_s = t.elapsed().as_secs_f64();
            let transitions = w.summary.transitions;
            let (rate, eval_s, objective) = train(w.train, steps)?;
            let _ = std::fs::remove_file(&out);
            println!(
                "result lerobot {convert_s:.1} {rate:.0} {eval_s:.2} {objective:.6} {} {transitions}",
                peak_rss()
            );
        }
        "disk" => {
            let file = RowFile::open(path)?;
            let open_s = t.elapsed().as_secs_f64();
            let (rate, eval_s, objective) = train(file, steps)?;
            println!(
                "result disk {open_s:.2} {rate:.0} {eval_s:.2} {objective:.6} {}",
                peak_rss()
            );
        }
        _ => {
            let data = RowFile::open(path)?.load()?;
            let open_s = t.elapsed().as_secs_f64();
            let (rate, eval_s, objective) = train(data, steps)?;
            println!(
                "result memory {open_s:.2} {rate:.0} {eval_s:.2} {objective:.6} {}",
                peak_rss()
            );
        }
    }
    Ok(())
}

/// Runs this program for one phase, under an address-space limit of `limit` bytes if
/// given (through util-linux's `prlimit`); the fields of its result line.
fn run_child(
    phase: &str,
    args: &[&str],
    limit: Option<u64>,
) -> std::result::Result<Vec<String>, String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut cmd = match limit {
        Some(bytes) => {
            let mut c = std::process::Command::new("prlimit");
            c.arg(format!("--as={bytes}")).arg(exe);
            c
        }
        None => std::process::Command::new(exe),
    };
    let out = cmd
        .arg("--phase")
        .arg(phase)
        .args(args)
        .output()
        .map_err(|e| e.to_string())?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    if !out.status.success() {
        return Err(format!(
            "{phase}: {}{}",
            text,
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    text.lines()
        .find(|l| l.starts_with("result "))
        .map(|l| l.split_whitespace().skip(2).map(str::to_string).collect())
        .ok_or_else(|| format!("{phase} printed no result: {text}"))
}

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let rows: usize = arg(&args, "--rows")
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000_000);
    let steps: u64 = arg(&args, "--steps")
        .and_then(|v| v.parse().ok())
        .unwrap_or(3000);
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/suffice/out_of_core");
    let path = dir.join(format!("rows_{rows}.safetensors"));
    if let Some(phase) = arg(&args, "--phase") {
        return match child(&phase, &path, rows, steps) {
            Ok(()) => std::process::ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                std::process::ExitCode::FAILURE
            }
        };
    }
    let (r, s) = (rows.to_string(), steps.to_string());
    // Episodes of 1000 frames: whole thousands, so the LeRobot run's files are alike.
    if rows < 1000 {
        eprintln!("error: --rows must be at least 1000");
        return std::process::ExitCode::FAILURE;
    }
    let pass = ["--rows", r.as_str(), "--steps", s.as_str()];
    // The in-place run may map a quarter of the data's size (address space, which bounds
    // resident memory too), where `prlimit` exists and that is at least 200 MB (below,
    // the threads' and allocator's reservations alone do not fit).
    let data_bytes = (rows * 4 * (STATE + ACTION + TARGET)) as u64;
    let limit = std::process::Command::new("prlimit")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success() && data_bytes / 4 >= 200_000_000)
        .then_some(data_bytes / 4);
    let run = || -> std::result::Result<_, String> {
        let generated = run_child("generate", &pass, None)?;
        let disk = run_child("disk", &pass, limit)?;
        let memory = run_child("memory", &pass, None)?;
        // The same rows loaded whole, under the same limit: expected to fail.
        let memory_limited = limit.map(|l| run_child("memory", &pass, Some(l)).is_ok());
        // The same number of frames as a LeRobot data set, made into transitions a
        // Parquet file at a time and trained in place, under the same limit.
        let lerobot_generated = run_child("lerobot-generate", &pass, None)?;
        let lerobot = run_child("lerobot", &pass, limit)?;
        Ok((
            generated,
            disk,
            memory,
            memory_limited,
            lerobot_generated,
            lerobot,
        ))
    };
    let clean = || {
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_dir_all(path.with_extension("lerobot"));
    };
    let (generated, disk, memory, memory_limited, lerobot_generated, lerobot) = match run() {
        Ok(v) => v,
        Err(e) => {
            clean();
            eprintln!("error: {e}");
            return std::process::ExitCode::FAILURE;
        }
    };
    let bytes = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
    let parquet_bytes = folder_bytes(&path.with_extension("lerobot"));
    clean();
    let mb = |v: &str| v.parse::<f64>().unwrap_or(f64::NAN) / 1e6;
    println!(
        "{rows} rows × {} columns: {:.0} MB on disk, written in {} s (peak RSS {:.0} MB)",
        STATE + ACTION + TARGET,
        bytes as f64 / 1e6,
        generated[0],
        mb(&generated[1])
    );
    println!(
        "| path | open / load s | train samples/s ({steps} steps, batch 256) | whole-data eval s | objective | peak RSS MB |"
    );
    println!("|---|---|---|---|---|---|");
    for (name, v) in [
        ("in place (RowFile, keyed order)", &disk),
        ("in memory (Dataset, stored order)", &memory),
        (
            "LeRobot → transitions a file at a time → in place",
            &lerobot,
        ),
    ] {
        println!(
            "| {name} | {} | {} | {} | {} | {:.0} |",
            v[0],
            v[1],
            v[2],
            v[3],
            mb(&v[4])
        );
    }
    let transitions: f64 = lerobot[5].parse().unwrap_or(f64::NAN);
    let transition_bytes = transitions * 4.0 * (2.0 * STATE as f64 + ACTION as f64);
    println!(
        "LeRobot data set: {rows} frames in {} episode files, {:.0} MB of Parquet, written in {} s (peak RSS {:.0} MB); its {transitions} transitions: {:.0} MB; the in-place run's peak RSS / that: {:.3}",
        rows.div_ceil(1000),
        parquet_bytes as f64 / 1e6,
        lerobot_generated[0],
        mb(&lerobot_generated[1]),
        transition_bytes / 1e6,
        lerobot[4].parse::<f64>().unwrap_or(f64::INFINITY) / transition_bytes
    );
    let ratio =
        disk[1].parse::<f64>().unwrap_or(f64::NAN) / memory[1].parse::<f64>().unwrap_or(f64::NAN);
    let rss = disk[4].parse::<f64>().unwrap_or(f64::INFINITY);
    println!(
        "in place / in memory, training samples/s: {ratio:.2}; in-place peak RSS / data size: {:.3}",
        rss / bytes as f64
    );
    match (limit, memory_limited) {
        (Some(l), Some(ok)) => println!(
            "address space allowed to the in-place run: {:.0} MB (a quarter of the data); the in-memory run under the same limit: {}",
            l as f64 / 1e6,
            if ok {
                "ran (the limit did not bind)"
            } else {
                "failed, as expected"
            }
        ),
        _ => println!("not limited (no prlimit here, or a quarter of the data under 200 MB)"),
    }
    let lerobot_rss = lerobot[4].parse::<f64>().unwrap_or(f64::INFINITY);
    if rss >= bytes as f64 / 10.0 || lerobot_rss >= transition_bytes / 10.0 {
        eprintln!("error: an in-place run's peak RSS is not below a tenth of its data");
        return std::process::ExitCode::FAILURE;
    }
    std::process::ExitCode::SUCCESS
}
