//! LeRobot data sets (feature `parquet`): a data set written by pyarrow (the committed
//! fixture, made by `tests/fixtures/make_lerobot.py`) reads as the same frames in CSV;
//! episode boundaries are never crossed; every malformed part gets an error that names
//! the file, the column and the row.

#![cfg(feature = "parquet")]
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use suffice::data::episodes::{EpisodeColumns, Label, Transitions};
use suffice::data::lerobot;
use suffice::prelude::*;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

fn columns(state: &str, action: &str) -> EpisodeColumns {
    EpisodeColumns {
        state: vec![state.into()],
        action: vec![action.into()],
        episode: "episode_index".into(),
        order: Some("frame_index".into()),
        done: Some("next.done".into()),
    }
}

fn lerobot_columns() -> EpisodeColumns {
    columns("observation.state", "action")
}

fn values(d: &Dataset, b: Block) -> Vec<f32> {
    let t = d.table(b);
    (0..d.len()).flat_map(|i| t.row(i).to_vec()).collect()
}

#[test]
fn a_data_set_written_by_pyarrow_reads_as_its_csv() {
    let dir = fixture();
    let csv_cols = EpisodeColumns {
        state: vec!["s0".into(), "s1".into()],
        action: vec!["u".into()],
        ..lerobot_columns()
    };
    for label in [Label::Delta, Label::NextState] {
        let a = Transitions::from_path(dir.join("lerobot"), &lerobot_columns(), label, 1).unwrap();
        let b =
            Transitions::from_path(dir.join("lerobot_frames.csv"), &csv_cols, label, 1).unwrap();
        assert_eq!(a.summary, b.summary);
        assert_eq!(a.episode_of, b.episode_of);
        for block in [Block::State, Block::Action, Block::Target] {
            let (x, y) = (values(&a.data, block), values(&b.data, block));
            assert!(
                x.len() == y.len() && x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits())
            );
        }
        assert_eq!(
            a.data.table(Block::State).names(),
            ["observation.state[0]", "observation.state[1]"]
        );
        assert_eq!(a.data.table(Block::Action).names(), ["action"]);
    }
    // 5 + 4 + 6 frames in 3 episodes (one list column each way pyarrow stores it).
    let t = Transitions::from_lerobot(dir.join("lerobot"), &lerobot_columns(), Label::Delta, 1)
        .unwrap();
    assert_eq!(
        (t.summary.episodes, t.summary.rows, t.summary.transitions),
        (3, 15, 12)
    );
}

#[test]
fn no_transition_crosses_an_episode_boundary() {
    // The fixture's first state entry is (8 e + k) / 8 for frame k of episode e.
    for horizon in 1..=3 {
        let t = Transitions::from_lerobot(
            fixture().join("lerobot"),
            &lerobot_columns(),
            Label::NextState,
            horizon,
        )
        .unwrap();
        let (s, f) = (t.data.table(Block::State), t.data.table(Block::Target));
        for i in 0..t.data.len() {
            let (now, then) = (s.row(i)[0] * 8.0, f.row(i)[0] * 8.0);
            assert_eq!(then - now, horizon as f32, "row {i}");
            assert_eq!((now / 8.0).floor(), (then / 8.0).floor(), "row {i}");
        }
        // Every episode loses its last `horizon` frames, nothing else.
        assert_eq!(t.summary.transitions, 15 - 3 * horizon);
        assert_eq!(t.summary.at_episode_end, 3 * horizon);
    }
}

