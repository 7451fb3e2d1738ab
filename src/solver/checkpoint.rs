//! Checkpoints: the model's weights and the whole solver state in one safetensors file,
//! written atomically, so that a run can stop and resume exactly.
//!
//! Tensors: every model variable under its `VarMap` name, Adam's moments under
//! `__adam.m.<name>` and `__adam.v.<name>`, the sampler's permutation as `__sampler.order`
//! (`i64`) and the per-sample multipliers as `__pointwise.<k>` (`f64`): nothing that grows
//! with the data lives in the header, which safetensors caps at 100 MB. The header (key
//! `suffice`, TOML) holds the format and version, the step counter, `λ`, the dual rule's
//! state, the optimiser's step count, the sampler's position and generator, and a
//! [`Fingerprint`] of the run; its first line, `# crc32 …`, is a checksum of the rest and
//! of every tensor (one key, so equal runs write equal bytes).
//!
//! Loading checks everything before it changes anything: the checksum, the format, the
//! fingerprint against the run that reads it, every variable's name, shape and values,
//! and every solver field. A damaged or foreign file is an [`Error::Checkpoint`] that
//! says what is wrong.

use super::{PrimalDual, SolverState, StochasticProblem};
use crate::data::{Sampler, SamplerState};
use crate::error::{Error, Result};
use crate::transfer::first_non_finite;
use candle_core::safetensors::Load;
use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use safetensors::View;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// The `format` a checkpoint header names.
pub const FORMAT: &str = "suffice-checkpoint";
/// The layout this build writes and reads.
pub const VERSION: u32 = 3;

const STATE_KEY: &str = "suffice";
/// The header text's first line; the checksum of the rest and of the tensors follows.
const CRC_LINE: &str = "# crc32 ";
const ORDER: &str = "__sampler.order";
/// The fingerprint key of the ranks a run was trained on, written where there were
/// several (a one-process checkpoint has none).
pub const WORLD_SIZE: &str = "world_size";

/// What a checkpoint belongs to: named descriptions (model architecture, problem, data
/// columns, …) written with it and compared when it is read back, so that a checkpoint is
/// never loaded into a run it was not made by.
///
/// A reader checks the keys *it* sets: `suffice eval` compares the model and the columns,
/// a resumed run everything.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Fingerprint(BTreeMap<String, String>);

impl Fingerprint {
    /// An empty fingerprint (only the variables' names and shapes are then checked).
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds (or replaces) an entry.
    pub fn with(mut self, key: impl Into<String>, value: impl Into<String>) -> Self {
        self.0.insert(key.into(), value.into());
        self
    }

    /// An entry.
    pub fn get(&self, key: &str) -> Option<&str> {
        self.0.get(key).map(String::as_str)
    }

    /// The entries of `self` that `stored` lacks or holds otherwise, and the entries of
    /// `stored` that `self` lacks within a section (`problem`, `solver`, … the text before
    /// the first `.` or `[`) that `self` has, each described with both values.
    pub fn differences(&self, stored: &Fingerprint) -> Vec<String> {
        let q = crate::io::quote;
        let mut out: Vec<String> = self
            .0
            .iter()
            .filter_map(|(k, here)| match stored.0.get(k) {
                Some(there) if there == here => None,
                Some(there) => {
                    let (here, there) = where_they_differ(here, there);
                    Some(format!(
                        "`{}` is `{}` here, `{}` in the checkpoint",
                        q(k),
                        q(&here),
                        q(&there)
                    ))
                }
                None => Some(format!("the checkpoint records no `{}`", q(k))),
            })
            .collect();
        let sections: std::collections::BTreeSet<&str> =
            self.0.keys().map(|k| section(k)).collect();
        out.extend(
            stored
                .0
                .iter()
                .filter(|(k, _)| !self.0.contains_key(*k) && sections.contains(section(k)))
                .map(|(k, v)| format!("`{}` is `{}` in the checkpoint, absent here", q(k), q(v))),
        );
        out
    }

    /// Without the entries of one section (what `--allow-changed SECTION` lets differ).
    pub fn without(mut self, section_name: &str) -> Self {
        self.0.retain(|k, _| section(k) != section_name);
        self
    }
}

