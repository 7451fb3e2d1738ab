//! Data sets larger than memory: a data set file (the safetensors layout of
//! [`Dataset::save_safetensors`]) read in place, row by row, never whole; and
//! [`RowWriter`], which writes one row at a time.
//!
//! A batch is read with one positioned read per row and block, so memory holds the
//! batch, not the data: the operating system's page cache (which is not the process's
//! memory) keeps what fits. The whole file is checked once when it is opened: every
//! value finite, its length what the header says, its checksum the one
//! [`Dataset::checksum`] gives for the same rows.

use super::safetensors_io::header;
use super::{Batch, Block, Dataset, Rows};
use crate::error::{Error, Result};
use candle_core::Device;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One block's place in the file.
#[derive(Clone, Debug)]
struct Part {
    names: Vec<String>,
    start: u64,
}

/// A data set file read in place ([`Rows`] for [`crate::solver::ModelLearning`]). A clone
/// shares the open file.
#[derive(Clone, Debug)]
pub struct RowFile {
    file: Arc<File>,
    origin: String,
    rows: usize,
    /// State, action, target.
    parts: [Part; 3],
    checksum: u32,
    metadata: HashMap<String, String>,
}

const BLOCKS: [Block; 3] = [Block::State, Block::Action, Block::Target];
/// Bytes read at a time when the file is scanned.
const SCAN: usize = 1 << 22;

fn index(block: Block) -> usize {
    match block {
        Block::State | Block::Input => 0,
        Block::Action => 1,
        Block::Target => 2,
    }
}

