//! Safetensors input and output of data sets.
//!
//! A data set is stored as three `f32` tensors, `state`, `action` and `target`, each
//! `(rows, dim)`; the column names go in the header metadata (`state_columns`, ...).

use super::{Block, Dataset, Table};
use crate::error::{Error, Result};
use safetensors::tensor::{Dtype, SafeTensors};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

const BLOCKS: [Block; 3] = [Block::State, Block::Action, Block::Target];

fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

/// The length prefix and header of a data set file of `rows` rows with the columns
/// `names` (state, action, target): the column names joined into `meta`, then the
/// tensors in name order (action, state, target), their data in the same order.
pub(crate) fn header(
    meta: &mut BTreeMap<String, String>,
    names: &[Vec<String>; 3],
    rows: usize,
) -> Vec<u8> {
    for (b, n) in BLOCKS.iter().zip(names) {
        meta.insert(format!("{}_columns", b.name()), n.join(","));
    }
    let mut header = String::from("{\"__metadata__\":{");
    let entries: Vec<String> = meta
        .iter()
        .map(|(k, v)| format!("{}:{}", json_string(k), json_string(v)))
        .collect();
    header.push_str(&entries.join(","));
    header.push('}');
    let mut end = 0;
    for (name, dim) in [
        ("action", &names[1]),
        ("state", &names[0]),
        ("target", &names[2]),
    ] {
        let start = end;
        end += 4 * rows * dim.len();
        header.push_str(&format!(
            ",\"{name}\":{{\"dtype\":\"F32\",\"shape\":[{rows},{}],\"data_offsets\":[{start},{end}]}}",
            dim.len()
        ));
    }
    header.push('}');
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let mut out = Vec::with_capacity(8 + header.len());
    out.extend((header.len() as u64).to_le_bytes());
    out.extend(header.as_bytes());
    out
}

fn st_err(origin: &str, block: &str, reason: String) -> Error {
    Error::Data {
        origin: origin.to_string(),
        row: 0,
        column: block.to_string(),
        reason,
    }
}

impl Dataset {
    /// The data set in safetensors format, with `extra` key–value pairs in the metadata.
    ///
    /// Written here rather than by the safetensors crate so that the header's keys come in
    /// sorted order: the same data always give the same bytes.
    pub fn to_safetensors(&self, extra: &HashMap<String, String>) -> Result<Vec<u8>> {
        let mut meta: BTreeMap<String, String> =
            extra.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        let names = [&self.state, &self.action, &self.target].map(|t| t.names().to_vec());
        let header = header(&mut meta, &names, self.len());
        let mut out = Vec::with_capacity(header.len() + 4 * self.len() * self.dim(Block::Input));
        out.extend(header);
        // Tensors in name order (action, state, target), data in the same order.
        for t in [&self.action, &self.state, &self.target] {
            out.extend(t.values().iter().flat_map(|v| v.to_le_bytes()));
        }
        Ok(out)
    }

    /// Writes the data set as safetensors, atomically.
    pub fn save_safetensors(
        &self,
        path: impl AsRef<Path>,
        extra: &HashMap<String, String>,
    ) -> Result<()> {
        crate::io::write_atomic(path.as_ref(), &self.to_safetensors(extra)?)
    }

    /// Reads a data set written by [`Dataset::save_safetensors`] (or any file with `f32`
    /// tensors `state`, `action` and `target`). Returns the data and the header metadata.
    pub fn from_safetensors(path: impl AsRef<Path>) -> Result<(Self, HashMap<String, String>)> {
        let path = path.as_ref();
        let buf = crate::io::read_safetensors(path)?;
        Self::parse_safetensors(&buf, &path.display().to_string())
    }

    /// Parses safetensors bytes; `origin` names them in errors.
    pub fn parse_safetensors(buf: &[u8], origin: &str) -> Result<(Self, HashMap<String, String>)> {
        let st =
            SafeTensors::deserialize(buf).map_err(|e| st_err(origin, "<header>", e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(buf)
            .map_err(|e| st_err(origin, "<header>", e.to_string()))?;
        let meta = header.metadata().clone().unwrap_or_default();
        let mut tables = Vec::with_capacity(3);
        for b in BLOCKS {
            let name = b.name();
            let view = match st.tensor(name) {
                Ok(v) => v,
                Err(_) if b == Block::Action => {
                    tables.push(Table::new(Vec::new(), Vec::new())?);
                    continue;
                }
                Err(e) => return Err(st_err(origin, name, e.to_string())),
            };
            if view.dtype() != Dtype::F32 || view.shape().len() != 2 {
                return Err(st_err(
                    origin,
                    name,
                    format!(
                        "expected a 2-d f32 tensor, found {:?} {:?}",
                        view.dtype(),
                        view.shape()
                    ),
                ));
            }
            let dim = view.shape()[1];
            let values: Vec<f32> = view
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            let names: Vec<String> = match meta.get(&format!("{name}_columns")) {
                Some(s) if !s.is_empty() => s.split(',').map(str::to_string).collect(),
                _ => (0..dim).map(|j| format!("{name}{j}")).collect(),
            };
            if names.len() != dim {
                return Err(st_err(
                    origin,
                    name,
                    format!("{} column names for {dim} columns", names.len()),
                ));
            }
            tables.push(Table::new(names, values)?);
        }
        let mut it = tables.into_iter();
        let (Some(s), Some(a), Some(t)) = (it.next(), it.next(), it.next()) else {
            return Err(st_err(origin, "<header>", "missing blocks".into()));
        };
        Ok((Dataset::with_origin(s, a, t, origin.to_string())?, meta))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_with_metadata() {
        let d = Dataset::from_rows(
            &[[0.5f32, -1.0], [2.0, 3.0]],
            &[[3.0f32], [4.0]],
            &[[1e-7f32], [9.0]],
        )
        .unwrap();
        let extra = HashMap::from([
            ("roll_error".to_string(), "0.1".to_string()),
            ("note".to_string(), "say \"hi\"\\\n".to_string()),
            ("b".to_string(), "1".to_string()),
        ]);
        let bytes = d.to_safetensors(&extra).unwrap();
        assert_eq!(
            bytes,
            d.to_safetensors(&extra.clone()).unwrap(),
            "same data, same bytes"
        );
        let (back, meta) = Dataset::parse_safetensors(&bytes, "<memory>").unwrap();
        assert_eq!(back, d);
        assert_eq!(meta["roll_error"], "0.1");
        assert_eq!(meta["note"], "say \"hi\"\\\n");
    }

    #[test]
    fn non_finite_and_garbage_are_refused() {
        let d = Dataset::from_rows(&[[0.5f32]], &[[3.0f32]], &[[1.0f32]]).unwrap();
        let mut bytes = d.to_safetensors(&HashMap::new()).unwrap();
        let nan = f32::NAN.to_le_bytes();
        let n = bytes.len();
        bytes[n - 4..].copy_from_slice(&nan); // the target block is written last
        let msg = Dataset::parse_safetensors(&bytes, "d.st")
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("d.st") && msg.contains("`f0`") && msg.contains("row 1"),
            "{msg}"
        );
        assert!(Dataset::parse_safetensors(b"not a file", "x").is_err());
    }
}