/// Two long values from a little before their first difference, so that a message shows
/// it rather than a prefix they share.
fn where_they_differ(a: &str, b: &str) -> (String, String) {
    let common = a.chars().zip(b.chars()).take_while(|(x, y)| x == y).count();
    let start = common.saturating_sub(16);
    let cut = |s: &str| match start {
        0 => s.to_string(),
        _ => format!("…{}", s.chars().skip(start).collect::<String>()),
    };
    (cut(a), cut(b))
}

/// A fingerprint key's section: the text before its first `.` or `[`.
fn section(key: &str) -> &str {
    key.split(['.', '[']).next().unwrap_or(key)
}

/// The header's solver state.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    step: u64,
    lambda: Vec<f64>,
    rule: Vec<Vec<f64>>,
    optimizer_steps: u64,
    sampler: Option<SamplerState>,
    pointwise: usize,
    fingerprint: Fingerprint,
    /// Where validation stood at this step, for a run that validates.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    validation: Option<super::ValidationState>,
    /// How the run ended, when this is its last checkpoint (none: it can go on).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    ended: Option<Ended>,
}

/// How a run ended, kept in its last checkpoint: a resumed run under the same limit has
/// nothing left to do, and says so instead of training on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ended {
    /// Why it stopped: its step limit, convergence or early stopping.
    pub reason: super::StopReason,
    /// The step limit it ran under.
    pub limit: u64,
}

fn variables(varmap: &VarMap) -> Result<Vec<(String, candle_core::Var)>> {
    crate::model::vars_by_name(varmap)
}

/// The `VarMap` name of a variable the solver trains.
fn name_of<'a>(vars: &'a [(String, candle_core::Var)], var: &candle_core::Var) -> Result<&'a str> {
    vars.iter()
        .find(|(_, w)| w.as_tensor().id() == var.as_tensor().id())
        .map(|(n, _)| n.as_str())
        .ok_or_else(|| {
            Error::invalid(
                "varmap",
                "the solver trains a variable that is not in this VarMap",
            )
        })
}

/// The checksum of a header text and tensors (sorted by name): names, dtypes, shapes and
/// bytes all count.
fn checksum<'a, V: View + 'a>(text: &str, tensors: impl Iterator<Item = (&'a str, V)>) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(text.as_bytes());
    for (name, t) in tensors {
        h.update(name.as_bytes());
        h.update(format!("{:?}{:?}", t.dtype(), t.shape()).as_bytes());
        h.update(&t.data());
    }
    h.finalize()
}

/// Writes model and solver state to `path` (atomically). A non-finite weight is an
/// error, and the file already at `path` is kept.
pub fn save(
    path: &Path,
    varmap: &VarMap,
    solver: &PrimalDual,
    sampler: Option<&Sampler>,
    fingerprint: &Fingerprint,
) -> Result<()> {
    save_with(path, varmap, solver, sampler, fingerprint, None, None)
}

/// [`save`], with where validation stands and, for a run's last checkpoint, how it
/// ended, in the same file (one write: they cannot come apart).
pub fn save_with(
    path: &Path,
    varmap: &VarMap,
    solver: &PrimalDual,
    sampler: Option<&Sampler>,
    fingerprint: &Fingerprint,
    validation: Option<&super::ValidationState>,
    ended: Option<Ended>,
) -> Result<()> {
    let vars = variables(varmap)?;
    let mut tensors: BTreeMap<String, Tensor> = BTreeMap::new();
    for (name, var) in &vars {
        if let Some(i) = first_non_finite(var.as_tensor())? {
            return Err(Error::NonFinite {
                step: solver.steps(),
                quantity: format!("weight `{name}` (entry {i}); the checkpoint was not written"),
            });
        }
        tensors.insert(name.clone(), var.as_tensor().clone());
    }
    let state = solver.state();
    if let Some(opt) = solver.optimizer() {
        for (var, (m, v)) in opt.vars().iter().zip(&state.moments) {
            let name = name_of(&vars, var)?;
            tensors.insert(format!("__adam.m.{name}"), m.clone());
            tensors.insert(format!("__adam.v.{name}"), v.clone());
        }
    }
    let sampler_state = sampler.map(|s| {
        let (state, order) = s.to_parts();
        let order: Vec<i64> = order.iter().map(|&i| i as i64).collect();
        (state, order)
    });
    // A keyed order is its key, in the header: nothing per row.
    if let Some((_, order)) = sampler_state.as_ref().filter(|(s, _)| s.key.is_none()) {
        tensors.insert(
            ORDER.into(),
            Tensor::from_slice(order, order.len(), &Device::Cpu)?,
        );
    }
    for (k, mu) in state.pointwise.iter().enumerate() {
        tensors.insert(
            format!("__pointwise.{k}"),
            Tensor::from_slice(mu, mu.len(), &Device::Cpu)?,
        );
    }
    let header = Header {
        format: FORMAT.into(),
        version: VERSION,
        step: state.step,
        lambda: state.lambda,
        rule: state.rule,
        optimizer_steps: state.optimizer_steps,
        sampler: sampler_state.map(|(s, _)| s),
        pointwise: state.pointwise.len(),
        fingerprint: fingerprint.clone(),
        validation: validation.cloned(),
        ended,
    };
    let text = toml::to_string(&header).map_err(|e| Error::invalid("checkpoint", e.to_string()))?;
    let crc = checksum(&text, tensors.iter().map(|(k, t)| (k.as_str(), t)));
    let meta = HashMap::from([(
        STATE_KEY.to_string(),
        format!("{CRC_LINE}{crc:08x}\n{text}"),
    )]);
    let bytes =
        safetensors::tensor::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))
            .map_err(|e| Error::invalid("checkpoint", e.to_string()))?;
    crate::io::write_atomic(path, &bytes)
}

