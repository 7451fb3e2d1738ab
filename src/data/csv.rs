//! CSV input and output of data sets.
//!
//! The format is plain: a header of column names, then one row of numbers per sample,
//! separated by commas. Columns not named in [`Columns`] (task metadata, say) are skipped.

use super::{Block, Dataset, Table};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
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

impl Dataset {
    /// Reads a data set from a CSV file with a header row.
    ///
    /// A missing column, a row of the wrong width, a field that is not a number, or a
    /// value that is not finite is an [`Error::Data`] naming the file, row and column.
    pub fn from_csv(path: impl AsRef<Path>, columns: &Columns) -> Result<Self> {
        let path = path.as_ref();
        let text = crate::io::read_text(path)?;
        Self::parse_csv(&text, columns, &path.display().to_string())
    }

    /// Parses CSV text; `origin` names it in errors.
    pub fn parse_csv(text: &str, columns: &Columns, origin: &str) -> Result<Self> {
        let data_err = |row: usize, column: &str, reason: String| Error::Data {
            origin: origin.to_string(),
            row,
            column: column.to_string(),
            reason,
        };
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines
            .next()
            .ok_or_else(|| data_err(1, "<header>", "the file is empty".into()))?;
        let header: Vec<&str> = header.split(',').map(str::trim).collect();
        let mut picks: Vec<(Block, Vec<usize>)> = Vec::new();
        for (block, names) in columns.blocks() {
            let mut idx = Vec::with_capacity(names.len());
            for name in names {
                let found: Vec<usize> = (0..header.len()).filter(|&j| header[j] == name).collect();
                match found.as_slice() {
                    [j] => idx.push(*j),
                    [] => {
                        return Err(data_err(
                            1,
                            name,
                            format!("no such column in the header ({})", header.join(", ")),
                        ));
                    }
                    _ => {
                        return Err(data_err(
                            1,
                            name,
                            "the header names this column twice".into(),
                        ));
                    }
                }
            }
            picks.push((block, idx));
        }
        let mut values: Vec<Vec<f32>> = vec![Vec::new(); 3];
        for (line_no, line) in lines {
            let row = line_no + 1;
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != header.len() {
                return Err(data_err(
                    row,
                    "<row>",
                    format!("expected {} fields, found {}", header.len(), fields.len()),
                ));
            }
            for (k, (_, idx)) in picks.iter().enumerate() {
                for &j in idx {
                    let v: f32 = fields[j].parse().map_err(|_| {
                        data_err(row, header[j], format!("`{}` is not a number", fields[j]))
                    })?;
                    if !v.is_finite() {
                        return Err(data_err(row, header[j], format!("value {v} is not finite")));
                    }
                    values[k].push(v);
                }
            }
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
    fn round_trips_through_text() {
        let d = Dataset::from_rows(&[[0.5f32, -1.25]], &[[3.0f32]], &[[1e-7f32]]).unwrap();
        let back = Dataset::parse_csv(&d.to_csv(), &d.columns(), "<memory>").unwrap();
        assert_eq!(back, d);
    }
}
