//! The spec's data: where the file is, reading it (whole, or its first rows for a dry
//! run), the held-out split, and the separate test set.

use super::Experiment;
use super::schema::DataSpec;
use crate::data::{Columns, Dataset};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// Rows of the data a dry run evaluates the problem on.
pub(super) const SAMPLE_ROWS: usize = 64;

pub(super) fn held_out(spec: &DataSpec) -> f64 {
    match spec {
        DataSpec::Csv { held_out, .. }
        | DataSpec::Safetensors { held_out, .. }
        | DataSpec::Episodes { held_out, .. }
        | DataSpec::Given { held_out }
        | DataSpec::Generated { held_out, .. } => *held_out,
    }
}

/// Lines of a text file (a last line without a line break counts), read in blocks.
pub(super) fn data_lines(path: &Path) -> Result<u64> {
    let mut file = crate::io::open_regular(path, u64::MAX)?;
    let mut buf = vec![0u8; 1 << 20];
    let (mut lines, mut last) = (0u64, b'\n');
    loop {
        let n = std::io::Read::read(&mut file, &mut buf).map_err(|e| Error::io(path, e))?;
        if n == 0 {
            break;
        }
        lines += buf[..n].iter().filter(|&&b| b == b'\n').count() as u64;
        last = buf[n - 1];
    }
    Ok(lines + u64::from(last != b'\n'))
}

impl Experiment {
    /// The data file the spec names, resolved against the spec's folder (or the path
    /// given to [`Experiment::set_data_path`]).
    pub fn data_path(&self) -> Option<PathBuf> {
        if let Some(p) = &self.data_override {
            return Some(p.clone());
        }
        match &self.spec.data {
            DataSpec::Csv { path, .. }
            | DataSpec::Safetensors { path, .. }
            | DataSpec::Episodes { path, .. } => Some(self.beside_spec(path)),
            DataSpec::Generated { .. } | DataSpec::Given { .. } => None,
        }
    }

    /// Reads the data from `path` instead of the spec's file: the user's explicit choice,
    /// so the rule that a spec's data stay inside its folder does not apply.
    pub fn set_data_path(&mut self, path: impl Into<PathBuf>) -> Result<()> {
        let why = match self.spec.data {
            DataSpec::Generated { .. } => "this spec generates its data",
            DataSpec::Given { .. } => "this spec's rows are given by the program",
            _ => {
                self.data_override = Some(path.into());
                return Ok(());
            }
        };
        Err(Error::invalid(
            "data",
            format!("{why}; there is no file to replace"),
        ))
    }

    /// The rows of a `kind = "given"` spec, and its test rows if any (the same columns).
    /// Their values were checked finite when the [`Dataset`]s were made; the split, the
    /// memory check and the dry run are the spec's, as for a file.
    pub fn set_rows(&mut self, rows: Dataset, test: Option<Dataset>) -> Result<()> {
        if !matches!(self.spec.data, DataSpec::Given { .. }) {
            return Err(self.located(
                "data",
                "the spec names its own data; rows are given to a `kind = \"given\"` spec".into(),
            ));
        }
        self.given = Some((rows, test));
        Ok(())
    }

    /// The rows given to a `kind = "given"` spec, or the error that names what is missing.
    fn given(&self) -> Result<&(Dataset, Option<Dataset>)> {
        self.given.as_ref().ok_or_else(|| {
            self.located(
                "data",
                "`kind = \"given\"`: the rows come from the program (`Experiment::set_rows`, \
                 `suffice.train(spec, state=…, action=…, target=…)` in Python), and none were \
                 given"
                    .into(),
            )
        })
    }

    /// The first rows of the test set, for a dry run (a CSV file is not read whole).
    pub(super) fn test_head(&self) -> Result<Option<Dataset>> {
        match &self.spec.data {
            DataSpec::Csv { test: Some(t), .. } => Ok(Some(Dataset::from_csv_head(
                self.beside_spec(t),
                &self.columns().unwrap_or_default(),
                SAMPLE_ROWS,
            )?)),
            DataSpec::Safetensors { test: Some(_), .. }
            | DataSpec::Episodes { test: Some(_), .. }
            | DataSpec::Given { .. } => self.load_test(),
            _ => Ok(None),
        }
    }

