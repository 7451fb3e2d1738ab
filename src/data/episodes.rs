//! Episodes to transitions: logs of states and actions over time, made into `(s, a, f)`
//! rows whose label is the next state or the change of state, never across an
//! episode's end.
//!
//! Within an episode the rows are taken in the order of the `order` column (a frame
//! index: whole numbers, consecutive, no repeats; a gap is refused, naming the episode
//! and the frames on either side) or of the file. A row pairs with the one `horizon` steps later in the same
//! episode, unless one of the rows from it up to the one before has `done` set: a done
//! flag means the step it starts is the episode's last, so nothing after it follows from
//! it. With `horizon` k > 1 the action of a row is the k actions from it on, side by side.

use super::csv::Columns;
use super::{Dataset, Table};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// What a transition's label is.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Label {
    /// `s_{t+k} − s_t`.
    #[default]
    Delta,
    /// `s_{t+k}`.
    NextState,
}

/// `(s_t, the actions from t on, s_{t+k})` → the label row.
type LabelRow = dyn Fn(&[f32], &[f32], &[f32]) -> Vec<f32> + Send + Sync;

/// A label computed from a transition: `(s_t, the actions from t on, s_{t+k})` → the
/// label row, with its column names.
#[derive(Clone)]
pub struct LabelFn {
    /// The label's column names.
    pub names: Vec<String>,
    f: std::sync::Arc<LabelRow>,
}

impl LabelFn {
    /// A label function with the label's column names.
    pub fn new(
        names: Vec<String>,
        f: impl Fn(&[f32], &[f32], &[f32]) -> Vec<f32> + Send + Sync + 'static,
    ) -> Self {
        LabelFn {
            names,
            f: std::sync::Arc::new(f),
        }
    }
}

/// The columns of an episode log.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpisodeColumns {
    /// State columns.
    pub state: Vec<String>,
    /// Action columns.
    #[serde(default)]
    pub action: Vec<String>,
    /// The episode's id (integer-valued).
    pub episode: String,
    /// The order within an episode (a frame index; integer-valued, no repeats); the file's
    /// order when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub order: Option<String>,
    /// 1 where the step the row starts ends the episode, else 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub done: Option<String>,
}

impl EpisodeColumns {
    /// Every column it names: state, action, episode, order, done.
    pub fn names(&self) -> Vec<String> {
        self.state
            .iter()
            .chain(&self.action)
            .chain(std::iter::once(&self.episode))
            .chain(&self.order)
            .chain(&self.done)
            .cloned()
            .collect()
    }
}

/// What [`transitions`] built.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Episodes in the log.
    pub episodes: usize,
    /// Rows in the log.
    pub rows: usize,
    /// Transitions formed.
    pub transitions: usize,
    /// Rows without `horizon` more rows in their episode.
    pub at_episode_end: usize,
    /// Rows whose next `horizon` steps cross a done flag.
    pub across_done: usize,
}

impl std::fmt::Display for EpisodeSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} episodes, {} rows → {} transitions ({} rows at an episode's end, {} before a done flag, not formed)",
            self.episodes, self.rows, self.transitions, self.at_episode_end, self.across_done
        )
    }
}

/// Transitions and, per transition, the index of its episode (in the order of the ids).
#[derive(Clone, Debug)]
pub struct Transitions {
    /// The `(s, a, f)` rows.
    pub data: Dataset,
    /// Per row of `data`, its episode (0 for the smallest id).
    pub episode_of: Vec<usize>,
    /// What was built.
    pub summary: EpisodeSummary,
}

/// An integer-valued column entry, or an error naming the row (1-based, header = 1).
fn whole(v: f32, row: usize, column: &str, origin: &str) -> Result<i64> {
    if v.fract() != 0.0 || v.abs() > 1.6e7 {
        return Err(Error::Data {
            origin: origin.to_string(),
            row,
            column: column.to_string(),
            reason: format!(
                "expected a whole number (an id or index exactly representable), got {v}"
            ),
        });
    }
    Ok(v as i64)
}

/// Where a log's rows are, for errors: its name, and the number its first row has in
/// them (2 for a CSV file with a header line, 0 for arrays indexed from 0).
#[derive(Clone, Copy, Debug)]
pub struct Origin<'a> {
    /// The log's name (a path).
    pub name: &'a str,
    /// The number errors give the first row.
    pub first_row: usize,
}

/// Builds transitions from a log's tables: `states` and `actions` per row, the episode
/// Refuses a horizon no row of a whole log of `rows` rows can have a label at, before
/// anything is built per step (the action's column names are: a horizon of 10¹² would
/// ask for as many).
pub(crate) fn check_horizon(horizon: usize, rows: usize, origin: &str) -> Result<()> {
    if horizon > rows {
        return Err(Error::invalid(
            "horizon",
            format!(
                "{horizon} steps, but {origin} has {rows} rows: no row has a label that far on"
            ),
        ));
    }
    Ok(())
}

