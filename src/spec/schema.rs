//! The TOML schema of an experiment spec: plain serde types, unchecked.
//!
//! Every table denies unknown fields; every choice is a tagged enum (`kind = "…"`), so a
//! misspelt key or an unknown kind is an error that says what was expected.

use crate::data::Block;
use crate::model::Activation;
use crate::problem::Estimator;
use crate::problem::Sense;
use crate::solver::{
    DualConfig, Feasibility, ParamGroup, PrimalConfig, PrimalDualConfig, Schedule, UpdateOrder,
};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// A whole constrained-learning run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Spec {
    /// A name for reports and output files.
    pub name: String,
    /// Free text.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub description: String,
    /// Where the data come from.
    pub data: DataSpec,
    /// The model.
    pub model: ModelSpec,
    /// Objective and constraints.
    pub problem: ProblemSpec,
    /// The solver.
    pub solver: SolverSpec,
    /// What to write where.
    #[serde(default)]
    pub outputs: OutputSpec,
    /// Where to train and evaluate: `"cpu"` (the default), `"cuda:N"` or `"metal"`.
    #[serde(default)]
    pub device: crate::device::DeviceSpec,
    /// Settings of the application that runs the spec (an example's task counts, say).
    /// The library keeps them as they are; the application checks them.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub experiment: Option<toml::Table>,
}

/// The data source.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DataSpec {
    /// A CSV file with a header; columns picked by name.
    Csv {
        /// Path, relative to the spec file.
        path: PathBuf,
        /// State columns.
        #[serde(default)]
        state: Vec<String>,
        /// Action columns.
        #[serde(default)]
        action: Vec<String>,
        /// Target columns.
        target: Vec<String>,
        /// Fraction held out for evaluation.
        #[serde(default)]
        held_out: f64,
        /// A separate test file with the same columns, relative to the spec file:
        /// `suffice eval` uses it when present.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        test: Option<PathBuf>,
    },
    /// A safetensors file with `state`, `action` and `target` tensors.
    Safetensors {
        /// Path, relative to the spec file.
        path: PathBuf,
        /// Fraction held out for evaluation.
        #[serde(default)]
        held_out: f64,
        /// Read the file in place, row by row, never whole (data larger than memory):
        /// nothing is held out (`held_out` must be 0; give a `test` file), and the
        /// sampler's order is computed, not stored.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        in_place: bool,
        /// A separate test file of the same layout, relative to the spec file.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        test: Option<PathBuf>,
    },
    /// An episode log (one row per time step) in CSV, as NumPy arrays in an `.npz` file
    /// or a folder of `.npy` files, as Parquet or a LeRobot data set, made into
    /// transitions: the label
    /// is the change of state or the next state `horizon` steps on, never across an
    /// episode's end or a done flag; `held_out` holds out whole episodes.
    Episodes {
        /// Path, relative to the spec file.
        path: PathBuf,
        /// State columns.
        state: Vec<String>,
        /// Action columns.
        #[serde(default)]
        action: Vec<String>,
        /// The episode id column (whole numbers).
        episode: String,
        /// The frame order column (whole numbers, no repeats within an episode); the
        /// file's order when absent.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        order: Option<String>,
        /// The done column: 1 where the step a row starts ends its episode, else 0.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        done: Option<String>,
        /// `"delta"` (default: `s_{t+k} − s_t`) or `"next_state"`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        label: Option<crate::data::episodes::Label>,
        /// Instead of `label`: a label function registered under this name
        /// (`Registry::register_label`), of `(s_t, the actions, s_{t+k})`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        label_function: Option<String>,
        /// Steps between a row and its label (default 1).
        #[serde(default = "one_step")]
        horizon: usize,
        /// Name of a registered analytic base (`Registry::register_base`): each label
        /// becomes its residual against the base, `label − base(s, a)`.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        residual: Option<String>,
        /// Fraction of the episodes held out for evaluation.
        #[serde(default)]
        held_out: f64,
        /// For a LeRobot data set larger than memory: `train` builds the transitions a
        /// Parquet file at a time into `transitions.safetensors` and
        /// `held_out.safetensors` in the run's folder and reads them in place.
        #[serde(default, skip_serializing_if = "std::ops::Not::not")]
        in_place: bool,
        /// A separate test log with the same columns, relative to the spec file.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        test: Option<PathBuf>,
    },
    /// Rows the program passes with [`Experiment::set_rows`](super::Experiment::set_rows)
    /// (NumPy arrays from Python), not a file: a spec file with nothing passed is refused
    /// by `check` and `train`.
    Given {
        /// Fraction held out for evaluation.
        #[serde(default)]
        held_out: f64,
    },
    /// Data made by a generator registered under `generator`.
    Generated {
        /// The generator's name (built in: `multiscale`).
        generator: String,
        /// Number of samples.
        samples: usize,
        /// Seed of the generator.
        #[serde(default)]
        seed: u64,
        /// Fraction held out for evaluation.
        #[serde(default)]
        held_out: f64,
        /// A test set from the same generator with its own seed.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        test: Option<GeneratedTest>,
    },
}

