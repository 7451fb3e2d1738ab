//! Data sets of `(s, a, f(s, a))` tuples and mini-batches of them.
//!
//! A [`Dataset`] holds three named blocks of columns, state, action and target, as `f32`
//! rows on the host. A [`Batch`] is a set of rows moved to a candle [`Device`]; a
//! [`Sampler`] draws seeded, shuffled batches epoch by epoch.

mod batch;
#[cfg(feature = "parquet")]
pub mod convert;
mod csv;
pub mod episodes;
#[cfg(feature = "parquet")]
pub mod lerobot;
mod npy_size;
mod npz;
#[cfg(feature = "parquet")]
mod parquet;
#[cfg(feature = "parquet")]
mod parquet_pages;
mod row_file;
mod rows;
mod safetensors_io;
pub mod synthetic;

pub use batch::{Batch, Order, Sampler, SamplerState};
pub use csv::Columns;
pub use row_file::{RowFile, RowWriter};
pub use rows::{Rows, Source, chunks};

use crate::error::{Error, Result};
use crate::rng::Rng;
use candle_core::Device;
use serde::{Deserialize, Serialize};

/// One of the blocks of a sample, as seen by regions and per-sample functions.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Block {
    /// The state `s`.
    State,
    /// The action `a`.
    Action,
    /// The label `f(s, a)`.
    Target,
    /// The model input: state and action side by side.
    Input,
}

impl Block {
    /// Lower-case name, as in specs and messages.
    pub fn name(self) -> &'static str {
        match self {
            Block::State => "state",
            Block::Action => "action",
            Block::Target => "target",
            Block::Input => "input",
        }
    }
}

/// A block of named columns, stored row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    names: Vec<String>,
    values: Vec<f32>,
}

impl Table {
    /// A table from column names and row-major values.
    pub fn new(names: Vec<String>, values: Vec<f32>) -> Result<Self> {
        if names.is_empty() {
            if !values.is_empty() {
                return Err(Error::invalid(
                    "table",
                    "values given for a table with no columns",
                ));
            }
        } else if !values.len().is_multiple_of(names.len()) {
            return Err(Error::Shape {
                context: "table".into(),
                reason: format!(
                    "{} values do not fill rows of {} columns",
                    values.len(),
                    names.len()
                ),
            });
        }
        Ok(Table { names, values })
    }

    /// A table from rows, with columns named `prefix0`, `prefix1`, ...
    pub fn from_rows<R: AsRef<[f32]>>(prefix: &str, rows: &[R]) -> Result<Self> {
        let dim = rows.first().map_or(0, |r| r.as_ref().len());
        let mut values = Vec::with_capacity(rows.len() * dim);
        for (i, r) in rows.iter().enumerate() {
            let r = r.as_ref();
            if r.len() != dim {
                return Err(Error::Data {
                    origin: "<memory>".into(),
                    row: i + 1,
                    column: format!("{prefix}*"),
                    reason: format!("expected {dim} values, found {}", r.len()),
                });
            }
            values.extend_from_slice(r);
        }
        let names = (0..dim).map(|j| format!("{prefix}{j}")).collect();
        Table::new(names, values)
    }

    /// Number of columns.
    pub fn dim(&self) -> usize {
        self.names.len()
    }

    /// Column names.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// All values, row-major.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// Row `i`.
    pub fn row(&self, i: usize) -> &[f32] {
        let d = self.dim();
        &self.values[i * d..(i + 1) * d]
    }

    fn rows(&self) -> usize {
        self.values.len().checked_div(self.dim()).unwrap_or(0)
    }

    fn gather(&self, indices: &[usize]) -> Vec<f32> {
        let mut out = vec![0.0; indices.len() * self.dim()];
        self.gather_into(indices, &mut out, 0);
        out
    }