/// id, the order and the done flag per row; `origin` names the log and numbers its rows
/// in errors.
#[allow(clippy::too_many_arguments)]
pub fn transitions(
    states: &Table,
    actions: &Table,
    episode: &[f32],
    order: Option<&[f32]>,
    done: Option<&[f32]>,
    columns: &EpisodeColumns,
    label: Label,
    horizon: usize,
    origin: Origin,
) -> Result<Transitions> {
    let Origin {
        name: origin,
        first_row: base,
    } = origin;
    if horizon == 0 {
        return Err(Error::invalid("horizon", "must be at least 1"));
    }
    let n = episode.len();
    let mut by_episode: BTreeMap<i64, Vec<(i64, usize)>> = BTreeMap::new();
    for (i, &e) in episode.iter().enumerate() {
        let id = whole(e, i + base, &columns.episode, origin)?;
        let at = match (order, &columns.order) {
            (Some(o), Some(name)) => whole(o[i], i + base, name, origin)?,
            _ => i as i64,
        };
        by_episode.entry(id).or_default().push((at, i));
    }
    let flagged = |i: usize| -> Result<bool> {
        match (done, &columns.done) {
            (Some(d), Some(name)) => match d[i] {
                0.0 => Ok(false),
                1.0 => Ok(true),
                v => Err(Error::Data {
                    origin: origin.to_string(),
                    row: i + base,
                    column: name.clone(),
                    reason: format!("a done flag is 0 or 1, got {v}"),
                }),
            },
            _ => Ok(false),
        }
    };
    let (mut s, mut a, mut f, mut episode_of) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut summary = EpisodeSummary {
        episodes: by_episode.len(),
        rows: n,
        ..Default::default()
    };
    for (k, (id, rows)) in by_episode.iter_mut().enumerate() {
        rows.sort_by_key(|&(at, _)| at);
        if let Some(w) = rows.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(Error::Data {
                origin: origin.to_string(),
                row: w[1].1 + base,
                column: columns.order.clone().unwrap_or_default(),
                reason: format!(
                    "frame {} of this episode appears twice (also row {})",
                    w[1].0,
                    w[0].1 + base
                ),
            });
        }
        // A gap would pair the frames on either side of it as one step.
        if let (Some(name), Some(w)) = (
            &columns.order,
            rows.windows(2).find(|w| w[1].0 != w[0].0 + 1),
        ) {
            return Err(Error::Data {
                origin: origin.to_string(),
                row: w[1].1 + base,
                column: name.clone(),
                reason: format!(
                    "episode {id}: frame {} follows frame {} (row {}): the frames of an episode \
                     are consecutive, and a step across the gap would be a wrong transition",
                    w[1].0,
                    w[0].0,
                    w[0].1 + base
                ),
            });
        }
        let dones = rows
            .iter()
            .map(|&(_, i)| flagged(i))
            .collect::<Result<Vec<bool>>>()?;
        for p in 0..rows.len() {
            if p + horizon >= rows.len() {
                summary.at_episode_end += 1;
                continue;
            }
            if dones[p..p + horizon].iter().any(|&d| d) {
                summary.across_done += 1;
                continue;
            }
            let (now, then) = (rows[p].1, rows[p + horizon].1);
            let (x, y) = (states.row(now), states.row(then));
            s.extend_from_slice(x);
            for &(_, i) in &rows[p..p + horizon] {
                a.extend_from_slice(actions.row(i));
            }
            match label {
                Label::NextState => f.extend_from_slice(y),
                Label::Delta => f.extend(y.iter().zip(x).map(|(y, x)| y - x)),
            }
            episode_of.push(k);
        }
    }
    summary.transitions = episode_of.len();
    let suffix = |name: &str, q: usize| match horizon {
        1 => name.to_string(),
        _ => format!("{name}@{q}"),
    };
    let action_names = (0..horizon)
        .flat_map(|q| actions.names().iter().map(move |n| suffix(n, q)))
        .collect();
    let target_names = states
        .names()
        .iter()
        .map(|n| match (label, horizon) {
            (Label::Delta, 1) => format!("d_{n}"),
            (Label::Delta, k) => format!("d{k}_{n}"),
            (Label::NextState, k) => format!("{n}@+{k}"),
        })
        .collect();
    let data = Dataset::with_origin(
        Table::new(states.names().to_vec(), s)?,
        Table::new(action_names, a)?,
        Table::new(target_names, f)?,
        origin.to_string(),
    )?;
    Ok(Transitions {
        data,
        episode_of,
        summary,
    })
}