impl RowFile {
    /// Opens a data set file and checks all of it (one pass, a few seconds per GB).
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let origin = path.display().to_string();
        let bad = |reason: String| Error::Data {
            origin: origin.clone(),
            row: 0,
            column: "<header>".into(),
            reason,
        };
        let file = crate::io::open_regular(path, u64::MAX)?;
        let size = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let mut len = [0u8; 8];
        file.read_exact_at(&mut len, 0)
            .map_err(|_| bad(format!("{size} bytes, shorter than a header")))?;
        let n = u64::from_le_bytes(len);
        if !(2..=100_000_000).contains(&n) || n > size - 8 {
            return Err(bad(format!("a header of {n} bytes in a file of {size}")));
        }
        let mut text = vec![0u8; n as usize];
        file.read_exact_at(&mut text, 8)
            .map_err(|e| Error::io(path, e))?;
        let json: serde_json::Map<String, serde_json::Value> =
            serde_json::from_slice(&text).map_err(|e| bad(format!("its header: {e}")))?;
        let metadata: HashMap<String, String> = match json.get("__metadata__") {
            Some(serde_json::Value::Object(m)) => m
                .iter()
                .filter_map(|(k, v)| v.as_str().map(|v| (k.clone(), v.to_string())))
                .collect(),
            _ => HashMap::new(),
        };
        let data_start = 8 + n;
        let mut rows = None;
        let mut parts = Vec::with_capacity(3);
        let mut end_of_data = 0u64;
        let mut ranges: Vec<(u64, u64)> = Vec::with_capacity(3);
        for b in BLOCKS {
            let name = b.name();
            let Some(entry) = json.get(name) else {
                if b == Block::Action {
                    parts.push((
                        Part {
                            names: vec![],
                            start: data_start,
                        },
                        0u64,
                    ));
                    continue;
                }
                return Err(bad(format!("no tensor `{name}`")));
            };
            let dtype = entry.get("dtype").and_then(|v| v.as_str());
            let shape: Vec<u64> = entry
                .get("shape")
                .and_then(|v| v.as_array())
                .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
                .unwrap_or_default();
            let offsets: Vec<u64> = entry
                .get("data_offsets")
                .and_then(|v| v.as_array())
                .map(|a| a.iter().filter_map(|v| v.as_u64()).collect())
                .unwrap_or_default();
            let (&[r, dim], &[a, z], Some("F32")) = (&shape[..], &offsets[..], dtype) else {
                return Err(bad(format!(
                    "`{name}` is not a 2-d F32 tensor with offsets ({entry})"
                )));
            };
            if *rows.get_or_insert(r) != r {
                return Err(bad(format!("`{name}` has {r} rows, the state {rows:?}")));
            }
            let bytes = r.checked_mul(dim).and_then(|v| v.checked_mul(4));
            if bytes.is_none() || z.checked_sub(a) != bytes || z > size {
                return Err(bad(format!(
                    "`{name}` holds bytes {a}..{z} for {r} × {dim} values in a file of {size}"
                )));
            }
            end_of_data = end_of_data.max(z);
            ranges.push((a, z));
            let names: Vec<String> = match metadata.get(&format!("{name}_columns")) {
                Some(s) if !s.is_empty() => s.split(',').map(str::to_string).collect(),
                _ => (0..dim).map(|j| format!("{name}{j}")).collect(),
            };
            if names.len() as u64 != dim {
                return Err(bad(format!(
                    "{} column names for the {dim} columns of `{name}`",
                    names.len()
                )));
            }
            parts.push((
                Part {
                    names,
                    start: data_start + a,
                },
                z - a,
            ));
        }
        // The blocks tile the data, in some order: no overlap, no gap.
        ranges.sort_unstable();
        let mut at = 0;
        for &(a, z) in &ranges {
            if a != at {
                return Err(bad(format!(
                    "its tensors overlap or leave a gap at byte {at} of the data"
                )));
            }
            at = z;
        }
        if data_start.checked_add(end_of_data) != Some(size) {
            return Err(bad(format!(
                "the header describes {} bytes, the file has {size} (cut short or with bytes after its data?)",
                data_start.saturating_add(end_of_data)
            )));
        }
        let rows = usize::try_from(rows.unwrap_or(0)).map_err(|e| bad(e.to_string()))?;
        let checksum = scan(&file, &parts, &origin)?;
        let [s, a, t] = [0, 1, 2].map(|k| parts[k].0.clone());
        if t.names.is_empty() || s.names.len() + a.names.len() == 0 {
            return Err(bad(
                "a data set needs input columns and target columns".into()
            ));
        }
        Ok(RowFile {
            file: Arc::new(file),
            origin,
            rows,
            parts: [s, a, t],
            checksum,
            metadata,
        })
    }

    /// The header's metadata (the column names and what the writer added).
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    /// Rows `indices` of one block, row-major; one read per row.
    fn read_rows(&self, block: usize, indices: &[usize]) -> Result<Vec<f32>> {
        let part = &self.parts[block];
        let d = part.names.len();
        let mut bytes = vec![0u8; 4 * d * indices.len()];
        if d > 0 {
            for (row, &i) in bytes.chunks_exact_mut(4 * d).zip(indices) {
                self.file
                    .read_exact_at(row, part.start + (4 * d * i) as u64)
                    .map_err(|e| Error::io(&self.origin, e))?;
            }
        }
        Ok(floats(&bytes))
    }

    /// Rows `start..end` of one block; one read.
    fn read_range(&self, block: usize, start: usize, end: usize) -> Result<Vec<f32>> {
        let part = &self.parts[block];
        let d = part.names.len();
        let mut bytes = vec![0u8; 4 * d * (end - start)];
        self.file
            .read_exact_at(&mut bytes, part.start + (4 * d * start) as u64)
            .map_err(|e| Error::io(&self.origin, e))?;
        Ok(floats(&bytes))
    }

    /// The whole file in memory, as a [`Dataset`] (for what needs all rows at once).
    pub fn load(&self) -> Result<Dataset> {
        self.head(self.rows)
    }

    /// The first `rows` rows (or all, if fewer) in memory, as a [`Dataset`].
    pub fn head(&self, rows: usize) -> Result<Dataset> {
        let rows = rows.min(self.rows);
        let table = |k: usize| -> Result<super::Table> {
            super::Table::new(self.parts[k].names.clone(), self.read_range(k, 0, rows)?)
        };
        Dataset::with_origin(table(0)?, table(1)?, table(2)?, self.origin.clone())
    }
}

