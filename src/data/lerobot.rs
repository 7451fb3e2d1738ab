//! LeRobot data sets (feature `parquet`): a folder with `meta/info.json` and the frames
//! as Parquet files under `data/` (v2: one file per episode, `data/chunk-000/
//! episode_000000.parquet`; v3: several episodes per file, read the same way). Read as a
//! log of frames, checked against what `info.json` declares; and written ([`write()`]),
//! so tests and examples can make one.

use super::episodes::{EpisodeColumns, Label, Transitions};
use super::npz::Arrays;
use super::parquet;
use crate::error::{Error, Result};
use ::parquet::basic::{Compression, LogicalType, Repetition, Type as Physical};
use ::parquet::data_type::{BoolType, FloatType, Int64Type};
use ::parquet::file::properties::WriterProperties;
use ::parquet::file::writer::SerializedFileWriter;
use ::parquet::schema::types::Type;
use serde::Deserialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The parts of `meta/info.json` the reader checks.
#[derive(Deserialize)]
pub(crate) struct Info {
    codebase_version: String,
    pub total_episodes: usize,
    pub total_frames: usize,
    features: BTreeMap<String, Feature>,
}

#[derive(Deserialize)]
struct Feature {
    dtype: String,
    #[serde(default)]
    shape: Vec<usize>,
}

const NUMERIC: [&str; 9] = [
    "float32", "float64", "float16", "int64", "int32", "int16", "int8", "uint8", "bool",
];

impl Transitions {
    /// Reads a LeRobot data set (a folder with `meta/info.json` and the frames as
    /// Parquet files under `data/`, the v2 layout or v3's) and builds its transitions.
    /// List-valued columns such as `observation.state` give one column per entry,
    /// `name[j]`. What `info.json` declares is checked: the features named exist and
    /// hold numbers of the declared shape, and the files hold `total_frames` frames of
    /// `total_episodes` episodes. Errors name the file, the column and the row.
    pub fn from_lerobot(
        dir: impl AsRef<Path>,
        columns: &EpisodeColumns,
        label: Label,
        horizon: usize,
    ) -> Result<Self> {
        let dir = dir.as_ref();
        let (arrays, episodes) = open(dir, &columns.names())?;
        let rows = arrays.len_of(&columns.episode)?;
        super::episodes::check_horizon(horizon, rows, &dir.display().to_string())?;
        let origin = format!(
            "{} (rows are frames from 0, the data files taken in name order)",
            dir.display()
        );
        let t = Self::from_arrays(&arrays, &origin, columns, label, horizon)?;
        if t.summary.episodes != episodes {
            return Err(Error::invalid(
                dir.join("meta").join("info.json").display().to_string(),
                format!(
                    "total_episodes is {episodes}, the data files hold {} episodes",
                    t.summary.episodes
                ),
            ));
        }
        Ok(t)
    }

    /// Reads an episode log from one Parquet file (list-valued columns give one column
    /// per entry, `name[j]`) and builds its transitions.
    pub fn from_parquet(
        path: impl AsRef<Path>,
        columns: &EpisodeColumns,
        label: Label,
        horizon: usize,
    ) -> Result<Self> {
        let path = path.as_ref();
        let read = parquet::read(&[path.to_path_buf()], &columns.names())?;
        let arrays = Arrays::from_columns(path, read.columns)?;
        let origin = format!("{} (rows from 0)", path.display());
        Self::from_arrays(&arrays, &origin, columns, label, horizon)
    }
}

/// Whether `dir` is a LeRobot data set (it has `meta/info.json`).
///
/// Anything named so counts, a FIFO or a link too: its reader then refuses it by name
/// instead of the folder being read as something else.
pub fn is_dataset(dir: &Path) -> bool {
    dir.join("meta")
        .join("info.json")
        .symlink_metadata()
        .is_ok()
}