    /// Copies row `indices[r]` into row `r` of `out` (of `indices.len()` equal rows) at
    /// column `at`. Rows are a few values wide, and a `memcpy` call per row costs more
    /// than its copy, so widths up to 16 copy as fixed-size arrays, inline.
    fn gather_into(&self, indices: &[usize], out: &mut [f32], at: usize) {
        let stride = out.len().checked_div(indices.len()).unwrap_or(0);
        if stride == 0 {
            return;
        }
        fn fixed<const W: usize>(
            values: &[f32],
            ix: &[usize],
            out: &mut [f32],
            s: usize,
            at: usize,
        ) {
            let (rows, _) = values.as_chunks::<W>();
            for (dst, &i) in out.chunks_exact_mut(s).zip(ix) {
                dst[at..at + W].copy_from_slice(&rows[i]);
            }
        }
        macro_rules! widths {
            ($($w:literal)*) => {
                match self.dim() {
                    0 => {}
                    $($w => fixed::<$w>(&self.values, indices, out, stride, at),)*
                    d => {
                        for (dst, &i) in out.chunks_exact_mut(stride).zip(indices) {
                            dst[at..at + d].copy_from_slice(self.row(i));
                        }
                    }
                }
            };
        }
        widths!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
    }
}

/// A data set of `(s, a, f(s, a))` tuples.
#[derive(Clone, Debug, PartialEq)]
pub struct Dataset {
    state: Table,
    action: Table,
    target: Table,
    origin: String,
}

impl Dataset {
    /// A data set from its three blocks; every value must be finite and every block must
    /// have the same number of rows. The target block must not be empty.
    pub fn new(state: Table, action: Table, target: Table) -> Result<Self> {
        Self::with_origin(state, action, target, "<memory>".into())
    }

    pub(crate) fn with_origin(
        state: Table,
        action: Table,
        target: Table,
        origin: String,
    ) -> Result<Self> {
        if target.dim() == 0 {
            return Err(Error::invalid(
                "target",
                "a data set needs at least one target column",
            ));
        }
        if state.dim() + action.dim() == 0 {
            return Err(Error::invalid(
                "state",
                "a data set needs at least one input column",
            ));
        }
        let n = target.rows();
        for (block, t) in [("state", &state), ("action", &action)] {
            if t.dim() > 0 && t.rows() != n {
                return Err(Error::Shape {
                    context: "data set".into(),
                    reason: format!("{block} has {} rows, target has {n}", t.rows()),
                });
            }
        }
        let data = Dataset {
            state,
            action,
            target,
            origin,
        };
        data.check_finite()?;
        Ok(data)
    }

    /// A data set from rows of states, actions and targets (columns `s*`, `a*`, `f*`).
    ///
    /// ```
    /// use suffice::prelude::*;
    /// let data = Dataset::from_rows(&[[1.0f32, 2.0]], &[[0.5f32]], &[[3.0f32]])?;
    /// assert_eq!((data.len(), data.dim(Block::Input)), (1, 3));
    /// // Non-finite values are refused with their row and column.
    /// let err = Dataset::from_rows(&[[1.0f32, f32::NAN]], &[[0.5f32]], &[[3.0f32]]).unwrap_err();
    /// assert_eq!(err.to_string(), "<memory>, row 1, column `s1`: value NaN is not finite");
    /// # Ok::<(), suffice::Error>(())
    /// ```
    pub fn from_rows<S, A, T>(states: &[S], actions: &[A], targets: &[T]) -> Result<Self>
    where
        S: AsRef<[f32]>,
        A: AsRef<[f32]>,
        T: AsRef<[f32]>,
    {
        // An empty slice is not "no columns" (rows of width 0 are): it would silently drop
        // the block.
        for (block, rows) in [("states", states.len()), ("actions", actions.len())] {
            if rows != targets.len() {
                return Err(Error::Shape {
                    context: "Dataset::from_rows".into(),
                    reason: format!(
                        "{rows} rows of {block} for {} targets (a block without columns is rows of width 0)",
                        targets.len()
                    ),
                });
            }
        }
        Dataset::new(
            Table::from_rows("s", states)?,
            Table::from_rows("a", actions)?,
            Table::from_rows("f", targets)?,
        )
    }

