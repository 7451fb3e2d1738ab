//! One gate for every input: each reader a spec run opens (data files in every format, the
//! files inside data folders, LeRobot's metadata, the test rows, the spec, a checkpoint,
//! a run's log) is fed the same planted FIFO, link out and size bomb, by the binary
//! under an address-space cap (`prlimit --as`, the bound `docs/reliability.md` states),
//! and each is refused with the file named: no hang, no abort, no read past the cap.
//! The honest input of each reader passes under the same cap. A source scan keeps new
//! readers from opening files around `suffice::io`.

#![allow(clippy::unwrap_used)]

use crate::common::cli::{stderr, tmp};
use crate::common::tiny_parquet::{self, Claims};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// The address space `check` may take on an input of `S` bytes: 256 MiB + 16·S
/// (docs/reliability.md, "Memory").
fn cap(input_bytes: u64) -> u64 {
    (256 << 20) + 16 * input_bytes
}

/// `suffice ARGS` under `prlimit --as=cap`, killed (and failed) after 60 s.
fn capped(args: &[&str], input_bytes: u64) -> Output {
    let mut child = Command::new("prlimit")
        .arg(format!("--as={}", cap(input_bytes)))
        .arg(env!("CARGO_BIN_EXE_suffice"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("prlimit (util-linux)");
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("suffice {args:?} hung");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn mkfifo(path: &Path) {
    let _ = std::fs::remove_file(path);
    assert!(Command::new("mkfifo").arg(path).status().unwrap().success());
}

/// A sparse file of `bytes` zeros (a size bomb that costs no disk).
fn sparse(path: &Path, bytes: u64) {
    let _ = std::fs::remove_file(path);
    std::fs::File::create(path).unwrap().set_len(bytes).unwrap();
}

/// A spec of `kind` over `path` with episode columns where the kind needs them.
fn spec(dir: &Path, name: &str, data: &str) -> PathBuf {
    let text = format!(
        "name = \"{name}\"\n[data]\n{data}\n[model]\nhidden = [8]\n\
         [problem.objective]\nfunction = {{ kind = \"squared_error\" }}\n\
         [solver]\nprimal = {{ kind = \"adam\", lr = 1e-2 }}\nbatch_size = 16\nsteps = 3\n"
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}

const EPISODES: &str = "kind = \"episodes\"\nstate = [\"x\", \"v\"]\naction = [\"u\"]\n\
    episode = \"episode_index\"\norder = \"frame_index\"";

/// One reader: the spec line that points it at `file` (relative to the folder), the
/// file to plant things at, and whether that file lies inside a data folder (a link
/// out of it is refused as outside that folder, not the spec's).
struct Reader {
    name: &'static str,
    data: String,
    file: &'static str,
    in_folder: bool,
}

fn readers() -> Vec<Reader> {
    let top = |name, data: &str, file| Reader {
        name,
        data: data.to_string(),
        file,
        in_folder: false,
    };
    let csv = "kind = \"csv\"\npath = \"small.csv\"\nstate = [\"s0\", \"s1\"]\n\
               action = [\"a0\"]\ntarget = [\"f0\", \"f1\"]";
    let mut all = vec![
        top("csv", csv, "small.csv"),
        top(
            "safetensors",
            "kind = \"safetensors\"\npath = \"small.safetensors\"",
            "small.safetensors",
        ),
        top(
            "episodes_csv",
            &format!("{EPISODES}\npath = \"log.csv\""),
            "log.csv",
        ),
        top("npz", &format!("{EPISODES}\npath = \"log.npz\""), "log.npz"),
        Reader {
            name: "npy_folder",
            data: format!("{EPISODES}\npath = \"log_npy\""),
            file: "log_npy/x.npy",
            in_folder: true,
        },
        top(
            "test_rows",
            &format!("{EPISODES}\npath = \"log.csv\"\ntest = \"test.npz\""),
            "test.npz",
        ),
    ];
    if cfg!(feature = "parquet") {
        all.push(top(
            "parquet",
            &format!("{EPISODES}\npath = \"log.parquet\""),
            "log.parquet",
        ));
        let lerobot = "kind = \"episodes\"\npath = \"lerobot\"\nstate = [\"observation.state\"]\n\
                       action = [\"action\"]\nepisode = \"episode_index\"\norder = \"frame_index\"";
        for file in [
            "lerobot/data/chunk-000/episode_000003.parquet",
            "lerobot/meta/info.json",
        ] {
            all.push(Reader {
                name: "lerobot",
                data: lerobot.to_string(),
                file,
                in_folder: true,
            });
        }
    }
    all
}

/// Every input of `dir` honest: the shipped CSV, its safetensors, the episode logs in
/// every format and a Parquet file written by hand.
fn honest(dir: &Path) {
    std::fs::copy("constraints/data/small.csv", dir.join("small.csv")).unwrap();
    let cols = suffice::data::Columns::new(["s0", "s1"], ["a0"], ["f0", "f1"]);
    let d = suffice::data::Dataset::from_csv(dir.join("small.csv"), &cols).unwrap();
    std::fs::write(
        dir.join("small.safetensors"),
        d.to_safetensors(&Default::default()).unwrap(),
    )
    .unwrap();
    crate::episode_formats::write_logs(dir);
    std::fs::copy(dir.join("log.npz"), dir.join("test.npz")).unwrap();
    std::fs::write(dir.join("log.parquet"), log_parquet(Claims::default())).unwrap();
}

/// Three episodes of 5 frames with `x, v, u` as a Parquet file making `claims`.
fn log_parquet(claims: Claims) -> Vec<u8> {
    let n = 15;
    let col = |f: &dyn Fn(usize) -> f64| (0..n).map(f).collect::<Vec<f64>>();
    tiny_parquet::file(
        &[
            ("episode_index", col(&|i| (i / 5) as f64)),
            ("frame_index", col(&|i| (i % 5) as f64)),
            ("x", col(&|i| (i as f64 * 0.1).sin())),
            ("v", col(&|i| (i as f64 * 0.1).cos())),
            ("u", col(&|i| i as f64 * 0.01)),
        ],
        claims,
    )
}

/// A size bomb for the reader of `file`: a few bytes that declare far more.
fn bomb(file: &Path) -> Vec<u8> {
    let name = file.to_string_lossy();
    if name.ends_with(".npz") {
        // One stored member whose header says (10^12,).
        let dev = candle_core::Device::Cpu;
        let t = candle_core::Tensor::zeros(4, candle_core::DType::F32, &dev).unwrap();
        let npy = file.with_extension("npy");
        t.write_npy(&npy).unwrap();
        let member = declare_shape(std::fs::read(&npy).unwrap(), b"(4,)", b"(1000000000000,)");
        std::fs::remove_file(&npy).unwrap();
        let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
        let stored = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        zip.start_file("x.npy", stored).unwrap();
        std::io::Write::write_all(&mut zip, &member).unwrap();
        return zip.finish().unwrap().into_inner();
    }
    if name.ends_with(".npy") {
        let bytes = std::fs::read(file).unwrap();
        let shape = b"(360,)";
        return declare_shape(bytes, shape, b"(999999999999,)");
    }
    if name.ends_with(".parquet") {
        // Both lies at once: rows beyond memory and 2 GiB pages.
        return log_parquet(Claims {
            rows: Some(3_000_000_000),
            page_bytes: Some(i32::MAX),
        });
    }
    if name.ends_with(".safetensors") {
        // A header length of 2^40 bytes.
        let mut b = (1u64 << 40).to_le_bytes().to_vec();
        b.extend(b"{}");
        return b;
    }
    Vec::new() // text formats: a sparse file, planted by the caller
}

/// `bytes` of an `.npy` file with the shape text `from` replaced by `to`, the header
/// keeping its length (NumPy pads it with spaces before its newline).
fn declare_shape(mut bytes: Vec<u8>, from: &[u8], to: &[u8]) -> Vec<u8> {
    let at = bytes
        .windows(from.len())
        .position(|w| w == from)
        .expect("the shape in the header");
    let nl = at + bytes[at..].iter().position(|b| *b == b'\n').unwrap();
    let drop = to.len() - from.len();
    assert!(bytes[nl - drop..nl].iter().all(|b| *b == b' '), "room");
    bytes.drain(nl - drop..nl);
    bytes.splice(at..at + from.len(), to.iter().copied());
    bytes
}

fn refused(o: &Output, file: &Path, what: &str, why: &[&str]) {
    let e = stderr(o);
    // 1 for `check`, 2 for a command that read its spec and then refused an input.
    assert!(matches!(o.status.code(), Some(1 | 2)), "{what}: {e}");
    let name = file.file_name().unwrap().to_string_lossy();
    assert!(
        e.contains(name.as_ref()),
        "{what}: the file is not named: {e}"
    );
    assert!(why.iter().any(|w| e.contains(w)), "{what}: {e}");
}

#[test]
fn every_reader_refuses_a_fifo_a_link_out_and_a_size_bomb_under_the_memory_cap() {
    let dir = tmp("gate");
    let outside = tmp("gate-outside");
    honest(&dir);
    let pristine = tmp("gate-pristine");
    honest(&pristine);
    let mut checked = 0;
    for r in readers() {
        let spec = spec(&dir, r.name, &r.data);
        let args = ["check", spec.to_str().unwrap()];
        let file = dir.join(r.file);
        let restore = || std::fs::copy(pristine.join(r.file), &file).unwrap();
        let o = capped(&args, std::fs::metadata(&file).unwrap().len());
        assert_eq!(
            o.status.code(),
            Some(0),
            "{} honest: {}",
            r.name,
            stderr(&o)
        );
        mkfifo(&file);
        let o = capped(&args, 0);
        refused(&o, &file, r.name, &["not a regular file"]);
        std::fs::remove_file(&file).unwrap();
        let away = outside.join(file.file_name().unwrap());
        std::fs::copy(pristine.join(r.file), &away).unwrap();
        std::os::unix::fs::symlink(&away, &file).unwrap();
        let o = capped(&args, 0);
        let why = if r.in_folder {
            "outside the data folder"
        } else {
            "through a link"
        };
        refused(&o, &file, r.name, &[why]);
        std::fs::remove_file(&file).unwrap();
        restore();
        let b = bomb(&file);
        if b.is_empty() {
            sparse(&file, 1 << 30);
        } else {
            std::fs::write(&file, &b).unwrap();
        }
        let bytes = std::fs::metadata(&file).unwrap().len();
        let o = capped(&args, if b.is_empty() { 0 } else { bytes });
        refused(
            &o,
            &file,
            r.name,
            &[
                "NUL byte",
                "declares",
                "claims",
                "a header of",
                "more than the",
                "not a text file",
            ],
        );
        restore();
        checked += 1;
    }
    assert!(checked >= 6, "every reader ran");
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&outside).unwrap();
    std::fs::remove_dir_all(&pristine).unwrap();
}

/// The files of a run itself: the spec, a checkpoint given to `eval`, the log and the
/// checkpoint `--resume` reads back; and a horizon far past the log. Each refused with
/// its name under the same cap.
#[test]
fn the_spec_checkpoint_log_and_horizon_are_gated_too() {
    let dir = tmp("gate-run");
    honest(&dir);
    let csv = "kind = \"csv\"\npath = \"small.csv\"\nstate = [\"s0\", \"s1\"]\n\
               action = [\"a0\"]\ntarget = [\"f0\", \"f1\"]";
    let spec = spec(&dir, "run", csv);
    let out = dir.join("out");
    let o = capped(
        &[
            "--quiet",
            "train",
            spec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        0,
    );
    assert!(matches!(o.status.code(), Some(0 | 3)), "{}", stderr(&o));
    let checkpoint = out.join("checkpoint.safetensors");
    let kept = dir.join("kept.safetensors");
    std::fs::copy(&checkpoint, &kept).unwrap();
    // The spec: a FIFO, then a 1 GiB sparse file.
    let fifo = dir.join("fifo.toml");
    mkfifo(&fifo);
    refused(
        &capped(&["check", fifo.to_str().unwrap()], 0),
        &fifo,
        "spec",
        &["not a regular file"],
    );
    let huge = dir.join("huge.toml");
    sparse(&huge, 1 << 30);
    refused(
        &capped(&["check", huge.to_str().unwrap()], 0),
        &huge,
        "spec",
        &["more than the"],
    );
    // A checkpoint for `eval`: a FIFO, then a sparse 1 TiB file.
    let eval = |ck: &Path| {
        capped(
            &[
                "eval",
                spec.to_str().unwrap(),
                "--checkpoint",
                ck.to_str().unwrap(),
            ],
            0,
        )
    };
    mkfifo(&checkpoint);
    refused(
        &eval(&checkpoint),
        &checkpoint,
        "eval",
        &["not a regular file"],
    );
    sparse(&checkpoint, 1 << 40);
    refused(&eval(&checkpoint), &checkpoint, "eval", &["a header of"]);
    // What `--resume` reads back: the checkpoint and the log, each a FIFO and a bomb
    // (exit 2: a run that did not start).
    let resume = || {
        capped(
            &[
                "--quiet",
                "train",
                spec.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
                "--resume",
            ],
            0,
        )
    };
    let log = out.join("metrics.csv");
    let saved_log = dir.join("kept.csv");
    std::fs::copy(&log, &saved_log).unwrap();
    for (file, bombed) in [(&checkpoint, 1u64 << 40), (&log, 1 << 31)] {
        for plant in [0, 1] {
            for (from, to) in [(&kept, &checkpoint), (&saved_log, &log)] {
                let _ = std::fs::remove_file(to); // a FIFO there would block the copy
                std::fs::copy(from, to).unwrap();
            }
            if plant == 0 {
                mkfifo(file);
            } else {
                sparse(file, bombed);
            }
            let o = resume();
            let e = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{e}");
            let name = file.file_name().unwrap().to_string_lossy();
            assert!(e.contains(name.as_ref()), "{e}");
            assert!(
                [
                    "not a regular file",
                    "a FIFO",
                    "a header of",
                    "over",
                    "more than"
                ]
                .iter()
                .any(|w| e.contains(w)),
                "{e}"
            );
        }
    }
    // A horizon of 10^12 steps on a log of 360 frames.
    let far = spec_with(&dir, "far", "log.csv", "horizon = 1000000000000");
    let o = capped(&["check", far.to_str().unwrap()], 0);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("horizon"), "{}", stderr(&o));
    std::fs::remove_dir_all(&dir).unwrap();
}

fn spec_with(dir: &Path, name: &str, log: &str, extra: &str) -> PathBuf {
    spec(dir, name, &format!("{EPISODES}\npath = \"{log}\"\n{extra}"))
}

/// A 5-row Snappy file whose page headers each claim 2 GiB once decompressed: refused by
/// the page it names before anything is allocated for it (the `parquet` crate reserves a
/// page's claim first); the same rows with honest headers pass under the same cap.
#[cfg(feature = "parquet")]
#[test]
fn a_parquet_page_claiming_2_gib_is_refused_before_it_is_allocated() {
    let dir = tmp("gate-pages");
    let spec = spec_with(&dir, "pages", "log.parquet", "");
    let args = ["check", spec.to_str().unwrap()];
    let file = dir.join("log.parquet");
    std::fs::write(&file, log_parquet(Claims::default())).unwrap();
    let o = capped(&args, 0);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let lie = log_parquet(Claims {
        rows: None,
        page_bytes: Some(i32::MAX),
    });
    std::fs::write(&file, &lie).unwrap();
    let o = capped(&args, 0);
    refused(
        &o,
        &file,
        "pages",
        &["page 0's header claims 2147483647 bytes"],
    );
    assert!(
        stderr(&o).contains("row group 0, column `episode_index`"),
        "{}",
        stderr(&o)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Every call in `src/` and `python/src/` that opens or lists a path, outside the gate
/// (`src/io.rs`), is one of these, each with why it may: a new reader that opens its file
/// itself fails here and is sent to `suffice::io`.
const OPENERS_OUTSIDE_THE_GATE: &[(&str, &str, &str)] = &[
    (
        "src/data/npz.rs",
        "read_npy(",
        "candle's reader by path, after contained_in, check_regular and npy_size",
    ),
    (
        "src/data/npz.rs",
        "read_npz(",
        "candle's reader by path, after check_regular and npy_size",
    ),
    (
        "src/data/npz.rs",
        "read_dir(",
        "a folder's listing: every entry is contained and checked",
    ),
    (
        "src/data/lerobot.rs",
        "read_dir(",
        "a chunk folder's listing: every entry is contained and checked",
    ),
    (
        "src/data/row_file.rs",
        "File::open(",
        "its own temporary parts, written by this process",
    ),
];

#[test]
fn no_reader_opens_a_file_around_the_gate() {
    const OPENERS: &[&str] = &[
        "File::open(",
        "fs::read(",
        "fs::read_to_string(",
        "OpenOptions::new()",
        "read_npy(",
        "read_npz(",
        "read_dir(",
        "from_mmaped_safetensors(",
        "MmapedSafetensors::",
    ];
    let mut found = Vec::new();
    let mut stack = vec![PathBuf::from("src"), PathBuf::from("python/src")];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            let name = p.to_string_lossy().into_owned();
            if !name.ends_with(".rs") || name == "src/io.rs" {
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            // Test modules may open what they wrote.
            let code = text.split("#[cfg(test)]").next().unwrap_or("");
            for (i, line) in code.lines().enumerate() {
                let line = line.trim_start();
                if line.starts_with("//") {
                    continue;
                }
                for o in OPENERS {
                    let allowed = OPENERS_OUTSIDE_THE_GATE
                        .iter()
                        .any(|(f, call, _)| *f == name && call == o);
                    // `RowFile::open(` is not `File::open(`: the name must start there.
                    let called = line.match_indices(o).any(|(at, _)| {
                        !line[..at]
                            .chars()
                            .next_back()
                            .is_some_and(|c| c.is_alphanumeric() || c == '_')
                    });
                    if called && !allowed {
                        found.push(format!("{name}:{}: {o}", i + 1));
                    }
                }
            }
        }
    }
    assert!(
        found.is_empty(),
        "inputs opened around suffice::io (open_regular, read_bytes, read_text, \
         read_safetensors, contained_in): {found:#?}"
    );
}
