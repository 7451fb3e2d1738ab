//! CSV input and output of data sets.
//!
//! The format is plain: a header of column names, then one row of numbers per sample,
//! separated by commas. Columns not named in [`Columns`] (task metadata, say) are skipped.

use super::{Block, Dataset, Table};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::Path;

/// Which CSV columns form the state, the action and the target.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Columns {
    /// State columns, in order.
    #[serde(default)]
    pub state: Vec<String>,
    /// Action columns, in order.
    #[serde(default)]
    pub action: Vec<String>,
    /// Target columns, in order.
    pub target: Vec<String>,
}

impl Columns {
    /// Column selection from three lists of names.
    pub fn new<S: Into<String>>(
        state: impl IntoIterator<Item = S>,
        action: impl IntoIterator<Item = S>,
        target: impl IntoIterator<Item = S>,
    ) -> Self {
        let v = |it: &mut dyn Iterator<Item = S>| it.map(Into::into).collect();
        Columns {
            state: v(&mut state.into_iter()),
            action: v(&mut action.into_iter()),
            target: v(&mut target.into_iter()),
        }
    }

    fn blocks(&self) -> [(Block, &Vec<String>); 3] {
        [
            (Block::State, &self.state),
            (Block::Action, &self.action),
            (Block::Target, &self.target),
        ]
    }
}

/// The longest line a data file may have: a file without line breaks (or a sparse file
/// of zeros) is refused at this length instead of filling memory.
const MAX_LINE: usize = 1 << 20;

/// Why [`Guard`] stopped reading, at which line.
#[derive(Debug)]
struct Refused {
    line: usize,
    reason: &'static str,
}

impl std::fmt::Display for Refused {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.reason)
    }
}

impl std::error::Error for Refused {}

/// A reader that refuses what is not line-based text (UTF-16, NUL bytes, endless lines)
/// and keeps the offsets of the line breaks the parser has not passed yet, for row numbers
/// that count blank lines (the `csv` crate's own line count skips them).
struct Guard<R> {
    inner: R,
    line: usize,
    since_break: usize,
    start: bool,
    offset: u64,
    breaks: std::collections::VecDeque<u64>,
    passed: usize,
}

impl<R> Guard<R> {
    /// The 1-based line of the byte at `offset` (offsets asked for never decrease).
    fn line_at(&mut self, offset: u64) -> usize {
        while self.breaks.front().is_some_and(|&b| b < offset) {
            self.breaks.pop_front();
            self.passed += 1;
        }
        self.passed + 1
    }
}

impl<R: Read> Read for Guard<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        let refuse = |line, reason| {
            Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                Refused { line, reason },
            ))
        };
        if self.start && n >= 2 {
            self.start = false;
            if buf[..2] == [0xFF, 0xFE] || buf[..2] == [0xFE, 0xFF] {
                return refuse(1, "UTF-16 text: save the file as UTF-8");
            }
        }
        for &b in &buf[..n] {
            self.offset += 1;
            match b {
                0 => {
                    return refuse(
                        self.line,
                        "a NUL byte: not a text file (UTF-16? save it as UTF-8)",
                    );
                }
                b'\n' => {
                    self.line += 1;
                    self.since_break = 0;
                    self.breaks.push_back(self.offset - 1);
                }
                _ => {
                    self.since_break += 1;
                    if self.since_break > MAX_LINE {
                        return refuse(self.line, "a line longer than 1 MiB: not a CSV file");
                    }
                }
            }
        }
        Ok(n)
    }
}

impl Dataset {
    /// Reads a data set from a CSV file with a header row.
    ///
    /// A missing column, a row of the wrong width, a field that is not a number, or a
    /// value that is not finite is an [`Error::Data`] naming the file, row and column. A
    /// UTF-8 byte-order mark, quoted fields and CRLF line ends are read as expected; a
    /// path that is not a regular file, and a file that is not text, are refused.
    pub fn from_csv(path: impl AsRef<Path>, columns: &Columns) -> Result<Self> {
        Self::read_csv_file(path.as_ref(), columns, None)
    }

    /// The first `rows` rows of a CSV file (a dry run checks columns and widths on them).
    pub fn from_csv_head(path: impl AsRef<Path>, columns: &Columns, rows: usize) -> Result<Self> {
        Self::read_csv_file(path.as_ref(), columns, Some(rows))
    }

    fn read_csv_file(path: &Path, columns: &Columns, limit: Option<usize>) -> Result<Self> {
        let file = crate::io::open_regular(path, u64::MAX)?;
        let reader = std::io::BufReader::with_capacity(1 << 16, file);
        read_csv(reader, columns, &path.display().to_string(), limit)
    }

