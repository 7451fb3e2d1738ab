//! A scratch folder per fuzzing process: the readers under test take paths, so each input
//! is written to a file there first.

use std::path::PathBuf;

pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("suffice-fuzz-{name}-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    dir
}
