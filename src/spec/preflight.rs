//! What can be known about a run before it starts: that a shared spec does not reach
//! outside its folder, whether its columns and widths fit the data, whether model and
//! data fit in memory, and the fingerprint its checkpoints carry.

use super::Experiment;
use super::data::{SAMPLE_ROWS, data_lines};
use super::schema::DataSpec;
use crate::data::{Block, Dataset, RowFile, Rows};
use crate::error::{Error, Result};
use crate::solver::checkpoint::Fingerprint;
use candle_core::Device;
use std::path::{Component, Path, PathBuf};

/// `p` with `.` and `..` resolved by the text alone (the path need not exist yet).
pub(super) fn normalize(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                if !out.pop() {
                    out.push("..");
                }
            }
            other => out.push(other),
        }
    }
    out
}

/// `p` (relative to the spec `file`) resolved, if it lies inside the spec's folder or the
/// working folder, both by the text of the paths (what does not exist yet counts too) and
/// with the links of what exists followed (a link to a file elsewhere does not count as
/// inside); else what is wrong.
pub(super) fn contained(file: &Path, p: &Path) -> std::result::Result<PathBuf, String> {
    let cwd = std::env::current_dir().map_err(|e| format!("no working folder: {e}"))?;
    let spec_dir = file.parent().unwrap_or(Path::new(""));
    let dir = normalize(&cwd.join(spec_dir));
    let target = normalize(&dir.join(p));
    let outside = || {
        format!(
            "`{}` resolves outside the spec's folder and the working folder",
            crate::io::quote(&p.display().to_string())
        )
    };
    if !(target.starts_with(&dir) || target.starts_with(normalize(&cwd))) {
        return Err(outside());
    }
    let (real, real_dir, real_cwd) = (resolved(&target), resolved(&dir), resolved(&cwd));
    if real.starts_with(&real_dir) || real.starts_with(&real_cwd) {
        Ok(spec_dir.join(p))
    } else {
        Err(format!(
            "{} (through a link, to `{}`)",
            outside(),
            crate::io::quote(&real.display().to_string())
        ))
    }
}

/// `p` with the links of its longest existing part followed; the rest as written.
fn resolved(p: &Path) -> PathBuf {
    let mut existing = p.to_path_buf();
    let mut rest = Vec::new();
    loop {
        if let Ok(real) = existing.canonicalize() {
            return rest
                .iter()
                .rev()
                .fold(real, |acc, c: &std::ffi::OsString| acc.join(c));
        }
        match (
            existing.file_name().map(|n| n.to_os_string()),
            existing.parent(),
        ) {
            (Some(name), Some(parent)) => {
                rest.push(name);
                existing = parent.to_path_buf();
            }
            _ => return p.to_path_buf(),
        }
    }
}

/// What a dry run found (see [`Experiment::preflight`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Preflight {
    /// The data file, where the data come from a file.
    pub data_path: Option<PathBuf>,
    /// Whether that file exists (a missing one is made later, by an example, say).
    pub data_found: bool,
    /// Rows of data (for CSV: the lines after the header, counted without parsing).
    pub rows: Option<u64>,
    /// The model's trainable parameters.
    pub parameters: f64,
    /// Memory training needs, estimated (bytes).
    pub bytes: f64,
    /// Whether the estimate counts the activations: a custom model's are unknown before
    /// it runs, so only its weights, their optimiser state and the data are counted.
    pub activations_counted: bool,
    /// For an episode log, what its transitions were built from and what was dropped.
    pub episodes: Option<crate::data::episodes::EpisodeSummary>,
    /// Memory available on this machine (bytes), where the system says.
    pub available: Option<f64>,
    /// Terms whose region holds none of the first rows read (the data has more: a
    /// warning, not an error).
    pub empty_in_first_rows: Vec<String>,
    /// How many rows the dry run read.
    pub rows_read: usize,
    /// Constraints starting orders of magnitude above their ε on those rows (a warning:
    /// usually a matter of scale).
    pub far_above_epsilon: Vec<super::FarAboveEpsilon>,
}

