//! What `bash fuzz/run.sh` found, kept: each input made a reader panic before its fix
//! and is now refused with the file named.

#![allow(clippy::unwrap_used)]

use std::path::Path;
use suffice::data::episodes::{EpisodeColumns, Label, Transitions};

/// The error of `r`, which must be one.
fn refused<T>(r: suffice::Result<T>) -> String {
    match r {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    }
}

fn fixture(name: &str) -> std::path::PathBuf {
    Path::new("tests/fixtures/fuzz").join(name)
}

/// An `.npz` member whose header has `)` before `(` after `'shape'` (the `episodes`
/// target): the shape was sliced backwards.
#[test]
fn an_npy_header_with_its_parentheses_reversed_is_an_error() {
    let cols = EpisodeColumns {
        state: vec!["x".into()],
        action: vec!["u".into()],
        episode: "episode_index".into(),
        order: Some("frame_index".into()),
        done: None,
    };
    let path = fixture("shape_paren_first.npz");
    let e = refused(Transitions::from_path(&path, &cols, Label::Delta, 1));
    assert!(e.contains("shape_paren_first.npz"), "{e}");
}

/// A `metrics.csv` row of three values, step 2.5 (the `log` target): its multipliers were
/// read from past the row's end. Now a row of three values reads, without constraints,
/// and a step that is not a whole number is an error.
#[test]
fn a_log_row_without_constraints_reads_and_a_fractional_step_is_an_error() {
    let dir = crate::common::cli::tmp("fuzz-log");
    let log = dir.join("metrics.csv");
    std::fs::write(&log, "step,objective,lagrangian\n2,1,1\n").unwrap();
    let kept = suffice::solver::CsvLog::new(&log).resume_from(7).unwrap();
    assert_eq!(kept.records().len(), 1);
    assert!(kept.records()[0].lambda.is_empty());
    std::fs::copy(fixture("log_three_columns.csv"), &log).unwrap();
    let e = refused(suffice::solver::CsvLog::new(&log).resume_from(7));
    assert!(
        e.contains("metrics.csv") && e.contains("whole number"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A 141-byte `.npy` (version 2) whose 4-byte header length says 662 MB (the `episodes`
/// target, libFuzzer's 512 MB allocation cap): candle's reader allocated that before
/// reading a byte of it. Now refused by the length, alone or as an `.npz` member.
#[test]
fn an_npy_header_length_past_the_file_is_refused_before_allocation() {
    let dir = crate::common::cli::tmp("fuzz-npy");
    let folder = dir.join("log_npy");
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::copy(fixture("header_length_662mb.npy"), folder.join("x.npy")).unwrap();
    let cols = EpisodeColumns {
        state: vec!["x".into()],
        action: vec!["u".into()],
        episode: "episode_index".into(),
        order: None,
        done: None,
    };
    let e = refused(Transitions::from_path(&folder, &cols, Label::Delta, 1));
    assert!(
        e.contains("x.npy") && e.contains("662372482 bytes long"),
        "{e}"
    );
    let mut zip = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let stored =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zip.start_file("x.npy", stored).unwrap();
    std::io::Write::write_all(
        &mut zip,
        &std::fs::read(fixture("header_length_662mb.npy")).unwrap(),
    )
    .unwrap();
    let npz = dir.join("log.npz");
    std::fs::write(&npz, zip.finish().unwrap().into_inner()).unwrap();
    let e = refused(Transitions::from_path(&npz, &cols, Label::Delta, 1));
    assert!(e.contains("(x.npy)") && e.contains("bytes long"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
