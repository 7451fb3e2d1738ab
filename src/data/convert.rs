//! Episode logs larger than memory (feature `parquet`): a LeRobot data set made into data
//! set files of transitions one Parquet file at a time, so memory holds one file's frames,
//! never the log's; the files are then read in place ([`RowFile`]).
//!
//! The transitions, their order and the held-out episodes are those of
//! [`Transitions::from_lerobot`] and [`Transitions::split_by_episode`] when the files hold
//! the episodes in the order of their ids (as LeRobot names them): the same rows, bit for
//! bit (tested).

use super::episodes::{EpisodeColumns, EpisodeSummary, Label, Transitions};
use super::lerobot::{check_frames, check_shapes, info_and_files};
use super::npz::Arrays;
use super::{Block, RowFile, RowWriter, parquet};
use crate::error::{Error, Result};
use crate::rng::Rng;
use std::collections::BTreeMap;
use std::path::Path;

/// Whole episodes to write to a second file: a share `fraction` of them, drawn with
/// `seed` as [`Transitions::split_by_episode`] draws them.
#[derive(Clone, Copy, Debug)]
pub struct HeldOut<'a> {
    /// Share of the episodes.
    pub fraction: f64,
    /// The draw's seed.
    pub seed: u64,
    /// Where their transitions go.
    pub path: &'a Path,
}

/// What [`Transitions::lerobot_to_files`] wrote.
#[derive(Debug)]
pub struct Written {
    /// The training transitions.
    pub train: RowFile,
    /// The held-out episodes' transitions, if asked for.
    pub held_out: Option<RowFile>,
    /// What was built, over all the files.
    pub summary: EpisodeSummary,
}

/// Each per-file piece of transitions before it is written (a label function, a residual).
pub type Finish<'a> = &'a dyn Fn(Transitions) -> Result<Transitions>;

impl Transitions {
    /// Builds the transitions of a LeRobot data set into the data set file `train` (and
    /// the held-out episodes' into `held_out.path`), reading one Parquet file at a time:
    /// each file's transitions are formed, passed through `finish` (e.g.
    /// [`Transitions::residual_against`]; `Ok` to keep them) and appended. An episode
    /// must lie in one file (LeRobot's layouts keep it so); one that spans two is an error
    /// naming both. `info.json` is checked as [`Transitions::from_lerobot`] checks it.
    #[allow(clippy::too_many_arguments)]
    pub fn lerobot_to_files(
        dir: impl AsRef<Path>,
        columns: &EpisodeColumns,
        label: Label,
        horizon: usize,
        finish: Finish,
        train: &Path,
        held_out: Option<HeldOut>,
    ) -> Result<Written> {
        let dir = dir.as_ref();
        let names = columns.names();
        let (info, files) = info_and_files(dir, &names)?;
        // First pass, the episode column only: which file holds which episode.
        let mut home: BTreeMap<i64, usize> = BTreeMap::new();
        let mut ids_in: Vec<Vec<i64>> = vec![Vec::new(); files.len()];
        let mut rows = 0;
        for (f, file) in files.iter().enumerate() {
            let read = parquet::read(
                std::slice::from_ref(file),
                std::slice::from_ref(&columns.episode),
            )?;
            rows += read.rows_per_file[0];
            for &v in &read.columns[0].values {
                let id = v as i64;
                match home.insert(id, f) {
                    None => ids_in[f].push(id),
                    Some(g) if g != f => {
                        return Err(Error::invalid(
                            file.display().to_string(),
                            format!(
                                "episode {id} also has frames in {}: an episode must lie in one file to be read a file at a time",
                                files[g].display()
                            ),
                        ));
                    }
                    _ => {}
                }
            }
        }
        check_frames(dir, &info, rows, files.len())?;
        if home.len() != info.total_episodes {
            return Err(Error::invalid(
                dir.join("meta").join("info.json").display().to_string(),
                format!(
                    "total_episodes is {}, the data files hold {} episodes",
                    info.total_episodes,
                    home.len()
                ),
            ));
        }
        // The held-out episodes, by their rank among the ids, as `split_by_episode`.
        let rank: BTreeMap<i64, usize> = home.keys().enumerate().map(|(k, &id)| (id, k)).collect();
        let mut out = vec![false; rank.len()];
        if let Some(h) = &held_out {
            if !(0.0..1.0).contains(&h.fraction) {
                return Err(Error::invalid(
                    "held_out",
                    format!("expected a fraction in [0, 1), got {}", h.fraction),
                ));
            }
            let mut ids: Vec<usize> = (0..rank.len()).collect();
            Rng::seed_from(h.seed).shuffle(&mut ids);
            let n = (h.fraction * rank.len() as f64).round() as usize;
            for &k in &ids[..n.min(ids.len())] {
                out[k] = true;
            }
        }
        super::episodes::check_horizon(horizon, info.total_frames, &dir.display().to_string())?;
        let mut writers: Option<(RowWriter, Option<RowWriter>)> = None;
        let mut summary = EpisodeSummary::default();
        for (file, ids) in files.iter().zip(&mut ids_in) {
            // The file's episodes in the order `transitions` numbers them: by id.
            ids.sort_unstable();
            let read = parquet::read(std::slice::from_ref(file), &names)?;
            if read.rows_per_file[0] == 0 {
                continue; // A file without frames: nothing to form, no widths to take.
            }
            check_shapes(dir, &info, &read.columns)?;
            let arrays = Arrays::from_columns(file, read.columns)?;
            let origin = format!("{} (rows from 0)", file.display());
            let piece = finish(Self::from_arrays(
                &arrays, &origin, columns, label, horizon,
            )?)?;
            let (train_w, held_w) = match &mut writers {
                Some(w) => w,
                None => {
                    let names = |b: Block| piece.data.table(b).names().to_vec();
                    let make = |p: &Path| {
                        RowWriter::create(
                            p,
                            names(Block::State),
                            names(Block::Action),
                            names(Block::Target),
                        )
                    };
                    let held = held_out.as_ref().map(|h| make(h.path)).transpose()?;
                    writers.insert((make(train)?, held))
                }
            };
            let (s, a, t) = (
                piece.data.table(Block::State),
                piece.data.table(Block::Action),
                piece.data.table(Block::Target),
            );
            for (i, &local) in piece.episode_of.iter().enumerate() {
                let held = ids.get(local).is_some_and(|id| out[rank[id]]);
                let w = match (held, held_w.as_mut()) {
                    (true, Some(h)) => h,
                    _ => &mut *train_w,
                };
                w.push(s.row(i), a.row(i), t.row(i))?;
            }
            let p = piece.summary;
            summary.episodes += p.episodes;
            summary.rows += p.rows;
            summary.transitions += p.transitions;
            summary.at_episode_end += p.at_episode_end;
            summary.across_done += p.across_done;
        }
        let Some((train_w, held_w)) = writers else {
            return Err(Error::invalid(dir.display().to_string(), "no data files"));
        };
        Ok(Written {
            train: train_w.finish()?,
            held_out: held_w.map(RowWriter::finish).transpose()?,
            summary,
        })
    }
}