impl std::fmt::Display for Preflight {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.3e} parameters", self.parameters)?;
        match self.rows {
            Some(r) => write!(f, ", {r} rows")?,
            None => write!(f, ", data not found")?,
        }
        write!(f, ", about {} of tensors to train", bytes(self.bytes))?;
        if !self.activations_counted {
            write!(
                f,
                " (weights and data; the custom model's activations not counted)"
            )?;
        }
        if let Some(a) = self.available {
            write!(f, " ({} available)", bytes(a))?;
        }
        if let Some(e) = &self.episodes {
            write!(f, "; {e}")?;
        }
        Ok(())
    }
}

fn bytes(b: f64) -> String {
    if b >= 1e9 {
        format!("{:.1} GB", b / 1e9)
    } else {
        format!("{:.1} MB", b / 1e6)
    }
}

/// `MemAvailable` from `/proc/meminfo`, in bytes.
fn available_memory() -> Option<f64> {
    crate::io::available_memory()
}

/// What an allocation can have: the memory available where the system says, no more
/// than the process's address-space limit, and beyond `isize::MAX` nothing.
fn memory_limit(available: Option<f64>) -> f64 {
    crate::io::memory_budget_of(available)
}

impl Experiment {
    /// The parameters of the model for data of these widths.
    fn parameters(&self, input: usize, output: usize) -> f64 {
        let widths: Vec<f64> = std::iter::once(input)
            .chain(self.spec.model.hidden.iter().copied())
            .chain(std::iter::once(output))
            .map(|w| w as f64)
            .collect();
        let layers: f64 = widths.windows(2).map(|w| (w[0] + 1.0) * w[1]).sum();
        let slopes: f64 = self.spec.model.hidden.iter().map(|&w| w as f64).sum();
        layers + slopes
    }

    /// Memory to train on `rows` rows of `data`'s widths: weights, gradients and Adam's
    /// two moments, a batch's activations and their gradients, the data and the sampler.
    fn training_bytes<R: Rows + ?Sized>(&self, data: &R, rows: f64) -> (f64, f64) {
        let (input, output) = (data.dim(Block::Input), data.dim(Block::Target));
        let params = self.parameters(input, output);
        let hidden: f64 = self.spec.model.hidden.iter().map(|&w| w as f64).sum();
        let batch_size = self.spec.solver.batch_size as f64;
        let batch = if rows > 0.0 {
            batch_size.min(rows)
        } else {
            batch_size
        };
        let width = (data.dim(Block::State) + data.dim(Block::Action) + output) as f64;
        // Rows read in place stay in their file, and their sampler stores no order.
        let per_row = if self.in_place() {
            0.0
        } else {
            4.0 * width + 8.0
        };
        let bytes =
            16.0 * params + 4.0 * 4.0 * batch * (hidden + (input + output) as f64) + rows * per_row;
        (params, bytes)
    }

    /// Whether the spec reads its data file in place (`data.in_place`).
    pub fn in_place(&self) -> bool {
        matches!(
            self.spec.data,
            DataSpec::Safetensors { in_place: true, .. }
                | DataSpec::Episodes { in_place: true, .. }
        )
    }

    /// Refuses a model (with `rows` rows of data like `data`) that cannot fit in memory,
    /// before anything is allocated: a located error instead of an abort.
    pub(super) fn check_memory<R: Rows + ?Sized>(
        &self,
        data: &R,
        rows: f64,
    ) -> Result<(f64, f64, Option<f64>)> {
        let (params, need) = self.training_bytes(data, rows);
        let available = available_memory();
        let limit = memory_limit(available);
        if need > limit {
            let width = (data.dim(Block::State) + data.dim(Block::Action)) as f64
                + data.dim(Block::Target) as f64;
            let data_bytes = rows * (4.0 * width + 8.0);
            let field = if data_bytes > need / 2.0 {
                "data"
            } else {
                "model.hidden"
            };
            return Err(self.located(
                field,
                format!(
                    "training needs about {} ({params:.3e} parameters, {rows:.3e} rows), more than the {} this machine has available",
                    bytes(need),
                    bytes(limit)
                ),
            ));
        }
        Ok((params, need, available))
    }