fn one_step() -> usize {
    1
}

/// A generated test set: `samples` rows drawn with `seed` (give it a seed other than the
/// training data's, or the test rows are the training rows).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratedTest {
    /// Number of samples.
    pub samples: usize,
    /// Seed of the generator.
    pub seed: u64,
}

/// What builds the network: the crate's MLP or a model builder a program registered.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// [`crate::model::Mlp`] with `hidden` and `activation`.
    #[default]
    Mlp,
    /// The builder registered under `name` ([`crate::spec::Registry::register_model`]),
    /// given `options`.
    Custom,
}

/// The model: an MLP or a registered one, optionally a residual over a registered
/// analytic base.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// `"mlp"` (the default) or `"custom"`.
    #[serde(default)]
    pub kind: ModelKind,
    /// Hidden widths (`kind = "mlp"`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub hidden: Vec<usize>,
    /// Hidden activation (`kind = "mlp"`).
    #[serde(default)]
    pub activation: Activation,
    /// The registered model builder (`kind = "custom"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
    /// Settings handed to the builder as they are (`kind = "custom"`); it reads them with
    /// [`crate::spec::ModelContext::options`].
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub options: toml::Table,
    /// Name of a registered analytic base: the network then learns the residual.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual: Option<String>,
    /// Standardise the network's input and output with the training rows' means and
    /// standard deviations ([`crate::model::Standardized`]): the network works in values
    /// of order one, the prediction and every `h` stay in the data's units (default false).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub standardize: bool,
}

/// A region `K` of the sample space.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RegionSpec {
    /// The whole space.
    Everywhere,
    /// `‖x_block‖ ≥ δ`.
    NormAtLeast {
        /// Which block.
        block: Block,
        /// δ > 0.
        delta: f64,
    },
    /// `‖x_block‖ < δ`.
    NormBelow {
        /// Which block.
        block: Block,
        /// δ > 0.
        delta: f64,
    },
    /// `|x_j| ≥ δ` for each component `j` of the block (a component region).
    AbsAtLeast {
        /// Which block.
        block: Block,
        /// δ > 0.
        delta: f64,
    },
    /// `|x_j| < δ` for each component `j` of the block (a component region).
    AbsBelow {
        /// Which block.
        block: Block,
        /// δ > 0.
        delta: f64,
    },
    /// The given components of the block (0-based), in every row (a component region).
    Components {
        /// Which block.
        block: Block,
        /// The components.
        columns: Vec<usize>,
    },
    /// `lower ≤ x_block ≤ upper`.
    Box {
        /// Which block.
        block: Block,
        /// Lower bounds, one per column.
        lower: Vec<f64>,
        /// Upper bounds, one per column.
        upper: Vec<f64>,
    },
    /// `normal · x_block ≤ offset`.
    HalfSpace {
        /// Which block.
        block: Block,
        /// Coefficients, one per column.
        normal: Vec<f64>,
        /// Right-hand side.
        offset: f64,
    },
    /// Intersection.
    And {
        /// The regions.
        regions: Vec<RegionSpec>,
    },
    /// Union.
    Or {
        /// The regions.
        regions: Vec<RegionSpec>,
    },
    /// Complement.
    Not {
        /// The region.
        region: Box<RegionSpec>,
    },
    /// A region registered in Rust under `name`.
    Custom {
        /// The registered name.
        name: String,
    },
}