/// What `meta/info.json` declares, checked against `names`, and the data files in name
/// order.
pub(crate) fn info_and_files(dir: &Path, names: &[String]) -> Result<(Info, Vec<PathBuf>)> {
    let info_path = dir.join("meta").join("info.json");
    crate::io::contained_in(dir, &info_path)?;
    // A metadata file, not data: a megabyte is far more than one holds.
    let bytes = crate::io::read_bytes(&info_path, 1 << 20)?;
    let text = String::from_utf8(bytes).map_err(|e| {
        Error::invalid(
            info_path.display().to_string(),
            format!("not UTF-8 text: {e}"),
        )
    })?;
    let bad_info = |reason: String| Error::invalid(info_path.display().to_string(), reason);
    let info: Info = serde_json::from_str(&text).map_err(|e| bad_info(e.to_string()))?;
    if !["v2", "v3"]
        .iter()
        .any(|v| info.codebase_version.starts_with(v))
    {
        return Err(bad_info(format!(
            "codebase_version `{}`: this reader knows the v2 and v3 layouts",
            info.codebase_version
        )));
    }
    for name in names {
        let Some(f) = info.features.get(name) else {
            let known: Vec<&String> = info.features.keys().collect();
            return Err(bad_info(format!("no feature `{name}` (it has {known:?})")));
        };
        if !NUMERIC.contains(&f.dtype.as_str()) {
            return Err(bad_info(format!(
                "feature `{name}` has dtype `{}`, not numbers (images and videos are not read)",
                f.dtype
            )));
        }
    }
    let mut files = Vec::new();
    parquet_files(dir, &dir.join("data"), &mut files)?;
    files.sort();
    if files.is_empty() {
        return Err(Error::invalid(
            dir.join("data").display().to_string(),
            "no .parquet files (the frames of a LeRobot data set live here)",
        ));
    }
    Ok((info, files))
}

/// The `total_frames` check: the files hold as many frames as `info.json` says.
pub(crate) fn check_frames(dir: &Path, info: &Info, rows: usize, files: usize) -> Result<()> {
    if rows != info.total_frames {
        return Err(Error::invalid(
            dir.join("meta").join("info.json").display().to_string(),
            format!(
                "total_frames is {}, the {files} data files hold {rows} (a file missing, extra or cut short?)",
                info.total_frames
            ),
        ));
    }
    Ok(())
}

/// The declared shapes against the widths read.
pub(crate) fn check_shapes(dir: &Path, info: &Info, columns: &[parquet::Column]) -> Result<()> {
    for c in columns {
        let declared: usize = info.features[&c.name].shape.iter().product();
        if !c.values.is_empty() && declared != c.width {
            return Err(Error::invalid(
                dir.join("meta").join("info.json").display().to_string(),
                format!(
                    "feature `{}` has shape {:?}, the data files hold {} values per frame",
                    c.name, info.features[&c.name].shape, c.width
                ),
            ));
        }
    }
    Ok(())
}

/// The frames of a LeRobot data set: the columns `names` of every data file, in the
/// order of the files' paths, and the number of episodes `info.json` declares.
pub(crate) fn open(dir: &Path, names: &[String]) -> Result<(Arrays, usize)> {
    let (info, files) = info_and_files(dir, names)?;
    let read = parquet::read(&files, names)?;
    check_frames(dir, &info, read.rows_per_file.iter().sum(), files.len())?;
    check_shapes(dir, &info, &read.columns)?;
    let arrays = Arrays::from_columns(dir, read.columns)?;
    Ok((arrays, info.total_episodes))
}

/// The `.parquet` files under `dir`, each (and each folder on the way) inside the data
/// set's `root` once links are resolved, and each a regular file.
fn parquet_files(root: &Path, dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    crate::io::contained_in(root, dir)?;
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    for entry in entries {
        let p = entry.map_err(|e| Error::io(dir, e))?.path();
        if p.is_dir() {
            parquet_files(root, &p, out)?;
        } else if p.extension().is_some_and(|e| e == "parquet") {
            crate::io::contained_in(root, &p)?;
            crate::io::check_regular(&p)?;
            out.push(p);
        }
    }
    Ok(())
}

/// Frames of episodes, to write as a LeRobot data set.
#[derive(Clone, Copy, Debug)]
pub struct Frames<'a> {
    /// `observation.state`, `state_dim` values per frame, row-major.
    pub state: &'a [f32],
    /// Entries of a state.
    pub state_dim: usize,
    /// `action`, `action_dim` values per frame.
    pub action: &'a [f32],
    /// Entries of an action.
    pub action_dim: usize,
    /// Each frame's episode; an episode's frames consecutive and in order.
    pub episode: &'a [i64],
    /// Frames per second (the `timestamp` column is frame / fps).
    pub fps: u32,
}