    /// Parses CSV text; `origin` names it in errors.
    pub fn parse_csv(text: &str, columns: &Columns, origin: &str) -> Result<Self> {
        read_csv(text.as_bytes(), columns, origin, None)
    }

    /// The data set as CSV text: state, action and target columns with their names.
    pub fn to_csv(&self) -> String {
        let tables = [&self.state, &self.action, &self.target];
        let names: Vec<&str> = tables
            .iter()
            .flat_map(|t| t.names.iter().map(String::as_str))
            .collect();
        let mut out = names.join(",");
        out.push('\n');
        for i in 0..self.len() {
            let row: Vec<String> = tables
                .iter()
                .flat_map(|t| t.row(i).iter().map(|v| v.to_string()))
                .collect();
            out.push_str(&row.join(","));
            out.push('\n');
        }
        out
    }

    /// Writes the data set as CSV, atomically.
    pub fn save_csv(&self, path: impl AsRef<Path>) -> Result<()> {
        crate::io::write_atomic(path.as_ref(), self.to_csv().as_bytes())
    }

    /// The column selection that reads back what [`Dataset::to_csv`] wrote.
    pub fn columns(&self) -> Columns {
        Columns {
            state: self.state.names.clone(),
            action: self.action.names.clone(),
            target: self.target.names.clone(),
        }
    }
}

/// Where rows come from, for errors that name the file, row and column.
struct Origin<'a>(&'a str);

impl Origin<'_> {
    fn err(&self, row: usize, column: &str, reason: String) -> Error {
        Error::Data {
            origin: self.0.to_string(),
            row,
            column: column.to_string(),
            reason,
        }
    }

    fn csv_error(&self, e: ::csv::Error) -> Error {
        let row = e.position().map_or(0, |p| p.line() as usize);
        match e.into_kind() {
            ::csv::ErrorKind::Io(io) => {
                match io.get_ref().and_then(|r| r.downcast_ref::<Refused>()) {
                    Some(r) => self.err(r.line, "<file>", r.reason.to_string()),
                    None => Error::io(self.0, io),
                }
            }
            kind => self.err(row, "<file>", format!("{kind:?}")),
        }
    }

    /// The positions in `header` of each block's columns: each named exactly once.
    fn picks(&self, header: &[String], columns: &Columns) -> Result<Vec<Vec<usize>>> {
        let shown = || {
            let mut names: Vec<String> =
                header.iter().take(8).map(|h| crate::io::quote(h)).collect();
            if header.len() > 8 {
                names.push(format!("… {} more", header.len() - 8));
            }
            names.join(", ")
        };
        let mut picks: Vec<Vec<usize>> = Vec::new();
        for (_, names) in columns.blocks() {
            let mut idx = Vec::with_capacity(names.len());
            for name in names {
                let found: Vec<usize> = (0..header.len()).filter(|&j| header[j] == *name).collect();
                match found.as_slice() {
                    [j] => idx.push(*j),
                    [] => {
                        return Err(self.err(
                            1,
                            name,
                            format!("no such column in the header ({})", shown()),
                        ));
                    }
                    _ => {
                        return Err(self.err(1, name, "the header names this column twice".into()));
                    }
                }
            }
            picks.push(idx);
        }
        Ok(picks)
    }

    /// A field as a finite `f32`.
    fn number(&self, field: &[u8], row: usize, column: &str) -> Result<f32> {
        let v: f32 = std::str::from_utf8(field)
            .ok()
            .and_then(|t| t.parse().ok())
            .ok_or_else(|| {
                let text = String::from_utf8_lossy(field);
                self.err(
                    row,
                    column,
                    format!("`{}` is not a number", crate::io::quote(&text)),
                )
            })?;
        if !v.is_finite() {
            return Err(self.err(row, column, format!("value {v} is not finite")));
        }
        Ok(v)
    }
}