    /// The episode columns of a `kind = "episodes"` spec.
    pub(super) fn episode_columns(
        &self,
    ) -> Option<(
        crate::data::episodes::EpisodeColumns,
        crate::data::episodes::Label,
        usize,
    )> {
        match &self.spec.data {
            DataSpec::Episodes {
                state,
                action,
                episode,
                order,
                done,
                label,
                horizon,
                ..
            } => Some((
                crate::data::episodes::EpisodeColumns {
                    state: state.clone(),
                    action: action.clone(),
                    episode: episode.clone(),
                    order: order.clone(),
                    done: done.clone(),
                },
                // A label function is fed the state k steps on.
                match self.spec.data {
                    DataSpec::Episodes {
                        label_function: Some(_),
                        ..
                    } => crate::data::episodes::Label::NextState,
                    _ => label.unwrap_or_default(),
                },
                *horizon,
            )),
            _ => None,
        }
    }

    /// The transitions of an episode log at `path`, as the spec builds them.
    pub fn episodes_at(&self, path: &Path) -> Result<Option<crate::data::episodes::Transitions>> {
        match self.episode_columns() {
            Some((columns, label, horizon)) => {
                let t =
                    crate::data::episodes::Transitions::from_path(path, &columns, label, horizon)?;
                self.finish_transitions(t).map(Some)
            }
            None => Ok(None),
        }
    }

    /// The first rows of the transitions of a LeRobot data set's first file.
    #[cfg(feature = "parquet")]
    fn first_file_transitions(&self, path: &Path) -> Result<Dataset> {
        let Some((columns, label, horizon)) = self.episode_columns() else {
            return Err(Error::invalid("data", "not an episode log"));
        };
        let (_, files) = crate::data::lerobot::info_and_files(path, &columns.names())?;
        let first = files
            .first()
            .ok_or_else(|| Error::invalid(path.display().to_string(), "no data files"))?;
        let t = crate::data::episodes::Transitions::from_parquet(first, &columns, label, horizon)?;
        let data = self.finish_transitions(t)?.data;
        data.subset(&(0..data.len().min(SAMPLE_ROWS)).collect::<Vec<_>>())
    }

    #[cfg(not(feature = "parquet"))]
    fn first_file_transitions(&self, path: &Path) -> Result<Dataset> {
        Err(Error::invalid(
            path.display().to_string(),
            "an in-place episode log is a LeRobot data set, which needs suffice's `parquet` feature",
        ))
    }

    /// The spec's label function and residual base applied to transitions.
    pub(super) fn finish_transitions(
        &self,
        mut t: crate::data::episodes::Transitions,
    ) -> Result<crate::data::episodes::Transitions> {
        if let DataSpec::Episodes {
            label_function: Some(name),
            ..
        } = &self.spec.data
        {
            let f = self
                .registry
                .label(name)
                .map_err(|m| Error::invalid("data.label_function", m))?;
            t = t.relabel(&f, name)?;
        }
        match &self.spec.data {
            DataSpec::Episodes {
                residual: Some(name),
                ..
            } => {
                let base = self
                    .registry
                    .base(name)
                    .map_err(|m| Error::invalid("data.residual", m))?;
                t.residual_against(&base, name)
            }
            _ => Ok(t),
        }
    }

    fn beside_spec(&self, p: &Path) -> PathBuf {
        self.file
            .parent()
            .map_or_else(|| p.to_path_buf(), |d| d.join(p))
    }