fn floats(bytes: &[u8]) -> Vec<f32> {
    bytes
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Reads every block once: the checksum [`Dataset::checksum`] gives, and the first
/// value that is not finite as an error with its row and column.
fn scan(file: &File, parts: &[(Part, u64)], origin: &str) -> Result<u32> {
    let mut h = crc32fast::Hasher::new();
    let mut buf = vec![0u8; SCAN];
    for (part, bytes) in parts {
        for name in &part.names {
            h.update(name.as_bytes());
            h.update(&[0]);
        }
        let d = part.names.len().max(1);
        let mut done = 0u64;
        while done < *bytes {
            let take = (*bytes - done).min(SCAN as u64) as usize;
            let chunk = &mut buf[..take];
            file.read_exact_at(chunk, part.start + done)
                .map_err(|e| Error::io(origin, e))?;
            h.update(chunk);
            if let Some(k) = chunk
                .chunks_exact(4)
                .position(|c| !f32::from_le_bytes([c[0], c[1], c[2], c[3]]).is_finite())
            {
                let at = (done / 4) as usize + k;
                let value =
                    f32::from_le_bytes(chunk[4 * k..4 * k + 4].try_into().unwrap_or([0; 4]));
                return Err(Error::Data {
                    origin: origin.to_string(),
                    row: at / d + 1,
                    column: part.names[at % d].clone(),
                    reason: format!("value {value} is not finite"),
                });
            }
            done += take as u64;
        }
    }
    Ok(h.finalize())
}

impl Rows for RowFile {
    fn len(&self) -> usize {
        self.rows
    }

    fn names(&self, block: Block) -> &[String] {
        &self.parts[index(block)].names
    }

    fn origin(&self) -> &str {
        &self.origin
    }

    fn checksum(&self) -> u32 {
        self.checksum
    }

    fn batch(&self, indices: &[usize], device: &Device) -> Result<Batch> {
        if let Some(&bad) = indices.iter().find(|&&i| i >= self.rows) {
            return Err(Error::invalid(
                "indices",
                format!("index {bad} is out of range for {} samples", self.rows),
            ));
        }
        let blocks = [0, 1, 2].map(|k| self.read_rows(k, indices));
        let [s, a, t] = blocks;
        Batch::from_host(
            [s?, a?, t?],
            [0, 1, 2].map(|k| self.parts[k].names.len()),
            indices.to_vec(),
            device,
        )
    }

    fn range(&self, start: usize, end: usize, device: &Device) -> Result<Batch> {
        let end = end.min(self.rows);
        let start = start.min(end);
        let [s, a, t] = [0, 1, 2].map(|k| self.read_range(k, start, end));
        Batch::from_host(
            [s?, a?, t?],
            [0, 1, 2].map(|k| self.parts[k].names.len()),
            (start..end).collect(),
            device,
        )
    }

    fn preferred_order(&self) -> super::Order {
        super::Order::Keyed
    }
}

/// Writes a data set file one row at a time, without holding the rows: each block goes
/// to its own temporary file beside `path`, and [`RowWriter::finish`] puts them behind
/// the header in one new file, renamed into place (the file is whole or absent).
#[derive(Debug)]
pub struct RowWriter {
    path: PathBuf,
    names: [Vec<String>; 3],
    parts: Vec<(PathBuf, BufWriter<File>)>,
    rows: usize,
    metadata: BTreeMap<String, String>,
}

impl RowWriter {
    /// A writer of rows with these state, action and target columns.
    pub fn create(
        path: impl AsRef<Path>,
        state: Vec<String>,
        action: Vec<String>,
        target: Vec<String>,
    ) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        if target.is_empty() || state.len() + action.len() == 0 {
            return Err(Error::invalid(
                "columns",
                "a data set needs input columns and target columns",
            ));
        }
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let stem = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        // The header joins names with commas (the safetensors layout's metadata).
        for (b, names) in BLOCKS.iter().zip([&state, &action, &target]) {
            if let Some(n) = names.iter().find(|n| n.contains(',') || n.is_empty()) {
                return Err(Error::invalid(
                    b.name(),
                    format!("column name {n:?}: a name is not empty and holds no comma"),
                ));
            }
        }
        // Made empty first, so Drop removes whichever temporary files were created.
        let mut writer = RowWriter {
            path,
            names: [state, action, target],
            parts: Vec::with_capacity(3),
            rows: 0,
            metadata: BTreeMap::new(),
        };
        for b in BLOCKS {
            let (tmp, f) = crate::io::create_temp(&dir, &format!("{stem}.{}", b.name()))
                .map_err(|e| Error::io(&dir, e))?;
            writer
                .parts
                .push((tmp, BufWriter::with_capacity(1 << 20, f)));
        }
        Ok(writer)
    }

    /// An entry of the header's metadata.
    pub fn metadata(&mut self, key: impl Into<String>, value: impl Into<String>) {
        self.metadata.insert(key.into(), value.into());
    }

    /// Appends one row; a row of the wrong width or with a value that is not finite is an
    /// error naming the row (from 1) and the column.
    pub fn push(&mut self, state: &[f32], action: &[f32], target: &[f32]) -> Result<()> {
        let row = self.rows + 1;
        let blocks = [state, action, target];
        // Every block is checked before any is written: a refused row leaves no trace.
        for (k, values) in blocks.into_iter().enumerate() {
            let names = &self.names[k];
            let located = |column: String, reason: String| Error::Data {
                origin: self.path.display().to_string(),
                row,
                column,
                reason,
            };
            if values.len() != names.len() {
                return Err(located(
                    BLOCKS[k].name().into(),
                    format!("{} values for {} columns", values.len(), names.len()),
                ));
            }
            if let Some(j) = values.iter().position(|v| !v.is_finite()) {
                return Err(located(
                    names[j].clone(),
                    format!("value {} is not finite", values[j]),
                ));
            }
        }
        for (values, (tmp, w)) in blocks.into_iter().zip(&mut self.parts) {
            for v in values {
                w.write_all(&v.to_le_bytes())
                    .map_err(|e| Error::io(tmp.as_path(), e))?;
            }
        }
        self.rows += 1;
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Writes the file and opens it (which checks it).
    pub fn finish(mut self) -> Result<RowFile> {
        let head = header(&mut self.metadata, &self.names, self.rows);
        let dir = self
            .path
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default();
        let dir = if dir.as_os_str().is_empty() {
            PathBuf::from(".")
        } else {
            dir
        };
        let stem = self
            .path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (tmp, out) = crate::io::create_temp(&dir, &stem).map_err(|e| Error::io(&dir, e))?;
        let result = (|| -> std::io::Result<()> {
            let mut out = BufWriter::with_capacity(1 << 20, out);
            out.write_all(&head)?;
            // Name order: action, state, target.
            for k in [1, 0, 2] {
                let (part, w) = &mut self.parts[k];
                w.flush()?;
                let mut f = File::open(part.as_path())?;
                std::io::copy(&mut f, &mut out)?;
            }
            let out = out.into_inner().map_err(|e| e.into_error())?;
            out.sync_all()?;
            std::fs::rename(&tmp, &self.path)
        })();
        if let Err(e) = result {
            let _ = std::fs::remove_file(&tmp);
            return Err(Error::io(&self.path, e));
        }
        RowFile::open(&self.path)
    }
}

impl Drop for RowWriter {
    fn drop(&mut self) {
        for (tmp, _) in &self.parts {
            let _ = std::fs::remove_file(tmp);
        }
    }
}