    /// Why a region no row lies in is refused.
    pub(crate) const EMPTY_REGION: &str = "the term cannot be measured, so a constraint on it can never count as met; widen \
     the region or check the data";

    /// A dry run: reads the data's header and first rows (without loading a whole CSV
    /// file), checks the spec's columns against them, evaluates every term of the problem
    /// on them with the untrained model (a region's bounds of the wrong width, a column
    /// past a block's end are errors located in the spec), and estimates memory.
    ///
    /// A data file that does not exist yet is reported as not found, not as an error.
    pub fn preflight(&self) -> Result<Preflight> {
        let path = self.data_path();
        if let Some(p) = &path
            && !p.exists()
        {
            return Ok(Preflight {
                data_path: path.clone(),
                data_found: false,
                rows: None,
                parameters: f64::NAN,
                bytes: f64::NAN,
                activations_counted: true,
                episodes: None,
                available: available_memory(),
                empty_in_first_rows: Vec::new(),
                rows_read: 0,
                far_above_epsilon: Vec::new(),
            });
        }
        // A file read in place is opened (and scanned) once: its first rows and its count.
        let in_place_file = match (&self.spec.data, &path) {
            (DataSpec::Safetensors { in_place: true, .. }, Some(p)) => Some(RowFile::open(p)?),
            _ => None,
        };
        let sample = match &in_place_file {
            Some(f) => f.head(SAMPLE_ROWS)?,
            None => self.read_data(true)?,
        };
        let rows = match (&self.spec.data, &path, &in_place_file) {
            (.., Some(f)) => f.len() as f64,
            (DataSpec::Csv { .. }, Some(p), _) if sample.len() == SAMPLE_ROWS => {
                data_lines(p)?.saturating_sub(1) as f64
            }
            (DataSpec::Generated { samples, .. }, ..) => *samples as f64,
            // The frames bound the transitions; `train` counts them.
            #[cfg(feature = "parquet")]
            (DataSpec::Episodes { in_place: true, .. }, Some(p), _) => {
                crate::data::lerobot::info_and_files(p, &[])?.0.total_frames as f64
            }
            _ => sample.len() as f64,
        };
        let (estimated, mut need, available) = self.check_memory(&sample, rows)?;
        self.check_split(rows as usize)?;
        let counted = self.dry_run(&sample)?;
        let far_above_epsilon = self.far_above_epsilon(&sample)?;
        self.check_test(&sample)?;
        // Every row read: a region empty here is empty in the data. Only the first rows
        // read: a region empty in them may fill later (sorted data), so it is a warning.
        let whole = sample.len() as f64 >= rows;
        if whole {
            self.refuse_empty_regions(&sample, "", Self::EMPTY_REGION)?;
        }
        let empty_in_first_rows = match whole {
            true => Vec::new(),
            false => self
                .empty_regions(&sample)?
                .into_iter()
                .map(|(_, n)| n)
                .collect(),
        };
        let custom = self.spec.model.kind == super::schema::ModelKind::Custom;
        // A custom model's size is known once built: weights, gradients and Adam's two
        // moments, 16 bytes per parameter, in place of the MLP formula's.
        let parameters = if custom {
            need += 16.0 * (counted - estimated);
            counted
        } else {
            estimated
        };
        Ok(Preflight {
            data_path: path,
            data_found: true,
            rows: Some(rows as u64),
            parameters,
            bytes: need,
            activations_counted: !custom,
            episodes: self.episode_summary()?,
            available,
            empty_in_first_rows,
            rows_read: sample.len(),
            far_above_epsilon,
        })
    }