    fn check_finite(&self) -> Result<()> {
        for t in [&self.state, &self.action, &self.target] {
            let d = t.dim();
            if let Some(k) = t.values.iter().position(|v| !v.is_finite()) {
                return Err(Error::Data {
                    origin: self.origin.clone(),
                    row: k / d + 1,
                    column: t.names[k % d].clone(),
                    reason: format!("value {} is not finite", t.values[k]),
                });
            }
        }
        Ok(())
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.target.rows()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// A CRC-32 of every column's name and every value, block by block: equal for the
    /// same rows in the same order, so a checkpoint can tell its data from other data.
    pub fn checksum(&self) -> u32 {
        let mut h = crc32fast::Hasher::new();
        for t in [&self.state, &self.action, &self.target] {
            for name in t.names() {
                h.update(name.as_bytes());
                h.update(&[0]);
            }
            for v in t.values() {
                h.update(&v.to_le_bytes());
            }
        }
        h.finalize()
    }

    /// Where the data came from (a path or `<memory>`).
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// One block of columns. [`Block::Input`] has no table of its own: it returns the state.
    pub fn table(&self, block: Block) -> &Table {
        match block {
            Block::State | Block::Input => &self.state,
            Block::Action => &self.action,
            Block::Target => &self.target,
        }
    }

    /// Width of a block; for [`Block::Input`], state plus action.
    pub fn dim(&self, block: Block) -> usize {
        match block {
            Block::Input => self.state.dim() + self.action.dim(),
            b => self.table(b).dim(),
        }
    }

    /// The samples at `indices`, in that order.
    pub fn subset(&self, indices: &[usize]) -> Result<Self> {
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.len()) {
            return Err(Error::invalid(
                "indices",
                format!("index {bad} is out of range for {} samples", self.len()),
            ));
        }
        let pick = |t: &Table| Table {
            names: t.names.clone(),
            values: t.gather(indices),
        };
        Ok(Dataset {
            state: pick(&self.state),
            action: pick(&self.action),
            target: pick(&self.target),
            origin: self.origin.clone(),
        })
    }

    /// Rows `indices` of the state, action and target into `out` (each
    /// `(indices.len(), dim)` row-major) and, unless `input` is empty, state and action
    /// side by side into `input`: what concatenating the two along the columns gives.
    /// `input`'s passes run last, on the rows the first two have just brought into cache.
    pub(crate) fn gather_rows(&self, indices: &[usize], out: [&mut [f32]; 3], input: &mut [f32]) {
        let [state, action, target] = out;
        self.state.gather_into(indices, state, 0);
        self.action.gather_into(indices, action, 0);
        self.target.gather_into(indices, target, 0);
        if !input.is_empty() {
            self.state.gather_into(indices, input, 0);
            self.action.gather_into(indices, input, self.state.dim());
        }
    }

    /// A seeded random split into `(train, held_out)` with `held_out_fraction` of the
    /// samples (rounded) held out.
    pub fn split(&self, held_out_fraction: f64, seed: u64) -> Result<(Self, Self)> {
        if !(0.0..1.0).contains(&held_out_fraction) {
            return Err(Error::invalid(
                "held_out_fraction",
                format!("must be in [0, 1), got {held_out_fraction}"),
            ));
        }
        let mut order: Vec<usize> = (0..self.len()).collect();
        Rng::seed_from(seed).shuffle(&mut order);
        let k = (self.len() as f64 * held_out_fraction).round() as usize;
        let (held, train) = order.split_at(k);
        Ok((self.subset(train)?, self.subset(held)?))
    }

    /// The rows at `indices` as a batch of tensors on `device`.
    pub fn batch(&self, indices: &[usize], device: &Device) -> Result<Batch> {
        Batch::gather(self, indices, device)
    }

    /// The whole data set in consecutive batches of at most `chunk` rows, for evaluation.
    pub fn chunks<'a>(
        &'a self,
        chunk: usize,
        device: &'a Device,
    ) -> impl Iterator<Item = Result<Batch>> + 'a {
        rows::chunks(self, chunk, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_finite_value_is_located() {
        let err = Dataset::from_rows(
            &[[0.0f32, 1.0], [2.0, f32::NAN]],
            &[[0.0f32]; 2],
            &[[1.0f32]; 2],
        )
        .unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("row 2") && msg.contains("`s1`"), "{msg}");
    }

    #[test]
    fn split_partitions_the_samples() {
        let s: Vec<[f32; 1]> = (0..10).map(|i| [i as f32]).collect();
        let d = Dataset::from_rows(&s, &s, &s).unwrap();
        let (a, b) = d.split(0.3, 1).unwrap();
        assert_eq!((a.len(), b.len()), (7, 3));
        let mut all: Vec<f32> = a.table(Block::State).values().to_vec();
        all.extend_from_slice(b.table(Block::State).values());
        all.sort_by(f32::total_cmp);
        assert_eq!(all, (0..10).map(|i| i as f32).collect::<Vec<_>>());
    }
}
