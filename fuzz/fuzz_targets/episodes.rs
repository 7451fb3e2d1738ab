//! Any bytes as an episode log, in every format a path can name (CSV, `.npz`, one `.npy`
//! of a folder, one Parquet file, a LeRobot data set's `meta/info.json` and one chunk
//! file), give transitions or an error: never a panic, a hang or an allocation the file
//! does not back. The first byte picks the format.
#![no_main]

use libfuzzer_sys::fuzz_target;
use suffice::data::episodes::{EpisodeColumns, Label, Transitions};

mod common;

fn columns(state: &str, action: &str) -> EpisodeColumns {
    EpisodeColumns {
        state: vec![state.into()],
        action: vec![action.into()],
        episode: "episode_index".into(),
        order: Some("frame_index".into()),
        done: None,
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&pick, bytes)) = data.split_first() else {
        return;
    };
    let dir = common::scratch("episodes");
    let flat = columns("x", "u");
    let lerobot = columns("observation.state", "action");
    let (path, file, cols) = match pick % 6 {
        0 => (dir.join("log.csv"), dir.join("log.csv"), &flat),
        1 => (dir.join("log.npz"), dir.join("log.npz"), &flat),
        2 => (dir.join("npy"), dir.join("npy/x.npy"), &flat),
        3 => (dir.join("log.parquet"), dir.join("log.parquet"), &flat),
        4 => (dir.join("set"), dir.join("set/meta/info.json"), &lerobot),
        _ => (
            dir.join("set"),
            dir.join("set/data/chunk-000/episode_000000.parquet"),
            &lerobot,
        ),
    };
    if let Some(parent) = file.parent() {
        let _ = std::fs::create_dir_all(parent);
    }
    if pick % 6 >= 4 {
        // The other file of the set: the fixture's.
        let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/lerobot");
        let other = if pick % 6 == 4 {
            "data/chunk-000/episode_000000.parquet"
        } else {
            "meta/info.json"
        };
        let _ = std::fs::create_dir_all(dir.join("set/data/chunk-000"));
        let _ = std::fs::create_dir_all(dir.join("set/meta"));
        let _ = std::fs::copy(fixture.join(other), dir.join("set").join(other));
    }
    if std::fs::write(&file, bytes).is_ok() {
        let horizon = 1 + usize::from(pick / 6 % 4);
        let _ = Transitions::from_path(&path, cols, Label::Delta, horizon);
    }
});