/// A checkpoint read and checked: its header and its tensors.
struct Loaded {
    header: Header,
    tensors: HashMap<String, Tensor>,
}

fn read(path: &Path, expected: &Fingerprint) -> Result<Loaded> {
    let bad = |reason: String| Error::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = crate::io::read_safetensors(path).map_err(|e| match e {
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::InvalidData => {
            bad(source.to_string())
        }
        other => other,
    })?;
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .map_err(|e| bad(format!("not a safetensors file ({e})")))?;
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| bad(format!("not a safetensors file ({e})")))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let full = meta
        .get(STATE_KEY)
        .ok_or_else(|| bad("not a suffice checkpoint (no solver state in its header)".into()))?;
    let (stored, text) = full
        .strip_prefix(CRC_LINE)
        .and_then(|rest| rest.split_once('\n'))
        .ok_or_else(|| bad("no content checksum (written by an older suffice?)".into()))?;
    let mut views = st.tensors();
    views.sort_by(|a, b| a.0.cmp(&b.0));
    let crc = checksum(text, views.iter().map(|(k, v)| (k.as_str(), v)));
    if stored != format!("{crc:08x}") {
        return Err(bad(format!(
            "damaged: its content checksum is {crc:08x}, the header says {}",
            crate::io::quote(stored)
        )));
    }
    let header: Header = toml::from_str(text).map_err(|e| {
        bad(format!(
            "its header is not this format ({}): written by another version of suffice?",
            crate::io::quote(e.message())
        ))
    })?;
    if header.format != FORMAT || header.version != VERSION {
        return Err(bad(format!(
            "format `{}` version {}; this build reads `{FORMAT}` version {VERSION}",
            crate::io::quote(&header.format),
            header.version
        )));
    }
    let diff = expected.differences(&header.fingerprint);
    if !diff.is_empty() {
        return Err(bad(format!(
            "it belongs to another run: {}",
            diff.join("; ")
        )));
    }
    let tensors = views
        .iter()
        .map(|(k, v)| Ok((k.clone(), v.load(&Device::Cpu)?)))
        .collect::<Result<HashMap<_, _>>>()?;
    Ok(Loaded { header, tensors })
}

