//! A spec's training data as a run reads it: in memory, a data set file read in place
//! (`kind = "safetensors"`, `in_place = true`), or a LeRobot data set made into
//! transition files a Parquet file at a time in the run's folder and read in place
//! (`kind = "episodes"`, `in_place = true`).

use super::Experiment;
use super::data::SAMPLE_ROWS;
use super::schema::DataSpec;
use crate::data::episodes::EpisodeSummary;
use crate::data::{RowFile, Rows, Source};
use crate::error::Result;
use std::path::{Path, PathBuf};

/// A run's rows: what it trains on, what it holds out, and what an episode log built.
#[derive(Debug)]
pub struct RunData {
    /// The training rows.
    pub train: Source,
    /// The held-out rows (none for a data set file read in place).
    pub held_out: Source,
    /// For an episode log: episodes, rows, transitions and what was dropped.
    pub episodes: Option<EpisodeSummary>,
}

/// Where an in-place episode log's transitions go in a run's folder.
fn transition_files(folder: &Path) -> (PathBuf, PathBuf) {
    (
        folder.join("transitions.safetensors"),
        folder.join("held_out.safetensors"),
    )
}

impl Experiment {
    /// [`Experiment::load_checked`] for any kind of data: a data set file read in place
    /// is opened and checked (every value finite, its length, its checksum), an in-place
    /// episode log is made into `transitions.safetensors` and `held_out.safetensors` in
    /// `folder` (the run's) a file at a time; either way the first rows are dry-run and
    /// nothing is loaded whole.
    pub fn load_source_checked(&self, folder: &Path) -> Result<RunData> {
        let in_place = |train: RowFile, held_out: Source, episodes| -> Result<RunData> {
            let sample = train.head(SAMPLE_ROWS)?;
            self.check_memory(&sample, train.len() as f64)?;
            self.check_split(train.len())?;
            self.dry_run(&sample)?;
            Ok(RunData {
                train: Source::InPlace(train),
                held_out,
                episodes,
            })
        };
        match (&self.spec.data, self.data_path()) {
            (DataSpec::Safetensors { in_place: true, .. }, Some(path)) => {
                let file = RowFile::open(&path)?;
                let held = Source::Memory(file.head(0)?);
                in_place(file, held, None)
            }
            (DataSpec::Episodes { in_place: true, .. }, Some(path)) => {
                let (train, held, summary) = self.write_transitions(&path, folder)?;
                let held = match held {
                    Some(h) => Source::InPlace(h),
                    None => Source::Memory(train.head(0)?),
                };
                in_place(train, held, Some(summary))
            }
            _ => {
                let episodes = self.episode_summary()?;
                let (train, held) = self.load_memory_checked()?;
                Ok(RunData {
                    train: Source::Memory(train),
                    held_out: Source::Memory(held),
                    episodes,
                })
            }
        }
    }

    /// [`Experiment::load_data`] for any kind of data, nothing loaded whole that is read
    /// in place: an in-place episode log's transitions are the files `train` wrote in
    /// `folder` (the run's: a checkpoint's folder).
    pub fn load_source(&self, folder: &Path) -> Result<(Source, Source)> {
        match (&self.spec.data, self.data_path()) {
            (DataSpec::Safetensors { in_place: true, .. }, Some(path)) => {
                let file = RowFile::open(&path)?;
                let held = Source::Memory(file.head(0)?);
                Ok((Source::InPlace(file), held))
            }
            (
                DataSpec::Episodes {
                    in_place: true,
                    held_out,
                    ..
                },
                Some(_),
            ) => {
                let (train, held) = transition_files(folder);
                let open = |p: &Path| {
                    RowFile::open(p).map_err(|e| {
                        self.located(
                            "data.in_place",
                            format!(
                                "the run's transitions are read from {} ({e}); `train` writes them",
                                p.display()
                            ),
                        )
                    })
                };
                let train = open(&train)?;
                let held = match *held_out > 0.0 {
                    true => Source::InPlace(open(&held)?),
                    false => Source::Memory(train.head(0)?),
                };
                Ok((Source::InPlace(train), held))
            }
            _ => {
                let (train, held) = self.load_data()?;
                Ok((Source::Memory(train), Source::Memory(held)))
            }
        }
    }

    /// The transitions of the LeRobot data set at `path`, a Parquet file at a time, into
    /// `folder`: `(train, held out if any, what was built)`.
    #[cfg(feature = "parquet")]
    fn write_transitions(
        &self,
        path: &Path,
        folder: &Path,
    ) -> Result<(RowFile, Option<RowFile>, EpisodeSummary)> {
        let Some((columns, label, horizon)) = self.episode_columns() else {
            return Err(crate::error::Error::invalid("data", "not an episode log"));
        };
        if !crate::data::lerobot::is_dataset(path) {
            return Err(self.located(
                "data.in_place",
                format!(
                    "{} is not a LeRobot data set (a folder with meta/info.json): only those are read a file at a time",
                    path.display()
                ),
            ));
        }
        let (train, held) = transition_files(folder);
        let fraction = super::data::held_out(&self.spec.data);
        let held_out = (fraction > 0.0).then_some(crate::data::convert::HeldOut {
            fraction,
            seed: self.spec.solver.seed,
            path: &held,
        });
        let finish = |t| self.finish_transitions(t);
        let w = crate::data::episodes::Transitions::lerobot_to_files(
            path, &columns, label, horizon, &finish, &train, held_out,
        )?;
        Ok((w.train, w.held_out, w.summary))
    }

    #[cfg(not(feature = "parquet"))]
    fn write_transitions(
        &self,
        _path: &Path,
        _folder: &Path,
    ) -> Result<(RowFile, Option<RowFile>, EpisodeSummary)> {
        Err(self.located(
            "data.in_place",
            "an episode log is read in place from a LeRobot data set, which needs suffice's `parquet` feature".into(),
        ))
    }
}