impl Transitions {
    /// Reads an episode log from a CSV file and builds its transitions; errors name the
    /// file, row and column.
    pub fn from_csv(
        path: impl AsRef<Path>,
        columns: &EpisodeColumns,
        label: Label,
        horizon: usize,
    ) -> Result<Self> {
        let path = path.as_ref();
        let extra: Vec<String> = std::iter::once(columns.episode.clone())
            .chain(columns.order.clone())
            .chain(columns.done.clone())
            .collect();
        let read = Dataset::from_csv(
            path,
            &Columns {
                state: columns.state.clone(),
                action: columns.action.clone(),
                target: extra,
            },
        )?;
        let meta = read.table(super::Block::Target);
        let col = |j: usize| -> Vec<f32> { (0..read.len()).map(|i| meta.row(i)[j]).collect() };
        let episode = col(0);
        let mut j = 1;
        let order = columns.order.as_ref().map(|_| {
            j += 1;
            col(j - 1)
        });
        let done = columns.done.as_ref().map(|_| col(j));
        check_horizon(horizon, episode.len(), &path.display().to_string())?;
        transitions(
            read.table(super::Block::State),
            read.table(super::Block::Action),
            &episode,
            order.as_deref(),
            done.as_deref(),
            columns,
            label,
            horizon,
            Origin {
                name: &path.display().to_string(),
                first_row: 2,
            },
        )
    }

    /// Reads an episode log of NumPy arrays and builds its transitions: an `.npz` archive
    /// as `np.savez` writes it, or a folder of `<name>.npy` files. Each name in
    /// `columns` is an array of one value per time step (1-D), or for `state` and
    /// `action` also a 2-D array of several (`(T, d)`, its columns named `name[j]`).
    /// Errors name the file, the array and the index.
    pub fn from_npz(
        path: impl AsRef<Path>,
        columns: &EpisodeColumns,
        label: Label,
        horizon: usize,
    ) -> Result<Self> {
        let path = path.as_ref();
        let arrays = super::npz::Arrays::open(path)?;
        check_horizon(
            horizon,
            arrays.len_of(&columns.episode)?,
            &path.display().to_string(),
        )?;
        let origin = format!("{} (rows are array indices from 0)", path.display());
        Self::from_arrays(&arrays, &origin, columns, label, horizon)
    }

    pub(crate) fn from_arrays(
        arrays: &super::npz::Arrays,
        origin: &str,
        columns: &EpisodeColumns,
        label: Label,
        horizon: usize,
    ) -> Result<Self> {
        let n = arrays.len_of(&columns.episode)?;
        let (states, actions) = (
            arrays.table(&columns.state, n)?,
            arrays.table(&columns.action, n)?,
        );
        let episode = arrays.vector(&columns.episode, n)?;
        let order = columns
            .order
            .as_ref()
            .map(|o| arrays.vector(o, n))
            .transpose()?;
        let done = columns
            .done
            .as_ref()
            .map(|d| arrays.vector(d, n))
            .transpose()?;
        transitions(
            &states,
            &actions,
            &episode,
            order.as_deref(),
            done.as_deref(),
            columns,
            label,
            horizon,
            Origin {
                name: origin,
                first_row: 0,
            },
        )
    }

    /// Reads an episode log by its name: a folder with `meta/info.json` is a LeRobot
    /// data set ([`Transitions::from_lerobot`]), a file ending in `.parquet` one Parquet
    /// file, another folder or a file ending in `.npz` NumPy ([`Transitions::from_npz`]),
    /// anything else CSV. Without the `parquet` feature the first two are refused.
    pub fn from_path(
        path: impl AsRef<Path>,
        columns: &EpisodeColumns,
        label: Label,
        horizon: usize,
    ) -> Result<Self> {
        let path = path.as_ref();
        let has = |ext: &str| {
            path.extension()
                .is_some_and(|e| e.eq_ignore_ascii_case(ext))
        };
        let lerobot = path
            .join("meta")
            .join("info.json")
            .symlink_metadata()
            .is_ok();
        if lerobot || has("parquet") {
            #[cfg(feature = "parquet")]
            return match lerobot {
                true => Self::from_lerobot(path, columns, label, horizon),
                false => Self::from_parquet(path, columns, label, horizon),
            };
            #[cfg(not(feature = "parquet"))]
            return Err(Error::invalid(
                path.display().to_string(),
                "Parquet (and LeRobot data sets) need suffice's `parquet` feature, which this build lacks",
            ));
        }
        if path.is_dir() || has("npz") {
            Self::from_npz(path, columns, label, horizon)
        } else {
            Self::from_csv(path, columns, label, horizon)
        }
    }

