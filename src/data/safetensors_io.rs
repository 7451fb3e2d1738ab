//! Safetensors input and output of data sets.
//!
//! A data set is stored as three `f32` tensors, `state`, `action` and `target`, each
//! `(rows, dim)`; the column names go in the header metadata (`state_columns`, ...).

use super::{Block, Dataset, Table};
use crate::error::{Error, Result};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::Path;

const BLOCKS: [Block; 3] = [Block::State, Block::Action, Block::Target];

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
    pub fn to_safetensors(&self, extra: &HashMap<String, String>) -> Result<Vec<u8>> {
        let mut meta = extra.clone();
        let mut bytes: Vec<(String, Vec<u8>, Vec<usize>)> = Vec::new();
        for b in BLOCKS {
            let t = self.table(b);
            meta.insert(format!("{}_columns", b.name()), t.names().join(","));
            let raw: Vec<u8> = t.values().iter().flat_map(|v| v.to_le_bytes()).collect();
            bytes.push((b.name().to_string(), raw, vec![self.len(), t.dim()]));
        }
        let views = bytes
            .iter()
            .map(|(n, raw, shape)| {
                Ok((n.clone(), TensorView::new(Dtype::F32, shape.clone(), raw)?))
            })
            .collect::<std::result::Result<Vec<_>, safetensors::SafeTensorError>>()
            .map_err(|e| Error::invalid("dataset", e.to_string()))?;
        safetensors::tensor::serialize(views, Some(meta))
            .map_err(|e| Error::invalid("dataset", e.to_string()))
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
        let buf = std::fs::read(path).map_err(|e| Error::io(path, e))?;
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
        let extra = HashMap::from([("roll_error".to_string(), "0.1".to_string())]);
        let bytes = d.to_safetensors(&extra).unwrap();
        let (back, meta) = Dataset::parse_safetensors(&bytes, "<memory>").unwrap();
        assert_eq!(back, d);
        assert_eq!(meta["roll_error"], "0.1");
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