/// A per-sample function `l` or `h`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FunctionSpec {
    /// `‖φ − f‖`.
    ErrorNorm,
    /// `‖φ − f‖²`.
    SquaredError,
    /// `‖φ − f‖ / max(‖f‖, floor)`.
    NormalizedError {
        /// Floor on `‖f‖`.
        #[serde(default = "default_floor")]
        floor: f64,
    },
    /// `|φ_j − f_j|` per output component.
    AbsError,
    /// `|φ_j − f_j| / max(|f_j|, floor)` per output component.
    NormalizedAbsError {
        /// Floor on `|f_j|`.
        #[serde(default = "default_floor")]
        floor: f64,
    },
    /// Huber with threshold `delta`.
    Huber {
        /// Threshold > 0.
        delta: f64,
    },
    /// A function registered in Rust under `name`.
    Custom {
        /// The registered name.
        name: String,
    },
}

fn default_floor() -> f64 {
    1e-6
}

/// A function on a region.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TermSpec {
    /// The per-sample function.
    pub function: FunctionSpec,
    /// Its region (everywhere when omitted).
    #[serde(default = "everywhere")]
    pub region: RegionSpec,
}

fn everywhere() -> RegionSpec {
    RegionSpec::Everywhere
}

/// A named constraint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstraintSpec {
    /// Unique name.
    pub name: String,
    /// The per-sample function `h`.
    pub function: FunctionSpec,
    /// Its region `K` (everywhere when omitted).
    #[serde(default = "everywhere")]
    pub region: RegionSpec,
    /// Tolerance `ε ≥ 0` (for a rate: the share `q ∈ [0, 1]`).
    pub epsilon: f64,
    /// `"at_most"` (default): `E[h · I_K] ≤ ε`; `"equal"`: `= ε`.
    #[serde(default, skip_serializing_if = "is_default")]
    pub sense: Sense,
    /// Makes it the rate constraint `P(h > threshold | K) ≤ ε`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rate: Option<RateSpec>,
    /// A dual rule for this constraint alone (instead of `solver.dual`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dual: Option<DualConfig>,
    /// When this constraint counts as met, instead of `solver.feasibility` (an equality
    /// reached to the noise of the last steps wants a wider one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub feasibility: Option<Feasibility>,
    /// Train against `ε − margin` so that the constraint holds on new rows: a number
    /// `0 ≤ margin < ε`, or `"auto"`, the half-width of its held-out bound at
    /// `problem.confidence`, set anew at each validation scoring (needs
    /// `[solver.validation]`). Reports still judge `ε`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub margin: Option<Margin>,
}

/// A constraint's margin: a number, or `"auto"`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Margin {
    /// A fixed margin.
    Fixed(f64),
    /// `"auto"`: from the held-out bound.
    Auto(AutoMargin),
}

/// The word `"auto"`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum AutoMargin {
    /// `"auto"`.
    #[serde(rename = "auto")]
    Auto,
}

impl<'de> Deserialize<'de> for Margin {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Margin;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number ≥ 0 below ε, or \"auto\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<Margin, E> {
                Ok(Margin::Fixed(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<Margin, E> {
                Ok(Margin::Fixed(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<Margin, E> {
                Ok(Margin::Fixed(v as f64))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> std::result::Result<Margin, E> {
                match v {
                    "auto" => Ok(Margin::Auto(AutoMargin::Auto)),
                    _ => Err(E::invalid_value(serde::de::Unexpected::Str(v), &self)),
                }
            }
        }
        d.deserialize_any(V)
    }
}

fn is_default<T: Default + PartialEq>(v: &T) -> bool {
    *v == T::default()
}

/// The threshold of a rate constraint and its surrogate's ramp.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RateSpec {
    /// `τ`: a sample counts when `h > τ`.
    pub threshold: f64,
    /// The hinge's ramp: the primal step sees `[1 + (h − τ)/width]_+`.
    pub width: f64,
}

/// Objective and constraints.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemSpec {
    /// How expectations are estimated.
    #[serde(default)]
    pub estimator: Estimator,
    /// The objective.
    pub objective: TermSpec,
    /// The constraints (none: unconstrained training, Eq. 1).
    #[serde(default)]
    pub constraints: Vec<ConstraintSpec>,
    /// Pointwise constraints: `h ≤ ε` for every sample in the region, one multiplier each.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pointwise: Vec<ConstraintSpec>,
    /// The level of each constraint's bound on held-out and test rows
    /// ([`Certificate`](crate::problem::Certificate)); 0.95 unless given.
    #[serde(
        default = "default_confidence",
        skip_serializing_if = "is_default_confidence"
    )]
    pub confidence: f64,
}