/// A copy of the fixture in a fresh folder, to damage.
fn copy(name: &str) -> PathBuf {
    let to = std::env::temp_dir().join(format!("suffice-lerobot-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&to);
    let from = fixture().join("lerobot");
    for sub in ["meta", "data/chunk-000"] {
        std::fs::create_dir_all(to.join(sub)).unwrap();
        for f in std::fs::read_dir(from.join(sub)).unwrap() {
            let f = f.unwrap().path();
            std::fs::copy(&f, to.join(sub).join(f.file_name().unwrap())).unwrap();
        }
    }
    to
}

fn error(dir: &Path, c: &EpisodeColumns) -> String {
    Transitions::from_path(dir, c, Label::Delta, 1)
        .unwrap_err()
        .to_string()
}

fn edit_info(dir: &Path, from: &str, to: &str) {
    let p = dir.join("meta/info.json");
    let s = std::fs::read_to_string(&p).unwrap();
    assert!(s.contains(from), "{from}");
    std::fs::write(&p, s.replacen(from, to, 1)).unwrap();
}

#[test]
fn malformed_data_sets_get_located_errors() {
    let c = lerobot_columns();
    // A column info.json does not declare: the features it has.
    let dir = copy("feature");
    let e = error(&dir, &columns("observation.velocity", "action"));
    assert!(
        e.contains("info.json")
            && e.contains("no feature `observation.velocity`")
            && e.contains("\"observation.state\""),
        "{e}"
    );
    // A declared shape the files do not hold.
    edit_info(
        &dir,
        "\"shape\": [\n                2",
        "\"shape\": [\n                3",
    );
    let e = error(&dir, &c);
    assert!(
        e.contains("`observation.state` has shape [3]") && e.contains("2 values per frame"),
        "{e}"
    );
    // A video feature named as the state.
    edit_info(
        &dir,
        "\"dtype\": \"float32\",\n            \"shape\": [\n                3",
        "\"dtype\": \"video\",\n            \"shape\": [\n                3",
    );
    let e = error(&dir, &c);
    assert!(e.contains("dtype `video`"), "{e}");
    // A missing episode file: the frame count info.json declares against the files'.
    let dir = copy("missing");
    std::fs::remove_file(dir.join("data/chunk-000/episode_000001.parquet")).unwrap();
    let e = error(&dir, &c);
    assert!(
        e.contains("total_frames is 15") && e.contains("hold 11"),
        "{e}"
    );
    // The episode count likewise, when the frames add up.
    let dir = copy("episodes");
    edit_info(&dir, "\"total_episodes\": 3", "\"total_episodes\": 4");
    let e = error(&dir, &c);
    assert!(
        e.contains("total_episodes is 4") && e.contains("hold 3 episodes"),
        "{e}"
    );
    // A file that is not Parquet: named.
    let dir = copy("junk");
    let junk = dir.join("data/chunk-000/episode_000002.parquet");
    std::fs::write(&junk, b"not parquet at all").unwrap();
    let e = error(&dir, &c);
    assert!(
        e.contains("episode_000002.parquet") && e.contains("not a Parquet file"),
        "{e}"
    );
    // A declared feature missing from the files: the first file and the columns it has.
    let dir = copy("column");
    edit_info(
        &dir,
        "\"features\": {",
        "\"features\": {\"effort\": {\"dtype\": \"float32\", \"shape\": [1]},",
    );
    let e = error(&dir, &columns("observation.state", "effort"));
    assert!(
        e.contains("episode_000000.parquet")
            && e.contains("no column `effort`")
            && e.contains("\"next.done\""),
        "{e}"
    );
    // Malformed JSON: the file and the line.
    let dir = copy("json");
    std::fs::write(
        dir.join("meta/info.json"),
        "{\"codebase_version\": \"v2.1\",",
    )
    .unwrap();
    let e = error(&dir, &c);
    assert!(e.contains("info.json") && e.contains("line 1"), "{e}");
    // A layout this reader does not know.
    let dir = copy("version");
    edit_info(&dir, "\"v2.1\"", "\"v1.6\"");
    let e = error(&dir, &c);
    assert!(e.contains("codebase_version `v1.6`"), "{e}");
}

#[test]
fn a_non_finite_value_is_named_by_file_row_and_entry() {
    let dir = std::env::temp_dir().join(format!("suffice-lerobot-nan-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut state: Vec<f32> = (0..40).map(|i| i as f32).collect();
    state[2 * 13 + 1] = f32::NAN; // episode 1 (frames 10..20), its frame 3, entry 1
    let episode: Vec<i64> = (0..20).map(|i| i / 10).collect();
    lerobot::write(
        &dir,
        &lerobot::Frames {
            state: &state,
            state_dim: 2,
            action: &[0.5; 20],
            action_dim: 1,
            episode: &episode,
            fps: 10,
        },
    )
    .unwrap();
    let e = error(&dir, &lerobot_columns());
    assert!(
        e.contains("episode_000001.parquet")
            && e.contains("row 3")
            && e.contains("`observation.state[1]`")
            && e.contains("NaN"),
        "{e}"
    );
    // What the writer refuses: frames of an episode that are not consecutive.
    let err = lerobot::write(
        &dir,
        &lerobot::Frames {
            state: &[0.0; 3],
            state_dim: 1,
            action: &[],
            action_dim: 0,
            episode: &[0, 1, 0],
            fps: 10,
        },
    )
    .unwrap_err();
    assert!(err.to_string().contains("frame 2: episode 0"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn one_parquet_file_reads_without_the_data_set_around_it() {
    let file = fixture().join("lerobot/data/chunk-000/episode_000002.parquet");
    let t = Transitions::from_path(&file, &lerobot_columns(), Label::Delta, 1).unwrap();
    assert_eq!((t.summary.episodes, t.summary.transitions), (1, 5));
    // A column it lacks: the columns it has.
    let e = error(&file, &columns("observation.state", "effort"));
    assert!(
        e.contains("no column `effort`") && e.contains("\"action\""),
        "{e}"
    );
}

/// 20 episodes of 10 to 29 frames as a LeRobot data set in a fresh folder.
fn written(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("suffice-lerobot-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut rng = Rng::seed_from(11);
    let (mut state, mut action, mut episode) = (vec![], vec![], vec![]);
    for e in 0..20i64 {
        for _ in 0..10 + e {
            state.extend([rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32]);
            action.push(rng.uniform(-1.0, 1.0) as f32);
            episode.push(e);
        }
    }
    let frames = lerobot::Frames {
        state: &state,
        state_dim: 2,
        action: &action,
        action_dim: 1,
        episode: &episode,
        fps: 10,
    };
    lerobot::write(&dir.join("set"), &frames).unwrap();
    dir
}

fn same_rows(file: &suffice::data::RowFile, d: &Dataset) {
    use suffice::data::Rows;
    let loaded = file.load().unwrap();
    assert_eq!(Rows::checksum(file), d.checksum());
    for b in [Block::State, Block::Action, Block::Target] {
        assert_eq!(loaded.table(b).names(), d.table(b).names());
        let (x, y) = (values(&loaded, b), values(d, b));
        assert!(x.len() == y.len() && x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()));
    }
}

#[test]
fn a_data_set_made_into_files_a_file_at_a_time_equals_the_one_read_whole() {
    use suffice::data::convert::HeldOut;
    use suffice::data::episodes::LabelFn;
    let dir = written("files");
    let set = dir.join("set");
    let c = lerobot_columns();
    for (label, finish) in [
        (Label::Delta, None),
        (
            Label::NextState,
            Some(LabelFn::new(vec!["g".into()], |s, a, next| {
                vec![next[0] - s[0] + a[0]]
            })),
        ),
    ] {
        let mut whole = Transitions::from_lerobot(&set, &c, label, 2).unwrap();
        if let Some(f) = &finish {
            whole = whole.relabel(f, "g").unwrap();
        }
        let (train, held) = whole.split_by_episode(0.25, 7).unwrap();
        let hook = |t: Transitions| match &finish {
            Some(f) => t.relabel(f, "g"),
            None => Ok(t),
        };
        let (tp, hp) = (dir.join("train.safetensors"), dir.join("held.safetensors"));
        let w = Transitions::lerobot_to_files(
            &set,
            &c,
            label,
            2,
            &hook,
            &tp,
            Some(HeldOut {
                fraction: 0.25,
                seed: 7,
                path: &hp,
            }),
        )
        .unwrap();
        assert_eq!(w.summary, whole.summary);
        assert_eq!(
            w.summary.transitions,
            (10..30).map(|n| n - 2).sum::<usize>()
        );
        same_rows(&w.train, &train);
        same_rows(w.held_out.as_ref().unwrap(), &held);
    }
    // An episode with frames in two files cannot be formed a file at a time.
    let extra = set.join("data/chunk-001");
    std::fs::create_dir_all(&extra).unwrap();
    std::fs::copy(
        set.join("data/chunk-000/episode_000003.parquet"),
        extra.join("episode_000003.parquet"),
    )
    .unwrap();
    let err = Transitions::lerobot_to_files(
        &set,
        &c,
        Label::Delta,
        1,
        &Ok,
        &dir.join("x.safetensors"),
        None,
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("chunk-001") && err.contains("episode 3 also has frames in"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_in_place_episode_spec_trains_a_file_at_a_time_from_the_cli() {
    use suffice::data::Rows;
    let dir = written("spec");
    let spec = |in_place: bool, path: &str| {
        format!(
            r#"name = "lerobot_in_place"
[data]
kind = "episodes"
path = "{path}"
state = ["observation.state"]
action = ["action"]
episode = "episode_index"
order = "frame_index"
done = "next.done"
held_out = 0.25
in_place = {in_place}
[model]
hidden = [16]
[problem.objective]
function = {{ kind = "squared_error" }}
[solver]
primal = {{ kind = "adam", lr = 1e-2 }}
batch_size = 32
steps = 30
"#
        )
    };
    let path = dir.join("spec.toml");
    let registry = suffice::spec::Registry::default();
    // The same spec in memory: its split is what the files must hold.
    std::fs::write(&path, spec(false, "set")).unwrap();
    let (train, held) = suffice::spec::Experiment::load(&path, &registry)
        .unwrap()
        .load_data()
        .unwrap();
    std::fs::write(&path, spec(true, "set")).unwrap();
    let exp = suffice::spec::Experiment::load(&path, &registry).unwrap();
    let pre = exp.preflight().unwrap();
    assert_eq!(pre.rows, Some((10..30).sum::<u64>()));
    // `check` does not read the log whole for its summary, and counts no data in memory.
    assert!(pre.episodes.is_none());
    std::fs::write(&path, spec(false, "set")).unwrap();
    let in_memory = suffice::spec::Experiment::load(&path, &registry)
        .unwrap()
        .preflight()
        .unwrap();
    assert!(in_memory.episodes.is_some());
    assert!(
        pre.bytes < in_memory.bytes,
        "{} {}",
        pre.bytes,
        in_memory.bytes
    );
    std::fs::write(&path, spec(true, "set")).unwrap();
    let out = dir.join("out");
    let report = crate::common::cli::train_in_process(&path, &out);
    let files = [
        out.join("transitions.safetensors"),
        out.join("held_out.safetensors"),
    ];
    for (f, d) in files.iter().zip([&train, &held]) {
        let f = suffice::data::RowFile::open(f).unwrap();
        assert_eq!((f.len(), Rows::checksum(&f)), (d.len(), d.checksum()));
    }
    assert!(
        report.starts_with("data: 20 episodes, 390 rows → 370 transitions"),
        "{report}"
    );
    assert!(
        report.contains(&format!("held-out rows ({})", held.len())),
        "{report}"
    );
    // `eval` reads the run's transition files beside the checkpoint.
    let ckpt = out.join("checkpoint.safetensors");
    crate::common::cli::run_in_process("eval", &path, &["--checkpoint", ckpt.to_str().unwrap()]);
    // Only a LeRobot data set is read a file at a time.
    std::fs::write(
        dir.join("log.csv"),
        "episode_index,frame_index,x,u,next.done\n0,0,1,1,0\n",
    )
    .unwrap();
    std::fs::write(&path, spec(true, "log.csv")).unwrap();
    let exp = suffice::spec::Experiment::load(&path, &registry).unwrap();
    let err = exp.load_source_checked(&out).unwrap_err().to_string();
    assert!(
        err.contains("data.in_place") && err.contains("not a LeRobot data set"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