    /// The separate test set the spec names, if any (same columns as the data).
    pub fn load_test(&self) -> Result<Option<Dataset>> {
        match &self.spec.data {
            DataSpec::Csv { test: Some(t), .. } => Ok(Some(Dataset::from_csv(
                self.beside_spec(t),
                &self.columns().unwrap_or_default(),
            )?)),
            DataSpec::Safetensors { test: Some(t), .. } => {
                Ok(Some(Dataset::from_safetensors(self.beside_spec(t))?.0))
            }
            DataSpec::Episodes { test: Some(t), .. } => {
                Ok(self.episodes_at(&self.beside_spec(t))?.map(|t| t.data))
            }
            DataSpec::Generated {
                generator,
                test: Some(t),
                ..
            } => {
                let g = self
                    .registry
                    .generator(generator)
                    .map_err(|m| Error::invalid("data.generator", m))?;
                g(t.samples, t.seed).map(Some)
            }
            DataSpec::Given { .. } => Ok(self.given()?.1.clone()),
            _ => Ok(None),
        }
    }

    fn columns(&self) -> Option<Columns> {
        match &self.spec.data {
            DataSpec::Csv {
                state,
                action,
                target,
                ..
            } => Some(Columns {
                state: state.clone(),
                action: action.clone(),
                target: target.clone(),
            }),
            _ => None,
        }
    }

    /// Loads the data (all of it, or the first rows of a CSV file when `head`).
    pub(super) fn read_data(&self, head: bool) -> Result<Dataset> {
        let path = self.data_path();
        match (&self.spec.data, path) {
            (DataSpec::Csv { .. }, Some(path)) => {
                let columns = self.columns().unwrap_or_default();
                if head {
                    Dataset::from_csv_head(path, &columns, SAMPLE_ROWS)
                } else {
                    Dataset::from_csv(path, &columns)
                }
            }
            // Read in place: a dry run reads its first rows, never the whole file.
            (DataSpec::Safetensors { in_place: true, .. }, Some(path)) if head => {
                crate::data::RowFile::open(path)?.head(SAMPLE_ROWS)
            }
            (DataSpec::Safetensors { .. }, Some(path)) => Ok(Dataset::from_safetensors(path)?.0),
            // An in-place log's dry run: the first Parquet file's transitions.
            (DataSpec::Episodes { in_place: true, .. }, Some(path)) if head => {
                self.first_file_transitions(&path)
            }
            // A log is read whole even for a dry run: its transitions need whole episodes.
            (DataSpec::Episodes { .. }, Some(path)) => self
                .episodes_at(&path)?
                .map(|t| t.data)
                .ok_or_else(|| Error::invalid("data", "not an episode log")),
            (
                DataSpec::Generated {
                    generator,
                    samples,
                    seed,
                    ..
                },
                _,
            ) => {
                let g = self
                    .registry
                    .generator(generator)
                    .map_err(|m| Error::invalid("data.generator", m))?;
                g(
                    if head {
                        (*samples).min(SAMPLE_ROWS)
                    } else {
                        *samples
                    },
                    *seed,
                )
            }
            (DataSpec::Given { .. }, _) => Ok(self.given()?.0.clone()),
            _ => Err(Error::invalid("data", "the spec names no data file")),
        }
    }

    /// Loads the data and splits off the held-out part: `(train, held_out)` (whole
    /// episodes, for an episode log).
    pub fn load_data(&self) -> Result<(Dataset, Dataset)> {
        if let (Some(path), true) = (self.data_path(), self.episode_columns().is_some()) {
            let t = self
                .episodes_at(&path)?
                .ok_or_else(|| Error::invalid("data", "not an episode log"))?;
            return t.split_by_episode(held_out(&self.spec.data), self.spec.solver.seed);
        }
        let data = self.read_data(false)?;
        data.split(held_out(&self.spec.data), self.spec.solver.seed)
    }

    /// What an episode spec's transitions are built from and what was dropped (`None`
    /// for other data).
    /// An in-place log is not read whole for it: `None` (`train`'s report has it).
    pub fn episode_summary(&self) -> Result<Option<crate::data::episodes::EpisodeSummary>> {
        match self.data_path() {
            Some(_) if self.in_place() => Ok(None),
            Some(path) if self.episode_columns().is_some() => {
                Ok(self.episodes_at(&path)?.map(|t| t.summary))
            }
            _ => Ok(None),
        }
    }
}
