//! NumPy arrays in, through candle's reader: an `.npz` archive (as `np.savez` writes it,
//! uncompressed) or a folder of `<name>.npy` files; each named array as `f32` columns,
//! with errors that name the file, the array and the index.

use super::Table;
use crate::error::{Error, Result};
use candle_core::{DType, Tensor};
use std::path::{Path, PathBuf};

/// The arrays of one archive or folder.
pub(crate) struct Arrays {
    path: PathBuf,
    arrays: Vec<(String, Tensor)>,
}

impl Arrays {
    /// Reads every array of `path` (an `.npz` file or a folder of `.npy` files).
    pub fn open(path: &Path) -> Result<Self> {
        let bad = |e: String| Error::invalid(path.display().to_string(), e);
        let arrays = if path.is_dir() {
            let mut found = Vec::new();
            let entries = std::fs::read_dir(path).map_err(|e| Error::io(path, e))?;
            for entry in entries {
                let p = entry.map_err(|e| Error::io(path, e))?.path();
                if p.extension().is_some_and(|e| e == "npy") {
                    crate::io::contained_in(path, &p)?;
                    crate::io::check_regular(&p)?;
                    super::npy_size::check_file(&p)?;
                    let name = p
                        .file_stem()
                        .map(|s| s.to_string_lossy().into_owned())
                        .unwrap_or_default();
                    let t = Tensor::read_npy(&p)
                        .map_err(|e| Error::invalid(p.display().to_string(), e.to_string()))?;
                    found.push((name, t));
                }
            }
            found.sort_by(|a, b| a.0.cmp(&b.0));
            found
        } else {
            crate::io::check_regular(path)?;
            super::npy_size::check_archive(path)?;
            Tensor::read_npz(path).map_err(|e| {
                bad(format!(
                    "not a NumPy archive this build reads ({e}); np.savez writes one, np.savez_compressed one it does not"
                ))
            })?
        };
        Ok(Arrays {
            path: path.to_path_buf(),
            arrays,
        })
    }

    /// Arrays from columns read elsewhere (Parquet): `(rows,)` for one value per row,
    /// `(rows, width)` for several.
    #[cfg(feature = "parquet")]
    pub fn from_columns(path: &Path, columns: Vec<super::parquet::Column>) -> Result<Self> {
        let mut arrays = Vec::with_capacity(columns.len());
        for c in columns {
            let rows = c.values.len().checked_div(c.width).unwrap_or(0);
            let t = match c.width {
                1 => Tensor::from_vec(c.values, rows, &candle_core::Device::Cpu)?,
                w => Tensor::from_vec(c.values, (rows, w), &candle_core::Device::Cpu)?,
            };
            arrays.push((c.name, t));
        }
        Ok(Arrays {
            path: path.to_path_buf(),
            arrays,
        })
    }

    fn get(&self, name: &str) -> Result<&Tensor> {
        self.arrays
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, t)| t)
            .ok_or_else(|| {
                let names: Vec<&str> = self.arrays.iter().map(|(n, _)| n.as_str()).collect();
                Error::invalid(
                    self.path.display().to_string(),
                    format!("no array `{name}` (it has {names:?})"),
                )
            })
    }

    /// The number of time steps of array `name`: its first dimension.
    pub fn len_of(&self, name: &str) -> Result<usize> {
        let t = self.get(name)?;
        t.dims().first().copied().ok_or_else(|| {
            Error::invalid(
                self.path.display().to_string(),
                format!("array `{name}` is a scalar, not one value per time step"),
            )
        })
    }

    /// Array `name` as `(columns, values row-major)`, checked: `rows` long, 1-D or 2-D,
    /// every value finite.
    fn values(&self, name: &str, rows: usize) -> Result<(usize, Vec<f32>)> {
        let t = self.get(name)?;
        let origin = self.path.display().to_string();
        let width = match t.dims() {
            [r] if *r == rows => 1,
            [r, d] if *r == rows => *d,
            dims => {
                return Err(Error::invalid(
                    origin,
                    format!(
                        "array `{name}` has shape {dims:?}: expected ({rows},) or ({rows}, d), one row per time step"
                    ),
                ));
            }
        };
        let values = t
            .to_dtype(DType::F32)
            .and_then(|t| t.flatten_all()?.to_vec1::<f32>())
            .map_err(|e| Error::invalid(origin.clone(), format!("array `{name}`: {e}")))?;
        if let Some(k) = values.iter().position(|v| !v.is_finite()) {
            return Err(Error::Data {
                origin: format!("{origin} (rows are array indices from 0)"),
                row: k / width,
                column: match width {
                    1 => name.to_string(),
                    _ => format!("{name}[{}]", k % width),
                },
                reason: format!("not a finite number: {}", values[k]),
            });
        }
        Ok((width, values))
    }

    /// A 1-D array of `rows` values.
    pub fn vector(&self, name: &str, rows: usize) -> Result<Vec<f32>> {
        match self.values(name, rows)? {
            (1, v) => Ok(v),
            (d, _) => Err(Error::invalid(
                self.path.display().to_string(),
                format!("array `{name}` has {d} columns; an id, order or done array has one"),
            )),
        }
    }

    /// The arrays `names` side by side, `rows` rows: a 1-D array is the column `name`,
    /// a 2-D one the columns `name[0]`, `name[1]`, …
    pub fn table(&self, names: &[String], rows: usize) -> Result<Table> {
        let mut parts = Vec::with_capacity(names.len());
        let mut columns = Vec::new();
        for name in names {
            let (width, v) = self.values(name, rows)?;
            match width {
                1 => columns.push(name.clone()),
                _ => columns.extend((0..width).map(|j| format!("{name}[{j}]"))),
            }
            parts.push((width, v));
        }
        let mut values = Vec::with_capacity(rows * columns.len());
        for r in 0..rows {
            for (width, v) in &parts {
                values.extend_from_slice(&v[r * width..(r + 1) * width]);
            }
        }
        Table::new(columns, values)
    }
}