    /// The data for training, read once and checked as [`Experiment::preflight`] checks
    /// it: `(train, held_out)`.
    ///
    /// Before the file is read, its size bounds what loading it can take (a CSV value has
    /// at least two bytes of text and becomes four; a safetensors file loads as its size),
    /// so a file that cannot fit is refused without being read. Then the whole data set's
    /// training memory is checked and the problem is evaluated on its first rows.
    pub fn load_checked(&self) -> Result<(Dataset, Dataset)> {
        if self.in_place() {
            return Err(self.located(
                "data.in_place",
                "this data is read in place; this program needs it in memory".into(),
            ));
        }
        self.load_memory_checked()
    }

    pub(super) fn load_memory_checked(&self) -> Result<(Dataset, Dataset)> {
        if let Some(path) = self.data_path() {
            let size = std::fs::metadata(&path)
                .map_err(|e| Error::io(&path, e))?
                .len() as f64;
            let bound = match &self.spec.data {
                DataSpec::Csv { .. } => 2.0 * size,
                _ => size,
            };
            let limit = memory_limit(available_memory());
            if bound > limit {
                return Err(self.located(
                    "data",
                    format!(
                        "reading {} may take up to {}, more than the {} this machine has available",
                        crate::io::quote(&path.display().to_string()),
                        bytes(bound),
                        bytes(limit)
                    ),
                ));
            }
        }
        // An episode log is split by whole episodes.
        let episodes = match self.data_path() {
            Some(p) if matches!(self.spec.data, DataSpec::Episodes { .. }) => {
                self.episodes_at(&p)?
            }
            _ => None,
        };
        let data = match &episodes {
            Some(t) => t.data.clone(),
            None => self.read_data(false)?,
        };
        self.check_memory(&data, data.len() as f64)?;
        self.check_split(data.len())?;
        self.dry_run(&data)?;
        let held = super::data::held_out(&self.spec.data);
        match episodes {
            Some(t) => t.split_by_episode(held, self.spec.solver.seed),
            None => data.split(held, self.spec.solver.seed),
        }
    }

    /// Refuses a held-out fraction that leaves no row of `rows` to train on.
    pub(super) fn check_split(&self, rows: usize) -> Result<()> {
        let h = super::data::held_out(&self.spec.data);
        let held = (rows as f64 * h).round() as usize;
        if rows > 0 && held >= rows {
            return Err(self.located(
                "data.held_out",
                format!("holds out {held} of {rows} rows: none is left to train on"),
            ));
        }
        Ok(())
    }

    /// The test file's first rows read with the spec's columns: a missing column or
    /// another width is found by `check`, not by `eval`.
    fn check_test(&self, sample: &Dataset) -> Result<()> {
        let test = self
            .test_head()
            .map_err(|e| self.located("data.test", e.to_string()))?;
        match test {
            Some(t) => self.check_test_widths(&t, sample),
            None => Ok(()),
        }
    }