/// Every variable of `varmap` with its value from the checkpoint, after checking that the
/// file holds exactly these variables, with these shapes and finite values.
fn checked_weights(
    loaded: &Loaded,
    varmap: &VarMap,
    path: &Path,
) -> Result<Vec<(candle_core::Var, Tensor)>> {
    let bad = |reason: String| Error::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let vars = variables(varmap)?;
    let mut checked = Vec::with_capacity(vars.len());
    for (name, var) in &vars {
        let t = loaded
            .tensors
            .get(name)
            .ok_or_else(|| bad(format!("no weights for the model's variable `{name}`")))?;
        if t.dims() != var.dims() {
            return Err(bad(format!(
                "variable `{name}` is {:?} in the checkpoint, {:?} in this model",
                t.dims(),
                var.dims()
            )));
        }
        if let Some(i) = first_non_finite(t)? {
            return Err(bad(format!(
                "variable `{name}` holds a non-finite value (entry {i})"
            )));
        }
        checked.push((
            var.clone(),
            t.to_dtype(var.dtype())?.to_device(var.device())?,
        ));
    }
    if let Some(extra) = loaded
        .tensors
        .keys()
        .find(|k| !k.starts_with("__") && !vars.iter().any(|(n, _)| n == *k))
    {
        return Err(bad(format!(
            "it holds weights `{extra}` that this model lacks (another architecture?)"
        )));
    }
    Ok(checked)
}

fn set_weights(checked: Vec<(candle_core::Var, Tensor)>) -> Result<()> {
    for (var, t) in checked {
        var.set(&t)?;
    }
    Ok(())
}

/// Reads only the model weights of a checkpoint into `varmap` (build the model first),
/// checking the entries of `expected` against the checkpoint's fingerprint, which it
/// returns (for a reader that checks more of it, such as which rows were held out).
///
/// ```
/// use suffice::spec::{Experiment, Registry};
/// let spec = "constraints/small_csv.toml";
/// let one_epoch = [("solver.epochs".to_string(), toml::Value::Integer(1))];
/// let exp = Experiment::load_with(spec, &Registry::default(), &one_epoch)?;
/// let out = std::env::temp_dir().join(format!("suffice-doc-weights-{}", std::process::id()));
/// let record = exp.run(suffice::run::RunOptions::default().out(&out))?;
/// // A model of the spec's shape, its weights read back from the run's checkpoint.
/// let (rows, _) = exp.load_checked()?;
/// let varmap = candle_nn::VarMap::new();
/// let model = exp.build_model(&rows, &varmap, &candle_core::Device::Cpu)?;
/// let file = out.join("checkpoint.safetensors");
/// suffice::solver::checkpoint::load_weights(&file, &varmap, &exp.model_fingerprint(&rows)?)?;
/// let dev = candle_core::Device::Cpu;
/// assert_eq!(exp.evaluate(&model, &rows, &dev)?, exp.evaluate(&record.model, &rows, &dev)?);
/// # std::fs::remove_dir_all(&out).ok();
/// # Ok::<(), suffice::Error>(())
/// ```
pub fn load_weights(path: &Path, varmap: &VarMap, expected: &Fingerprint) -> Result<Fingerprint> {
    let loaded = read(path, expected)?;
    set_weights(checked_weights(&loaded, varmap, path)?)?;
    Ok(loaded.header.fingerprint)
}

/// How the run of the checkpoint at `path` ended (`None`: it was stopped before its
/// limit, or the file predates this field), read and checked as [`load`] reads the rest.
pub fn stored_end(path: &Path, expected: &Fingerprint) -> Result<Option<Ended>> {
    Ok(read(path, expected)?.header.ended)
}

/// The validation state a checkpoint keeps (`None` for a run that did not validate),
/// read and checked as [`load`] reads the rest.
pub fn stored_validation(
    path: &Path,
    expected: &Fingerprint,
) -> Result<Option<super::ValidationState>> {
    Ok(read(path, expected)?.header.validation)
}

/// Reads a checkpoint: sets every variable of `varmap` (build the model first), restores
/// the solver (initialised on the same problem) and returns the stored sampler. Nothing
/// is changed unless the whole file checks out.
pub fn load(
    path: &Path,
    varmap: &VarMap,
    solver: &mut PrimalDual,
    expected: &Fingerprint,
) -> Result<Option<Sampler>> {
    load_on(path, varmap, solver, expected, None)
}

