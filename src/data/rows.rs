//! [`Rows`]: what training and evaluation need of a data set, so one held in memory
//! ([`Dataset`]) and one read in place from a file ([`super::RowFile`]) train alike.

use super::{Batch, Block, Dataset, Order, RowFile};
use crate::error::Result;
use candle_core::Device;

/// A source of `(s, a, f)` rows: its size and columns, any rows as a batch, and a
/// checksum of all of it.
pub trait Rows {
    /// Number of rows.
    fn len(&self) -> usize;

    /// Whether there are no rows.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The column names of a block ([`Block::Input`]: the state's).
    fn names(&self, block: Block) -> &[String];

    /// Width of a block; for [`Block::Input`], state plus action.
    fn dim(&self, block: Block) -> usize {
        match block {
            Block::Input => self.names(Block::State).len() + self.names(Block::Action).len(),
            b => self.names(b).len(),
        }
    }

    /// Where the rows come from (a path or `<memory>`).
    fn origin(&self) -> &str;

    /// A CRC-32 of every column's name and every value, block by block (the same for the
    /// same rows, wherever they are held).
    fn checksum(&self) -> u32;

    /// The rows at `indices`, in that order, on `device`.
    fn batch(&self, indices: &[usize], device: &Device) -> Result<Batch>;

    /// The rows `start..end` (clipped to the data) on `device`.
    fn range(&self, start: usize, end: usize, device: &Device) -> Result<Batch>;

    /// The sampler's order a run uses unless told otherwise: a stored permutation for
    /// data in memory, a computed one ([`Order::Keyed`]) for data larger than memory.
    fn preferred_order(&self) -> Order {
        Order::Stored
    }
}

/// All of `data` in consecutive batches of at most `chunk` rows (whole-data evaluations
/// hold one chunk at a time).
pub fn chunks<'a, R: Rows + ?Sized>(
    data: &'a R,
    chunk: usize,
    device: &'a Device,
) -> impl Iterator<Item = Result<Batch>> + 'a {
    let chunk = chunk.max(1);
    let n = data.len();
    (0..n.div_ceil(chunk)).map(move |c| data.range(c * chunk, (c + 1) * chunk, device))
}

impl Rows for Dataset {
    fn len(&self) -> usize {
        Dataset::len(self)
    }

    fn names(&self, block: Block) -> &[String] {
        self.table(block).names()
    }

    fn origin(&self) -> &str {
        Dataset::origin(self)
    }

    fn checksum(&self) -> u32 {
        Dataset::checksum(self)
    }

    fn batch(&self, indices: &[usize], device: &Device) -> Result<Batch> {
        Dataset::batch(self, indices, device)
    }

    fn range(&self, start: usize, end: usize, device: &Device) -> Result<Batch> {
        let end = end.min(Dataset::len(self));
        let idx: Vec<usize> = (start.min(end)..end).collect();
        Dataset::batch(self, &idx, device)
    }
}

/// Rows in memory or a file read in place (a spec's `in_place = true`): what a run
/// trains and validates on.
#[derive(Clone, Debug)]
pub enum Source {
    /// Rows in memory.
    Memory(Dataset),
    /// A data set file read in place.
    InPlace(RowFile),
}

impl From<Dataset> for Source {
    fn from(d: Dataset) -> Self {
        Source::Memory(d)
    }
}

impl From<RowFile> for Source {
    fn from(f: RowFile) -> Self {
        Source::InPlace(f)
    }
}

impl Source {
    fn rows(&self) -> &dyn Rows {
        match self {
            Source::Memory(d) => d,
            Source::InPlace(f) => f,
        }
    }
}

impl Rows for Source {
    fn len(&self) -> usize {
        self.rows().len()
    }

    fn names(&self, block: Block) -> &[String] {
        self.rows().names(block)
    }

    fn origin(&self) -> &str {
        self.rows().origin()
    }

    fn checksum(&self) -> u32 {
        self.rows().checksum()
    }

    fn batch(&self, indices: &[usize], device: &Device) -> Result<Batch> {
        self.rows().batch(indices, device)
    }

    fn range(&self, start: usize, end: usize, device: &Device) -> Result<Batch> {
        self.rows().range(start, end, device)
    }

    fn preferred_order(&self) -> Order {
        self.rows().preferred_order()
    }
}