    /// Refuses test rows whose blocks are not as wide as the data's (before a run trains,
    /// not when it scores them at its end).
    pub fn check_test_widths<R: Rows + ?Sized>(&self, test: &Dataset, data: &R) -> Result<()> {
        for block in [Block::State, Block::Action, Block::Target] {
            if test.dim(block) != data.dim(block) {
                return Err(self.located(
                    "data.test",
                    format!(
                        "its {} has {} columns, the data's {}",
                        block.name(),
                        test.dim(block),
                        data.dim(block)
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Evaluates every term on `sample` with the untrained model; an error names the term.
    /// The model's parameters, counted.
    /// The spec fields (`problem.objective.region`, `problem.constraints[i].region`, …)
    /// and names of the terms whose region holds no row of `data`.
    pub fn empty_regions<R: Rows + ?Sized>(&self, data: &R) -> Result<Vec<(String, String)>> {
        let counts = crate::problem::rows_in_regions(self.problem(), data, &Device::Cpu)?;
        let m = self.problem().constraints().len();
        Ok(counts
            .into_iter()
            .enumerate()
            .filter(|(_, (_, n))| *n == 0)
            .map(|(k, (name, _))| {
                let field = match k {
                    0 => "problem.objective.region".to_string(),
                    k if k <= m => format!("problem.constraints[{}].region", k - 1),
                    k => format!("problem.pointwise[{}].region", k - 1 - m),
                };
                (field, name)
            })
            .collect())
    }

    /// An error at the first term whose region holds no row of `data` (`what` names the
    /// rows), or `Ok` when every region holds one.
    pub(crate) fn refuse_empty_regions<R: Rows + ?Sized>(
        &self,
        data: &R,
        what: &str,
        why: &str,
    ) -> Result<()> {
        match self.empty_regions(data)?.into_iter().next() {
            None => Ok(()),
            Some((field, name)) => Err(self.located(
                &field,
                format!(
                    "no {what}row (of {}) lies in the region of `{name}`: {why}",
                    data.len()
                ),
            )),
        }
    }

    pub(super) fn dry_run(&self, sample: &Dataset) -> Result<f64> {
        let varmap = candle_nn::VarMap::new();
        let dev = Device::Cpu;
        let model = self.build_model(sample, &varmap, &dev)?;
        let Some(batch) = sample.chunks(SAMPLE_ROWS, &dev).next() else {
            return Err(self.located("data", "the data set has no rows".into()));
        };
        let batch = batch?;
        let pred = candle_nn::Module::forward(&model, batch.input())
            .map_err(|e| self.located("model", format!("the model does not fit the data: {e}")))?;
        // In the data's terms, before a term's `p − f` would say it in candle's.
        let names = sample.names(Block::Target);
        if pred.dims() != [batch.len(), names.len()] {
            return Err(self.located(
                "model",
                format!(
                    "the model maps {} input columns (state, then action) to {:?} for {} \
                     rows; the target has {} columns ({}): it must give one value per row \
                     and target column",
                    batch.input().dim(1)?,
                    pred.dims(),
                    batch.len(),
                    names.len(),
                    names.join(", ")
                ),
            ));
        }
        let p = self.problem();
        let terms = std::iter::once(("problem.objective".to_string(), p.objective()))
            .chain(
                p.constraints()
                    .iter()
                    .enumerate()
                    .map(|(i, c)| (format!("problem.constraints[{i}]"), &c.term)),
            )
            .chain(
                p.pointwise()
                    .iter()
                    .enumerate()
                    .map(|(i, c)| (format!("problem.pointwise[{i}]"), &c.term)),
            );
        for (field, term) in terms {
            term.sums(&pred, &batch).map_err(|e| {
                self.located(&field, format!("does not fit the data's widths: {e}"))
            })?;
        }
        Ok(varmap
            .all_vars()
            .iter()
            .map(|v| v.elem_count() as f64)
            .sum())
    }

    /// What a resumed run must share with the checkpoint's: the model and columns
    /// ([`Experiment::model_fingerprint`]), the training and held-out rows (their
    /// checksums) and how they were split, every field of the problem, every solver setting that shapes the
    /// iterates or the report (`solver.primal.lr`, `split.seed`, …; not the step limit, so
    /// a run can be extended) and the device, one entry per field so that a difference
    /// names the field.
    pub fn fingerprint<R: Rows + ?Sized, H: Rows + ?Sized>(
        &self,
        train: &R,
        held_out: &H,
    ) -> Result<Fingerprint> {
        let mut fp = self.split_fingerprint(self.model_fingerprint(train)?, train, held_out);
        fp = flatten_into(fp, "problem", &self.spec.problem)?;
        let s = &self.spec.solver;
        let shaping = SolverShape {
            primal: &s.primal,
            dual: &s.dual,
            lambda0: s.lambda0,
            order: s.order,
            pointwise_lr: s.pointwise_lr,
            batch_size: s.batch_size,
            feasibility: s.feasibility,
            gap_steps: s.gap_steps,
            schedule: s.schedule,
            clip_grad_norm: s.clip_grad_norm,
            groups: &s.groups,
        };
        let device = format!("{:?}", self.device_override.unwrap_or(self.spec.device));
        Ok(flatten_into(fp, "solver", &shaping)?.with("device", device))
    }

    /// `fingerprint` entries for the rows: the training rows' and the held-out rows' counts
    /// and checksums, the held-out fraction and the seed of the split (`eval` checks them
    /// before it calls rows held out: held-out rows replaced by training rows, say, would
    /// pass for held out).
    pub fn split_fingerprint<R: Rows + ?Sized, H: Rows + ?Sized>(
        &self,
        fp: Fingerprint,
        train: &R,
        held_out: &H,
    ) -> Fingerprint {
        let rows = |r: usize, crc: u32| format!("{r} rows, crc32 {crc:08x}");
        fp.with("data.training_rows", rows(train.len(), train.checksum()))
            .with(
                "data.held_out_rows",
                rows(held_out.len(), held_out.checksum()),
            )
            .with(
                "split.held_out",
                super::data::held_out(&self.spec.data).to_string(),
            )
            .with("split.seed", self.spec.solver.seed.to_string())
    }

    /// The part of [`Experiment::fingerprint`] that evaluating a checkpoint depends on: the
    /// model and the data columns.
    pub fn model_fingerprint<R: Rows + ?Sized>(&self, data: &R) -> Result<Fingerprint> {
        let config = match self.spec.model.kind {
            super::schema::ModelKind::Mlp => toml::to_string(&self.mlp_config(data)),
            super::schema::ModelKind::Custom => toml::to_string(&self.spec.model),
        }
        .map_err(|e| Error::invalid("model", e.to_string()))?;
        let mut residual = format!(
            "{:?}",
            self.spec.model.residual.as_deref().unwrap_or("none")
        );
        if self.spec.model.standardize {
            residual.push_str(" standardize = true");
        }
        let c = crate::data::Columns {
            state: data.names(Block::State).to_vec(),
            action: data.names(Block::Action).to_vec(),
            target: data.names(Block::Target).to_vec(),
        };
        Ok(Fingerprint::new()
            .with("model", format!("{config}residual = {residual}"))
            .with(
                "columns",
                format!(
                    "state {:?} action {:?} target {:?}",
                    c.state, c.action, c.target
                ),
            ))
    }
}

/// The solver settings that shape the iterates (a resumed run must keep them).
#[derive(serde::Serialize)]
struct SolverShape<'a> {
    primal: &'a crate::solver::PrimalConfig,
    dual: &'a crate::solver::DualConfig,
    lambda0: f64,
    order: crate::solver::UpdateOrder,
    pointwise_lr: f64,
    batch_size: usize,
    // Not the iterates, but what the report judges them by.
    feasibility: crate::solver::Feasibility,
    gap_steps: u64,
    // Defaults leave no entry: checkpoints from before these settings still match.
    #[serde(skip_serializing_if = "is_constant")]
    schedule: crate::solver::Schedule,
    #[serde(skip_serializing_if = "Option::is_none")]
    clip_grad_norm: Option<f64>,
    #[serde(skip_serializing_if = "<[_]>::is_empty")]
    groups: &'a [crate::solver::ParamGroup],
}

fn is_constant(s: &crate::solver::Schedule) -> bool {
    *s == crate::solver::Schedule::default()
}

/// `value`'s fields as fingerprint entries, one per leaf: `problem.constraints[2].epsilon`.
fn flatten_into(
    fp: Fingerprint,
    prefix: &str,
    value: &impl serde::Serialize,
) -> Result<Fingerprint> {
    let v = toml::Value::try_from(value).map_err(|e| Error::invalid(prefix, e.to_string()))?;
    let mut fp = fp;
    let mut stack = vec![(prefix.to_string(), v)];
    while let Some((key, v)) = stack.pop() {
        match v {
            toml::Value::Table(t) => {
                stack.extend(t.into_iter().map(|(k, v)| (format!("{key}.{k}"), v)));
            }
            toml::Value::Array(a) => {
                if a.is_empty() {
                    fp = fp.with(key.clone(), "[]");
                }
                stack.extend(
                    a.into_iter()
                        .enumerate()
                        .map(|(i, v)| (format!("{key}[{i}]"), v)),
                );
            }
            leaf => fp = fp.with(key, leaf.to_string()),
        }
    }
    Ok(fp)
}