fn default_confidence() -> f64 {
    0.95
}

fn is_default_confidence(v: &f64) -> bool {
    *v == default_confidence()
}

/// The solver: [`PrimalDualConfig`]'s settings (with its defaults) and the run's.
///
/// Not `PrimalDualConfig` flattened in: serde cannot refuse unknown keys through a
/// flattened struct, and the per-constraint rules are given on the constraints
/// (`problem.constraints[i].dual`), not here. [`SolverSpec::config`] builds the solver's
/// settings; a test checks that an empty `[solver]` gives `PrimalDualConfig::default()`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolverSpec {
    /// Primal optimiser.
    pub primal: PrimalConfig,
    /// Dual rule.
    #[serde(default)]
    pub dual: DualConfig,
    /// Initial multipliers.
    #[serde(default)]
    pub lambda0: f64,
    /// Update order.
    #[serde(default)]
    pub order: UpdateOrder,
    /// Step size of the per-sample multipliers of pointwise constraints.
    #[serde(default = "crate::solver::default_pointwise_lr")]
    pub pointwise_lr: f64,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Step limit (give this or `epochs`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub steps: Option<u64>,
    /// Epoch limit (give this or `steps`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub epochs: Option<u64>,
    /// Seed of initialisation and batches.
    #[serde(default)]
    pub seed: u64,
    /// When a constraint counts as met: `violation ≤ atol + rtol · |ε|`.
    #[serde(default, skip_serializing_if = "is_default")]
    pub feasibility: Feasibility,
    /// Steps of primal descent at the final λ for the duality-gap estimate (0: none).
    #[serde(default, skip_serializing_if = "is_default")]
    pub gap_steps: u64,
    /// The primal rate over the run: `{ kind = "cosine", steps = …, floor = …, warmup = … }`,
    /// `"step"` or `"constant"` (the default).
    #[serde(default, skip_serializing_if = "is_default")]
    pub schedule: Schedule,
    /// Scale the primal gradient down to this global L2 norm where it is longer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_grad_norm: Option<f64>,
    /// Parameters with a rate (and weight decay) of their own, by name prefix.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<ParamGroup>,
    /// Scoring on the held-out rows during the run: early stopping and the best
    /// feasible checkpoint.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation: Option<ValidationSpec>,
}

/// `[solver.validation]`: every `every` steps the model is scored on all the held-out
/// rows; the best feasible one (every constraint met there, lowest objective) is written
/// to `best.safetensors` when `keep_best`, and the run stops after `patience` scorings
/// without a better one, when given.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidationSpec {
    /// Steps between scorings.
    pub every: u64,
    /// Scorings without improvement before the run stops (none: it never stops early).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patience: Option<u64>,
    /// Write the best feasible model to `best.safetensors` (default true).
    #[serde(default = "yes")]
    pub keep_best: bool,
}

impl SolverSpec {
    /// The solver's settings, with the constraints' own dual rules (`per_constraint`).
    pub fn config(&self, constraints: &[ConstraintSpec]) -> PrimalDualConfig {
        PrimalDualConfig {
            primal: self.primal.clone(),
            dual: self.dual.clone(),
            lambda0: self.lambda0,
            order: self.order,
            pointwise_lr: self.pointwise_lr,
            per_constraint: constraints
                .iter()
                .filter_map(|c| c.dual.clone().map(|d| (c.name.clone(), d)))
                .collect(),
            schedule: self.schedule,
            clip_grad_norm: self.clip_grad_norm,
            groups: self.groups.clone(),
        }
    }
}

/// What a run writes.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputSpec {
    /// Output folder, relative to the working directory.
    #[serde(default = "default_dir")]
    pub dir: PathBuf,
    /// Write the model and solver checkpoint.
    #[serde(default = "yes")]
    pub checkpoint: bool,
    /// Write the per-step metrics CSV.
    #[serde(default = "yes")]
    pub metrics: bool,
    /// Write the training-curve plot.
    #[serde(default = "yes")]
    pub plot: bool,
}

fn default_dir() -> PathBuf {
    PathBuf::from("target/suffice/runs")
}

fn yes() -> bool {
    true
}

impl Default for OutputSpec {
    fn default() -> Self {
        OutputSpec {
            dir: default_dir(),
            checkpoint: true,
            metrics: true,
            plot: true,
        }
    }
}