/// [`load`], refusing a checkpoint written on another number of ranks than `world`.
fn load_on(
    path: &Path,
    varmap: &VarMap,
    solver: &mut PrimalDual,
    expected: &Fingerprint,
    world: Option<usize>,
) -> Result<Option<Sampler>> {
    let bad = |reason: String| Error::Checkpoint {
        path: path.to_path_buf(),
        reason,
    };
    let loaded = read(path, expected)?;
    if let Some(world) = world {
        let stored = loaded.header.fingerprint.get(WORLD_SIZE).unwrap_or("1");
        if stored != world.to_string() {
            return Err(bad(format!(
                "`{WORLD_SIZE}`: it was written by a run on {} rank(s), this run has {world}; \
                 resume it on as many (`mpirun -np {}`): each rank's share of a batch, and so \
                 the run's bits, depend on the world size",
                crate::io::quote(stored),
                crate::io::quote(stored)
            )));
        }
    }
    if solver.optimizer().is_none() {
        return Err(Error::invalid(
            "solver",
            "initialise the solver on its problem before loading a checkpoint",
        ));
    }
    let state = stored_state(&loaded, varmap, solver).map_err(|e| match e {
        Error::InvalidParameter { name, reason } => bad(format!("`{name}` {reason}")),
        other => other,
    })?;
    let sampler = stored_sampler(&loaded).map_err(|e| match e {
        Error::Checkpoint { .. } => e,
        other => bad(other.to_string()),
    })?;
    let weights = checked_weights(&loaded, varmap, path)?;
    // Everything checked: now change the solver and the model.
    solver.restore(state).map_err(|e| match e {
        Error::InvalidParameter { name, reason } => bad(format!("`{name}` {reason}")),
        other => other,
    })?;
    set_weights(weights)?;
    Ok(sampler)
}

/// The solver state the checkpoint holds, its moments matched to the optimiser's
/// variables by name (checked by [`PrimalDual::restore`]).
fn stored_state(loaded: &Loaded, varmap: &VarMap, solver: &PrimalDual) -> Result<SolverState> {
    let h = &loaded.header;
    let tensor = |k: &str| {
        loaded
            .tensors
            .get(k)
            .ok_or_else(|| Error::invalid(k, "is missing"))
    };
    let mut moments = Vec::new();
    if let Some(opt) = solver.optimizer()
        && !opt.moments().is_empty()
    {
        let vars = variables(varmap)?;
        for var in opt.vars() {
            let name = name_of(&vars, var)?;
            let m = tensor(&format!("__adam.m.{name}"))?.clone();
            let v = tensor(&format!("__adam.v.{name}"))?.clone();
            moments.push((m, v));
        }
    }
    // A count that does not fit the problem is refused by `restore`, which checks it.
    let pointwise = (0..h.pointwise)
        .map(|k| {
            let t = tensor(&format!("__pointwise.{k}"))?;
            Ok(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?)
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(SolverState {
        step: h.step,
        lambda: h.lambda.clone(),
        rule: h.rule.clone(),
        pointwise,
        optimizer_steps: h.optimizer_steps,
        moments,
    })
}

fn stored_sampler(loaded: &Loaded) -> Result<Option<Sampler>> {
    let Some(state) = &loaded.header.sampler else {
        return Ok(None);
    };
    if state.key.is_some() {
        if loaded.tensors.contains_key(ORDER) {
            return Err(Error::invalid(
                ORDER,
                "is stored beside a keyed order (which has none)",
            ));
        }
        return Ok(Some(Sampler::from_parts(state.clone(), Vec::new())?));
    }
    let order = loaded
        .tensors
        .get(ORDER)
        .ok_or_else(|| Error::invalid(ORDER, "is missing"))?
        .to_dtype(DType::I64)?
        .to_vec1::<i64>()?
        .into_iter()
        .map(|i| usize::try_from(i).unwrap_or(usize::MAX))
        .collect();
    Ok(Some(Sampler::from_parts(state.clone(), order)?))
}

/// Resumes a run: initialises `solver` on `problem`, loads the checkpoint into `varmap`
/// and the solver, and puts the sampler back, so the next step is the one the saved run
/// would have taken.
pub fn resume<P: StochasticProblem + ?Sized>(
    path: &Path,
    varmap: &VarMap,
    solver: &mut PrimalDual,
    problem: &mut P,
    expected: &Fingerprint,
) -> Result<()> {
    solver.init(&*problem)?;
    let world = problem.collective().size();
    if let Some(sampler) = load_on(path, varmap, solver, expected, Some(world))? {
        problem.restore_sampler(sampler)?;
    }
    Ok(())
}