type Parquet<T> = std::result::Result<T, ::parquet::errors::ParquetError>;

fn list_of_floats(name: &str) -> Parquet<Arc<Type>> {
    let element = Type::primitive_type_builder("element", Physical::FLOAT)
        .with_repetition(Repetition::OPTIONAL)
        .build()?;
    let list = Type::group_type_builder("list")
        .with_repetition(Repetition::REPEATED)
        .with_fields(vec![Arc::new(element)])
        .build()?;
    Ok(Arc::new(
        Type::group_type_builder(name)
            .with_repetition(Repetition::OPTIONAL)
            .with_logical_type(Some(LogicalType::List))
            .with_fields(vec![Arc::new(list)])
            .build()?,
    ))
}

fn scalar(name: &str, t: Physical) -> Parquet<Arc<Type>> {
    Ok(Arc::new(
        Type::primitive_type_builder(name, t)
            .with_repetition(Repetition::OPTIONAL)
            .build()?,
    ))
}

/// Writes `frames` as a LeRobot v2.1 data set in `dir`: `meta/info.json`,
/// `meta/episodes.jsonl`, `meta/tasks.jsonl` and one Snappy-compressed Parquet file per
/// episode with the columns `observation.state` and `action` (lists of `float32`),
/// `timestamp`, `frame_index`, `episode_index`, `index`, `next.done` and `task_index`,
/// as LeRobot writes them.
pub fn write(dir: &Path, frames: &Frames) -> Result<()> {
    let n = frames.episode.len();
    if frames.state.len() != n * frames.state_dim || frames.action.len() != n * frames.action_dim {
        return Err(Error::Shape {
            context: "lerobot::write".into(),
            reason: format!(
                "{n} frames, {} state and {} action values for widths {} and {}",
                frames.state.len(),
                frames.action.len(),
                frames.state_dim,
                frames.action_dim
            ),
        });
    }
    // Episodes as ranges of consecutive frames.
    let mut episodes: Vec<(i64, std::ops::Range<usize>)> = Vec::new();
    for (i, &e) in frames.episode.iter().enumerate() {
        match episodes.last_mut() {
            Some((last, r)) if *last == e => r.end = i + 1,
            _ => {
                if episodes.iter().any(|(seen, _)| *seen == e) || e < 0 {
                    return Err(Error::invalid(
                        "episode",
                        format!(
                            "frame {i}: episode {e} is not a new, non-negative id (an episode's frames are consecutive)"
                        ),
                    ));
                }
                episodes.push((e, i..i + 1));
            }
        }
    }
    let schema = || -> Parquet<Arc<Type>> {
        Ok(Arc::new(
            Type::group_type_builder("schema")
                .with_fields(vec![
                    list_of_floats("observation.state")?,
                    list_of_floats("action")?,
                    scalar("timestamp", Physical::FLOAT)?,
                    scalar("frame_index", Physical::INT64)?,
                    scalar("episode_index", Physical::INT64)?,
                    scalar("index", Physical::INT64)?,
                    scalar("next.done", Physical::BOOLEAN)?,
                    scalar("task_index", Physical::INT64)?,
                ])
                .build()?,
        ))
    };
    let schema = schema().map_err(|e| Error::invalid("lerobot::write", e.to_string()))?;
    let props = Arc::new(
        WriterProperties::builder()
            .set_compression(Compression::SNAPPY)
            .build(),
    );
    const CHUNK: i64 = 1000;
    let mut jsonl = String::new();
    for (e, range) in &episodes {
        let folder = dir.join("data").join(format!("chunk-{:03}", e / CHUNK));
        std::fs::create_dir_all(&folder).map_err(|e| Error::io(&folder, e))?;
        let path = folder.join(format!("episode_{e:06}.parquet"));
        let file = std::fs::File::create(&path).map_err(|e| Error::io(&path, e))?;
        let len = range.len();
        let (s, a) = (
            &frames.state[range.start * frames.state_dim..range.end * frames.state_dim],
            &frames.action[range.start * frames.action_dim..range.end * frames.action_dim],
        );
        let frame: Vec<i64> = (0..len as i64).collect();
        let time: Vec<f32> = frame
            .iter()
            .map(|&k| k as f32 / frames.fps as f32)
            .collect();
        let index: Vec<i64> = (range.start as i64..range.end as i64).collect();
        let done: Vec<bool> = (0..len).map(|k| k + 1 == len).collect();
        let episode = vec![*e; len];
        let write = || -> Parquet<()> {
            let mut w = SerializedFileWriter::new(file, schema.clone(), props.clone())?;
            let mut g = w.next_row_group()?;
            let mut col = 0;
            while let Some(mut c) = g.next_column()? {
                let ones = vec![1i16; len];
                match col {
                    0 | 1 => {
                        let (v, d) = if col == 0 {
                            (s, frames.state_dim)
                        } else {
                            (a, frames.action_dim)
                        };
                        // Optional list, repeated group, optional element: a present element
                        // has definition level 3; repetition 0 starts a row.
                        let def = vec![3i16; v.len()];
                        let rep: Vec<i16> = (0..v.len()).map(|k| i16::from(k % d != 0)).collect();
                        c.typed::<FloatType>()
                            .write_batch(v, Some(&def), Some(&rep))?;
                    }
                    2 => {
                        c.typed::<FloatType>()
                            .write_batch(&time, Some(&ones), None)?;
                    }
                    3 => {
                        c.typed::<Int64Type>()
                            .write_batch(&frame, Some(&ones), None)?;
                    }
                    4 => {
                        c.typed::<Int64Type>()
                            .write_batch(&episode, Some(&ones), None)?;
                    }
                    5 => {
                        c.typed::<Int64Type>()
                            .write_batch(&index, Some(&ones), None)?;
                    }
                    6 => {
                        c.typed::<BoolType>()
                            .write_batch(&done, Some(&ones), None)?;
                    }
                    _ => {
                        c.typed::<Int64Type>()
                            .write_batch(&vec![0; len], Some(&ones), None)?;
                    }
                }
                c.close()?;
                col += 1;
            }
            g.close()?;
            w.close()?;
            Ok(())
        };
        write().map_err(|e| Error::invalid(path.display().to_string(), e.to_string()))?;
        jsonl += &format!("{{\"episode_index\": {e}, \"tasks\": [\"log\"], \"length\": {len}}}\n");
    }
    let meta = dir.join("meta");
    std::fs::create_dir_all(&meta).map_err(|e| Error::io(&meta, e))?;
    let feature = |dtype: &str, shape: usize| {
        format!("{{\"dtype\": \"{dtype}\", \"shape\": [{shape}], \"names\": null}}")
    };
    let info = format!(
        "{{\n  \"codebase_version\": \"v2.1\",\n  \"robot_type\": null,\n  \"total_episodes\": {},\n  \"total_frames\": {n},\n  \"total_tasks\": 1,\n  \"total_videos\": 0,\n  \"total_chunks\": {},\n  \"chunks_size\": {CHUNK},\n  \"fps\": {},\n  \"splits\": {{\"train\": \"0:{}\"}},\n  \"data_path\": \"data/chunk-{{episode_chunk:03d}}/episode_{{episode_index:06d}}.parquet\",\n  \"video_path\": null,\n  \"features\": {{\n    \"observation.state\": {},\n    \"action\": {},\n    \"timestamp\": {},\n    \"frame_index\": {},\n    \"episode_index\": {},\n    \"index\": {},\n    \"next.done\": {},\n    \"task_index\": {}\n  }}\n}}\n",
        episodes.len(),
        episodes.last().map_or(0, |(e, _)| e / CHUNK + 1),
        frames.fps,
        episodes.len(),
        feature("float32", frames.state_dim),
        feature("float32", frames.action_dim),
        feature("float32", 1),
        feature("int64", 1),
        feature("int64", 1),
        feature("int64", 1),
        feature("bool", 1),
        feature("int64", 1),
    );
    crate::io::write_atomic(&meta.join("info.json"), info.as_bytes())?;
    crate::io::write_atomic(&meta.join("episodes.jsonl"), jsonl.as_bytes())?;
    crate::io::write_atomic(
        &meta.join("tasks.jsonl"),
        b"{\"task_index\": 0, \"task\": \"log\"}\n",
    )?;
    Ok(())
}
