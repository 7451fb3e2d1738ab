//! Parquet in (feature `parquet`): the named columns of one file, or of every file of a
//! LeRobot data set's `data/` folder, as `f32`, with errors that name the file, the
//! column and the row. A list-valued column (LeRobot's `observation.state`) is one
//! column per entry, `name[j]`, as a 2-D NumPy array is.

use crate::error::{Error, Result};
use parquet::file::reader::{FileReader, SerializedFileReader};
use parquet::record::Field;
use parquet::schema::types::Type;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// One column read from every file: `width` values per row, row-major.
pub(crate) struct Column {
    pub name: String,
    pub width: usize,
    pub values: Vec<f32>,
}

/// Rows read per file, in the order of the files.
pub(crate) struct Read {
    pub columns: Vec<Column>,
    pub rows_per_file: Vec<usize>,
}

fn bad(path: &Path, reason: impl Into<String>) -> Error {
    Error::invalid(path.display().to_string(), reason)
}

/// A scalar entry as `f32`, or why it is not a number.
fn number(f: &Field) -> std::result::Result<f32, String> {
    Ok(match f {
        Field::Bool(b) => f32::from(u8::from(*b)),
        Field::Byte(v) => f32::from(*v),
        Field::Short(v) => f32::from(*v),
        Field::Int(v) => *v as f32,
        Field::Long(v) => *v as f32,
        Field::UByte(v) => f32::from(*v),
        Field::UShort(v) => f32::from(*v),
        Field::UInt(v) => *v as f32,
        Field::ULong(v) => *v as f32,
        Field::Float16(v) => f32::from(*v),
        Field::Float(v) => *v,
        Field::Double(v) => *v as f32,
        Field::Null => return Err("a missing value (null)".into()),
        other => return Err(format!("`{other}` is not a number")),
    })
}

/// Reads the columns `names` of every file in `files`, one file after the other.
pub(crate) fn read(files: &[PathBuf], names: &[String]) -> Result<Read> {
    let mut columns: Vec<Column> = names
        .iter()
        .map(|n| Column {
            name: n.clone(),
            width: 0,
            values: Vec::new(),
        })
        .collect();
    let mut rows_per_file = Vec::with_capacity(files.len());
    for path in files {
        rows_per_file.push(read_file(path, &mut columns)?);
    }
    Ok(Read {
        columns,
        rows_per_file,
    })
}

/// Appends one file's rows to `columns`; its number of rows.
fn read_file(path: &Path, columns: &mut [Column]) -> Result<usize> {
    read_file_within(path, columns, crate::io::memory_budget())
}

/// [`read_file`] with the memory the declared rows are judged against.
fn read_file_within(path: &Path, columns: &mut [Column], budget: f64) -> Result<usize> {
    let file = crate::io::open_regular(path, u64::MAX)?;
    let mut probe = file.try_clone().map_err(|e| Error::io(path, e))?;
    let file_len = probe.metadata().map_err(|e| Error::io(path, e))?.len();
    let reader = SerializedFileReader::new(file).map_err(|e| {
        bad(
            path,
            format!("not a Parquet file this build reads (uncompressed or Snappy): {e}"),
        )
    })?;
    // The rows the footer declares, judged before any is read: each becomes at least one
    // f32 per column picked, in memory.
    let declared = reader.metadata().file_metadata().num_rows().max(0) as f64;
    let need = declared * columns.len().max(1) as f64 * 4.0;
    if need > budget {
        return Err(bad(
            path,
            format!(
                "its footer declares {declared} rows, at least {need:.3e} bytes in memory, more \
                 than the {budget:.3e} this process can have: a damaged file or one too large \
                 to read whole (convert it a file at a time, `in_place = true`)"
            ),
        ));
    }
    super::parquet_pages::judge(&mut probe, file_len, reader.metadata(), budget)
        .map_err(|e| bad(path, e))?;
    let root = reader
        .metadata()
        .file_metadata()
        .schema_descr()
        .root_schema();
    let mut picked = Vec::with_capacity(columns.len());
    for c in columns.iter() {
        let Some(f) = root.get_fields().iter().find(|f| f.name() == c.name) else {
            let present: Vec<&str> = root.get_fields().iter().map(|f| f.name()).collect();
            return Err(bad(
                path,
                format!("no column `{}` (it has {present:?})", c.name),
            ));
        };
        picked.push(Arc::clone(f));
    }
    let projection = Type::group_type_builder("schema")
        .with_fields(picked)
        .build()
        .map_err(|e| bad(path, e.to_string()))?;
    let origin = format!("{} (rows from 0)", path.display());
    let mut row = 0usize;
    for g in 0..reader.num_row_groups() {
        let group = reader
            .get_row_group(g)
            .map_err(|e| bad(path, format!("row group {g}: {e}")))?;
        let rows = group
            .get_row_iter(Some(projection.clone()))
            .map_err(|e| bad(path, format!("row group {g}: {e}")))?;
        for record in rows {
            let record = record.map_err(|e| bad(path, format!("row {row}: {e}")))?;
            for (c, (_, field)) in columns.iter_mut().zip(record.get_column_iter()) {
                push(c, field, row, &origin)?;
            }
            row += 1;
        }
    }
    Ok(row)
}

/// Appends one entry (a number, or a list of them) to its column, checked.
fn push(c: &mut Column, field: &Field, row: usize, origin: &str) -> Result<()> {
    let located = |column: String, reason: String| Error::Data {
        origin: origin.to_string(),
        row,
        column,
        reason,
    };
    let start = c.values.len();
    match field {
        Field::ListInternal(list) => {
            for (j, e) in list.elements().iter().enumerate() {
                let v = number(e).map_err(|r| located(format!("{}[{j}]", c.name), r))?;
                c.values.push(v);
            }
        }
        f => {
            let v = number(f).map_err(|r| located(c.name.clone(), r))?;
            c.values.push(v);
        }
    }
    let width = c.values.len() - start;
    if width == 0 {
        return Err(located(c.name.clone(), "an empty list".into()));
    }
    if c.width == 0 {
        c.width = width;
    }
    if width != c.width {
        return Err(located(
            c.name.clone(),
            format!(
                "{width} values where the rows before have {} (every row needs the same number)",
                c.width
            ),
        ));
    }
    if let Some(j) = c.values[start..].iter().position(|v| !v.is_finite()) {
        let column = match width {
            1 => c.name.clone(),
            _ => format!("{}[{j}]", c.name),
        };
        return Err(located(
            column,
            format!("not a finite number: {}", c.values[start + j]),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The footer's row count is judged against the memory budget before any row is read.
    #[test]
    fn declared_rows_beyond_the_budget_are_refused_before_reading() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/lerobot/data/chunk-000/episode_000000.parquet");
        let column = || Column {
            name: "episode_index".into(),
            values: Vec::new(),
            width: 0,
        };
        let mut columns = vec![column()];
        let rows = read_file_within(&file, &mut columns, f64::INFINITY).unwrap();
        assert!(rows > 0 && columns[0].values.len() == rows);
        let mut columns = vec![column()];
        let e = read_file_within(&file, &mut columns, 8.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("declares {rows} rows")) && e.contains("more than"),
            "{e}"
        );
        assert!(columns[0].values.is_empty(), "nothing read");
    }
}