    /// Each label replaced by `label(s_t, a, s_{t+k})`: the transitions must carry the
    /// next state as their label (built with [`Label::NextState`]). `name` names the
    /// function in errors: a row of another width than its names, or a value that is not
    /// finite.
    pub fn relabel(self, label: &LabelFn, name: &str) -> Result<Self> {
        let (s, a, next) = (
            self.data.table(super::Block::State),
            self.data.table(super::Block::Action),
            self.data.table(super::Block::Target),
        );
        let width = label.names.len();
        let mut values = Vec::with_capacity(self.data.len() * width);
        let origin = format!("{} (rows are transitions from 0)", self.data.origin());
        for i in 0..self.data.len() {
            let row = (label.f)(s.row(i), a.row(i), next.row(i));
            if row.len() != width {
                return Err(Error::Data {
                    origin,
                    row: i,
                    column: format!("label function `{name}`"),
                    reason: format!(
                        "gave {} values for the {width} columns {:?}",
                        row.len(),
                        label.names
                    ),
                });
            }
            if let Some(j) = row.iter().position(|v| !v.is_finite()) {
                return Err(Error::Data {
                    origin,
                    row: i,
                    column: label.names[j].clone(),
                    reason: format!("label function `{name}` gave {}", row[j]),
                });
            }
            values.extend(row);
        }
        let data = Dataset::with_origin(
            s.clone(),
            a.clone(),
            Table::new(label.names.clone(), values)?,
            self.data.origin().to_string(),
        )?;
        Ok(Transitions { data, ..self })
    }

    /// The same transitions with each label replaced by its residual against an analytic
    /// model, `f − base(s, a)` (`base` takes the model input, state and action side by
    /// side, and gives the label's width): what a residual model of the dynamics learns.
    /// The columns are named `r_<label column>`; `name` names the base in errors.
    pub fn residual_against(self, base: &dyn candle_core::Module, name: &str) -> Result<Self> {
        let width = self.data.dim(super::Block::Target);
        let mut r = Vec::with_capacity(self.data.len() * width);
        for batch in self.data.chunks(4096, &candle_core::Device::Cpu) {
            let batch = batch?;
            let predicted = base.forward(batch.input())?;
            if predicted.dims() != batch.target().dims() {
                return Err(Error::Shape {
                    context: format!("analytic base `{name}`"),
                    reason: format!(
                        "gives {:?} for labels of shape {:?}",
                        predicted.dims(),
                        batch.target().dims()
                    ),
                });
            }
            let d = (batch.target() - predicted.to_dtype(candle_core::DType::F32)?)?;
            r.extend(d.flatten_all()?.to_vec1::<f32>()?);
        }
        let target = self.data.table(super::Block::Target);
        if let Some(k) = r.iter().position(|v| !v.is_finite()) {
            return Err(Error::Data {
                origin: format!("{} (rows are transitions from 0)", self.data.origin()),
                row: k / width.max(1),
                column: target.names()[k % width.max(1)].clone(),
                reason: format!("the residual against `{name}` is not finite ({})", r[k]),
            });
        }
        let names = target.names().iter().map(|n| format!("r_{n}")).collect();
        let data = Dataset::with_origin(
            self.data.table(super::Block::State).clone(),
            self.data.table(super::Block::Action).clone(),
            Table::new(names, r)?,
            self.data.origin().to_string(),
        )?;
        Ok(Transitions { data, ..self })
    }

    /// Splits whole episodes off for evaluation: a share `fraction` of the episodes,
    /// drawn with `seed` (transitions of one episode are never on both sides).
    pub fn split_by_episode(&self, fraction: f64, seed: u64) -> Result<(Dataset, Dataset)> {
        if !(0.0..1.0).contains(&fraction) {
            return Err(Error::invalid(
                "held_out",
                format!("expected a fraction in [0, 1), got {fraction}"),
            ));
        }
        let episodes = self.summary.episodes;
        let mut ids: Vec<usize> = (0..episodes).collect();
        crate::rng::Rng::seed_from(seed).shuffle(&mut ids);
        let held = (fraction * episodes as f64).round() as usize;
        let mut out = vec![false; episodes];
        for &e in &ids[..held.min(episodes)] {
            out[e] = true;
        }
        let (mut train, mut test) = (Vec::new(), Vec::new());
        for (i, &e) in self.episode_of.iter().enumerate() {
            if out[e] { test.push(i) } else { train.push(i) }
        }
        Ok((self.data.subset(&train)?, self.data.subset(&test)?))
    }
}