fn read_csv<R: Read>(
    reader: R,
    columns: &Columns,
    origin: &str,
    limit: Option<usize>,
) -> Result<Dataset> {
    let at = Origin(origin);
    let guard = Guard {
        inner: reader,
        line: 1,
        since_break: 0,
        start: true,
        offset: 0,
        breaks: Default::default(),
        passed: 0,
    };
    let mut rdr = ::csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(::csv::Trim::All)
        .from_reader(guard);
    let header: Vec<String> = rdr
        .byte_headers()
        .map_err(|e| at.csv_error(e))?
        .iter()
        .map(|f| {
            String::from_utf8_lossy(f)
                .trim_start_matches('\u{feff}')
                .to_string()
        })
        .collect();
    if header.iter().all(String::is_empty) {
        return Err(at.err(1, "<header>", "the file is empty".into()));
    }
    let picks = at.picks(&header, columns)?;
    let mut values: Vec<Vec<f32>> = vec![Vec::new(); 3];
    let mut record = ::csv::ByteRecord::new();
    let mut rows = 0;
    while limit.is_none_or(|l| rows < l)
        && rdr
            .read_byte_record(&mut record)
            .map_err(|e| at.csv_error(e))?
    {
        // The line of the record's last byte: its start may lie before skipped blank lines.
        let end = rdr.position().byte().saturating_sub(1);
        let row = rdr.get_mut().line_at(end);
        if record.iter().all(<[u8]>::is_empty) {
            continue;
        }
        if record.len() != header.len() {
            return Err(at.err(
                row,
                "<row>",
                format!("expected {} fields, found {}", header.len(), record.len()),
            ));
        }
        for (k, idx) in picks.iter().enumerate() {
            for &j in idx {
                values[k].push(at.number(&record[j], row, &header[j])?);
            }
        }
        rows += 1;
    }
    let mut tables = columns
        .blocks()
        .into_iter()
        .zip(values)
        .map(|((_, names), vals)| Table::new(names.clone(), vals));
    let mut next = || {
        tables
            .next()
            .unwrap_or_else(|| Table::new(Vec::new(), Vec::new()))
    };
    let (s, a, t) = (next()?, next()?, next()?);
    Dataset::with_origin(s, a, t, origin.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cols() -> Columns {
        Columns::new(["x"], ["u"], ["y"])
    }

    #[test]
    fn parses_and_skips_other_columns() {
        let d = Dataset::parse_csv("task,x,u,y\n7,1,2,3\n8,4,5,6\n", &cols(), "t.csv").unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(d.table(Block::Target).values(), &[3.0, 6.0]);
        assert_eq!(d.table(Block::Input).row(1), &[4.0]);
    }

    #[test]
    fn errors_name_row_and_column() {
        let cases = [
            ("x,u\n1,2\n", "row 1, column `y`"),
            ("x,u,y\n1,2,3\n1,2\n", "row 3, column `<row>`"),
            ("x,u,y\n1,abc,3\n", "row 2, column `u`"),
            ("x,u,y\n1,2,3\n\n4,5,NaN\n", "row 4, column `y`"),
            ("x,u,y\n1,2,inf\n", "row 2, column `y`"),
            ("x,u,y\r\n1,2,3\r\n1,\"q\",3\r\n", "row 3, column `u`"),
            (
                "\u{feff}s,u,y\n1,2,3\n",
                "no such column in the header (s, u, y)",
            ),
            (
                "x,u,y\n1,2,3\n1,\u{0}2,3\n",
                "row 3, column `<file>`: a NUL byte",
            ),
        ];
        for (text, want) in cases {
            let msg = Dataset::parse_csv(text, &cols(), "t.csv")
                .unwrap_err()
                .to_string();
            assert!(
                msg.starts_with("t.csv") && msg.contains(want),
                "{text:?}: {msg}"
            );
        }
    }

    #[test]
    fn reads_bom_quotes_and_crlf() {
        let text = "\u{feff}task,x,\"u\",y\r\n7,\"1.5\", 2 ,3\r\n\r\n8,4,5,\"6\"\r\n";
        let d = Dataset::parse_csv(text, &cols(), "t.csv").unwrap();
        assert_eq!(d.table(Block::State).values(), &[1.5, 4.0]);
        assert_eq!(d.table(Block::Target).values(), &[3.0, 6.0]);
    }

    #[test]
    fn refuses_utf16_and_endless_lines_with_bounded_quotes() {
        let utf16: Vec<u8> = [0xFF, 0xFE]
            .into_iter()
            .chain("x,u,y\n".bytes().flat_map(|b| [b, 0]))
            .collect();
        let msg = read_csv(utf16.as_slice(), &cols(), "t.csv", None)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("row 1") && msg.contains("UTF-16"), "{msg}");
        let long = vec![b'a'; MAX_LINE + 10];
        let msg = read_csv(long.as_slice(), &cols(), "t.csv", None)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("longer than 1 MiB") && msg.len() < 200,
            "{msg}"
        );
        let text = format!("x,u,y\n1,{},3\n", "9".repeat(5000) + "z");
        let msg = Dataset::parse_csv(&text, &cols(), "t.csv")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("row 2, column `u`") && msg.len() < 200,
            "{msg}"
        );
    }

    #[test]
    fn round_trips_through_text() {
        let d = Dataset::from_rows(&[[0.5f32, -1.25]], &[[3.0f32]], &[[1e-7f32]]).unwrap();
        let back = Dataset::parse_csv(&d.to_csv(), &d.columns(), "<memory>").unwrap();
        assert_eq!(back, d);
    }
}
