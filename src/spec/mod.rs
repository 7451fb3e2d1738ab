//! TOML experiment specs: a whole constrained-learning run declared in one file.
//!
//! [`Experiment::load`] parses a spec ([`schema::Spec`]), checks every field and builds
//! the library's types. Every error is an [`Error::Spec`] with the file, line, column and
//! field. The schema is documented in `constraints/README.md`.
//!
//! ```
//! use suffice::spec::{Experiment, Registry};
//! let text = r#"
//! name = "demo"
//! [data]
//! kind = "generated"
//! generator = "multiscale"
//! samples = 100
//! [model]
//! hidden = [16]
//! [problem.objective]
//! function = { kind = "error_norm" }
//! [solver]
//! primal = { kind = "adam", lr = 1e-3 }
//! batch_size = 32
//! steps = 10
//! "#;
//! let exp = Experiment::parse(text, "demo.toml".as_ref(), &Registry::default())?;
//! assert_eq!(exp.problem().constraints().len(), 0);
//! let bad = text.replace("lr = 1e-3", "lr = -1");
//! let err = Experiment::parse(&bad, "demo.toml".as_ref(), &Registry::default()).unwrap_err();
//! assert!(err.to_string().starts_with("demo.toml:12:"), "{err}");
//! # Ok::<(), suffice::Error>(())
//! ```

mod data;
mod in_place;
mod locate;
mod overrides;
mod preflight;
mod registry;
mod scale;
pub mod schema;
mod terms;

/// The spec schema, field by field (`constraints/README.md`, whose code is tested here).
#[doc = include_str!("../../constraints/README.md")]
pub mod guide {}

pub use in_place::RunData;
pub use overrides::parse_override;
pub use preflight::Preflight;
pub use registry::{Base, ModelBuilder, ModelContext, Registry};
pub use scale::{FAR_ABOVE, FarAboveEpsilon};
pub use schema::Spec;

use crate::data::Rows;
use crate::error::{Error, Result};
use crate::model::{Activation, BoxModel, Mlp, MlpConfig, Residual};
use crate::problem::{ConstrainedProblem, Term};
use crate::solver::PrimalDualConfig;
use candle_core::Device;
use candle_nn::VarMap;
use schema::{DataSpec, ModelKind, ModelSpec};
use std::path::{Path, PathBuf};
use terms::{constraints_of, function, region};

/// A checked spec and the library objects built from it.
///
/// Which call reads the data (each reads through the input gate, `suffice::io`):
///
/// | to | call | checked (memory, split, dry run) | in place |
/// |---|---|---|---|
/// | train, as `suffice train` does | [`Experiment::run`] | yes | yes |
/// | hold the training and held-out rows in memory | [`Experiment::load_checked`] | yes | refused |
/// | the same, for a test or a tool that checks nothing | [`Experiment::load_data`] | no | refused |
/// | a run's rows whatever their kind (what `run` uses) | [`Experiment::load_source_checked`] | yes | yes |
/// | a finished run's rows, to score it (`suffice eval`) | [`Experiment::load_source`] | no | yes |
/// | the test rows `data.test` names | [`Experiment::load_test`] | no | no |
pub struct Experiment {
    spec: Spec,
    file: PathBuf,
    text: String,
    data_override: Option<PathBuf>,
    /// A `kind = "given"` spec's rows and test rows.
    given: Option<(crate::data::Dataset, Option<crate::data::Dataset>)>,
    device_override: Option<crate::device::DeviceSpec>,
    problem: ConstrainedProblem,
    solver: PrimalDualConfig,
    base: Option<Base>,
    registry: Registry,
}

/// A field path and what is wrong with it, before it is located in the text.
struct Bad(String, String);

type Check<T> = std::result::Result<T, Bad>;

fn bad(field: impl Into<String>, message: impl Into<String>) -> Bad {
    Bad(field.into(), message.into())
}

fn lib(field: &str, e: Error) -> Bad {
    match e {
        Error::InvalidParameter { reason, .. } => bad(field, reason),
        other => bad(field, other.to_string()),
    }
}

fn check(
    spec: &Spec,
    reg: &Registry,
) -> Check<(ConstrainedProblem, PrimalDualConfig, Option<Base>)> {
    check_names_and_shapes(spec, reg)?;
    let base = match &spec.model.residual {
        Some(name) => Some(reg.base(name).map_err(|m| bad("model.residual", m))?),
        None => None,
    };
    // A residual label's base is looked up when the data are read; a name not
    // registered is refused here, before any.
    if let DataSpec::Episodes {
        residual: Some(name),
        ..
    } = &spec.data
    {
        reg.base(name).map_err(|m| bad("data.residual", m))?;
    }
    if let DataSpec::Episodes {
        label_function: Some(name),
        label,
        ..
    } = &spec.data
    {
        if label.is_some() {
            return Err(bad(
                "data.label_function",
                "give either `label` or `label_function`, not both",
            ));
        }
        reg.label(name).map_err(|m| bad("data.label_function", m))?;
    }

    let p = &spec.problem;
    let objective = Term {
        function: function(&p.objective.function, "problem.objective.function", reg)?,
        region: region(&p.objective.region, "problem.objective.region", reg)?,
    };
    let constraints = constraints_of(&p.constraints, "problem.constraints", reg)?;
    let pointwise = constraints_of(&p.pointwise, "problem.pointwise", reg)?;
    for (i, q) in p.pointwise.iter().enumerate() {
        if let Some(j) = p
            .constraints
            .iter()
            .position(|c| crate::problem::same_name(&c.name, &q.name))
        {
            return Err(bad(
                format!("problem.pointwise[{i}].name"),
                format!(
                    "`{}` names problem.constraints[{j}] too: every term's name is its own \
                     in reports and scores",
                    q.name
                ),
            ));
        }
    }
    let problem = ConstrainedProblem::from_parts(objective, constraints, pointwise, p.estimator);

    if !(p.confidence > 0.0 && p.confidence < 1.0) {
        return Err(bad(
            "problem.confidence",
            format!(
                "a confidence level lies strictly between 0 and 1 (0.95: 95 %), got {}",
                p.confidence
            ),
        ));
    }
    let solver = check_solver(spec)?;
    Ok((problem, solver, base))
}

/// The name, output folder, data and model sections on their own.
fn check_names_and_shapes(spec: &Spec, reg: &Registry) -> Check<()> {
    if spec.name.trim().is_empty() {
        return Err(bad("name", "expected a non-empty name"));
    }
    let plain = |c: char| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.');
    if !spec.name.chars().all(plain) || spec.name.starts_with('.') || spec.name.len() > 128 {
        return Err(bad(
            "name",
            "a run's name is one folder name (letters, digits, `-`, `_`, `.`; not starting \
             with `.`): the run writes to `outputs.dir/<name>`",
        ));
    }
    if spec.outputs.dir.as_os_str().is_empty() || !spec.outputs.dir.is_relative() {
        return Err(bad(
            "outputs.dir",
            "expected a path relative to the spec file; give `--out DIR` on the command \
             line to write elsewhere",
        ));
    }
    let h = data::held_out(&spec.data);
    if !(0.0..1.0).contains(&h) {
        return Err(bad(
            "data.held_out",
            format!("expected a fraction in [0, 1), got {h}"),
        ));
    }
    match &spec.data {
        DataSpec::Safetensors {
            in_place: true,
            held_out,
            ..
        } if *held_out > 0.0 => {
            return Err(bad(
                "data.in_place",
                format!(
                    "a file read in place is not split (held_out = {held_out}): set held_out = 0 and give a `test` file"
                ),
            ));
        }
        DataSpec::Csv { target, .. } if target.is_empty() => {
            return Err(bad("data.target", "expected at least one column"));
        }
        DataSpec::Episodes { state, .. } if state.is_empty() => {
            return Err(bad(
                "data.state",
                "an episode log needs at least one state column",
            ));
        }
        DataSpec::Episodes { horizon: 0, .. } => {
            return Err(bad("data.horizon", "expected at least 1 step"));
        }
        DataSpec::Generated { samples: 0, .. } => {
            return Err(bad("data.samples", "expected at least 1 sample"));
        }
        DataSpec::Generated {
            seed,
            test: Some(t),
            ..
        } if t.samples == 0 || t.seed == *seed => {
            let (field, m) = match t.samples {
                0 => ("data.test.samples", "expected at least 1 sample"),
                _ => (
                    "data.test.seed",
                    "the test seed is the training data's: the test rows would be training rows",
                ),
            };
            return Err(bad(field, m));
        }
        DataSpec::Generated { generator, .. } => {
            reg.generator(generator)
                .map_err(|m| bad("data.generator", m))?;
        }
        _ => {}
    }
    check_model(&spec.model, reg)
}

/// The model section: an MLP's widths, or a registered builder's name.
fn check_model(m: &ModelSpec, reg: &Registry) -> Check<()> {
    match m.kind {
        ModelKind::Mlp => {
            if let Some(field) = [
                ("model.name", m.name.is_some()),
                ("model.options", !m.options.is_empty()),
            ]
            .iter()
            .find_map(|&(f, given)| given.then_some(f))
            {
                return Err(bad(
                    field,
                    "is for `kind = \"custom\"` models; the MLP takes `hidden` and `activation`",
                ));
            }
            if m.hidden.is_empty() {
                return Err(bad("model.hidden", "expected at least one hidden layer"));
            }
            if let Some(i) = m.hidden.iter().position(|&w| w == 0) {
                return Err(bad(
                    format!("model.hidden[{i}]"),
                    "expected a width of at least 1",
                ));
            }
        }
        ModelKind::Custom => {
            if !m.hidden.is_empty() || m.activation != Activation::default() {
                let field = if m.hidden.is_empty() {
                    "model.activation"
                } else {
                    "model.hidden"
                };
                return Err(bad(
                    field,
                    "is for the MLP; give a custom model's settings in `model.options`",
                ));
            }
            let Some(name) = &m.name else {
                return Err(bad(
                    "model.kind",
                    "a custom model needs `name`, the name it is registered under",
                ));
            };
            reg.model(name).map_err(|e| bad("model.name", e))?;
        }
    }
    Ok(())
}

/// Each constraint's `margin`: below `ε` and on an inequality; `"auto"` with validation.
fn check_margins(spec: &Spec) -> Check<()> {
    use schema::Margin;
    let p = &spec.problem;
    for (i, c) in p.pointwise.iter().enumerate() {
        if c.margin.is_some() {
            return Err(bad(
                format!("problem.pointwise[{i}].margin"),
                "a pointwise constraint has no margin: tighten its `epsilon` instead",
            ));
        }
    }
    for (i, c) in p.constraints.iter().enumerate() {
        let field = format!("problem.constraints[{i}].margin");
        match c.margin {
            None => {}
            Some(_) if c.sense == crate::problem::Sense::Equal => {
                return Err(bad(
                    field,
                    "an equality has no margin: its target is ε itself",
                ));
            }
            Some(Margin::Fixed(m)) if !(m.is_finite() && m >= 0.0 && m < c.epsilon) => {
                return Err(bad(
                    field,
                    format!("expected 0 ≤ margin < ε = {}, got {m}", c.epsilon),
                ));
            }
            Some(Margin::Auto(_)) if spec.solver.validation.is_none() => {
                return Err(bad(
                    field,
                    "\"auto\" sets the margin from the held-out rows at each validation \
                     scoring: add `[solver.validation]` (and held-out rows), or give a number",
                ));
            }
            Some(_) => {}
        }
    }
    Ok(())
}

/// The solver section, with the constraints' own dual rules.
fn check_solver(spec: &Spec) -> Check<PrimalDualConfig> {
    let p = &spec.problem;
    let s = &spec.solver;
    let solver = s.config(&p.constraints);
    s.feasibility
        .check()
        .map_err(|e| lib("solver.feasibility", e))?;
    solver.build().map_err(|e| match e {
        Error::InvalidParameter { name, reason } if name.starts_with("per_constraint.") => {
            let (_, rest) = name.split_once('.').unwrap_or(("", &name));
            let (cname, field) = rest.split_once('.').unwrap_or((rest, ""));
            let i = p
                .constraints
                .iter()
                .position(|c| c.name == cname)
                .unwrap_or(0);
            bad(format!("problem.constraints[{i}].{field}"), reason)
        }
        Error::InvalidParameter { name, reason } => bad(format!("solver.{name}"), reason),
        other => bad("solver", other.to_string()),
    })?;
    // What the solver's `init` would refuse at the first step of `train`.
    for (i, c) in p.constraints.iter().enumerate() {
        let (config, field) = match &c.dual {
            Some(d) => (d, format!("problem.constraints[{i}].dual")),
            None => (&s.dual, "solver.dual".to_string()),
        };
        let rule = config.build().map_err(|e| lib(&field, e))?;
        if rule.in_units_of_epsilon() && (c.epsilon.is_nan() || c.epsilon <= 0.0) {
            return Err(bad(
                format!("problem.constraints[{i}].epsilon"),
                format!(
                    "the `{}` rule (`{field}`) measures violations in units of ε: `{}` needs ε > 0, not {}",
                    rule.name(),
                    c.name,
                    c.epsilon
                ),
            ));
        }
        if !rule.supports(c.sense) {
            return Err(bad(
                format!("problem.constraints[{i}].sense"),
                format!(
                    "the `{}` rule (`{field}`) cannot take the equality constraint `{}`",
                    rule.name(),
                    c.name
                ),
            ));
        }
    }
    check_margins(spec)?;
    if s.order == crate::solver::UpdateOrder::Extragradient && !p.pointwise.is_empty() {
        return Err(bad(
            "solver.order",
            "extragradient does not take pointwise constraints; use `simultaneous` or `alternating`",
        ));
    }
    if s.batch_size == 0 {
        return Err(bad("solver.batch_size", "expected at least 1"));
    }
    if let Some(v) = &s.validation {
        if v.every == 0 {
            return Err(bad("solver.validation.every", "expected at least 1"));
        }
        if v.patience == Some(0) {
            return Err(bad("solver.validation.patience", "expected at least 1"));
        }
        if data::held_out(&spec.data) == 0.0 {
            return Err(bad(
                "solver.validation",
                "scores the held-out rows: set `data.held_out` (a fraction in (0, 1))",
            ));
        }
    }
    let warmup = match s.schedule {
        crate::solver::Schedule::Constant { warmup }
        | crate::solver::Schedule::Step { warmup, .. }
        | crate::solver::Schedule::Cosine { warmup, .. } => warmup,
    };
    if let Some(n) = s.steps.filter(|&n| warmup >= n && warmup > 0) {
        return Err(bad(
            "solver.schedule.warmup",
            format!(
                "a warm-up of {warmup} steps in a run of {n}: the rate would never reach \
                 `solver.primal.lr` (shorten the warm-up or train longer)"
            ),
        ));
    }
    match (s.steps, s.epochs) {
        (None, None) => return Err(bad("solver.steps", "expected `steps` or `epochs`")),
        (Some(_), Some(_)) => {
            return Err(bad("solver.epochs", "give `steps` or `epochs`, not both"));
        }
        (Some(0), _) => return Err(bad("solver.steps", "expected at least 1")),
        (_, Some(0)) => return Err(bad("solver.epochs", "expected at least 1")),
        _ => {}
    }
    Ok(solver)
}

/// A TOML or schema error, located at the key or token it names.
fn toml_error(text: &str, file: &Path, e: &toml::de::Error) -> Error {
    let mut offset = e.span().map_or(0, |s| s.start);
    // Errors inside tagged enums come with the span of the whole table: point at the
    // token the message names (`-3`, `label`, `regions`) within it instead.
    if let (Some(span), Some(token)) = (e.span(), e.message().split('`').nth(1)) {
        // The span may be just the table's header: look on to the next header.
        let rest = text.get(span.start..).unwrap_or("");
        let end = rest
            .get(1..)
            .and_then(|r| r.find("\n["))
            .map_or(rest.len(), |i| i + 1)
            .max(span.len());
        if let Some(inner) = rest.get(..end.min(rest.len())).and_then(|t| t.find(token)) {
            offset = span.start + inner;
        }
    }
    let (line, column) = locate::line_col(text, offset);
    let is_key = |k: &str| {
        !k.is_empty()
            && k.len() < 60
            && k.chars()
                .all(|c| c.is_alphanumeric() || c == '_' || c == '-' || c == '.')
    };
    let word: String = text[locate::floor_char(text, offset)..]
        .chars()
        .take_while(|c| c.is_alphanumeric() || *c == '_' || *c == '-' || *c == '.')
        .collect();
    let unknown_key =
        e.message().starts_with("unknown field") || e.message().contains("missing field");
    let field = if unknown_key && is_key(&word) {
        Some(word)
    } else {
        key_before(text, offset)
    };
    Error::Spec {
        file: file.to_path_buf(),
        line,
        column,
        field: field.unwrap_or_else(|| "<document>".into()),
        message: e.message().trim().to_string(),
    }
}

/// The key that the value at `offset` belongs to: the last `key =` before it on its line.
fn key_before(text: &str, offset: usize) -> Option<String> {
    let offset = locate::floor_char(text, offset);
    let line_start = text[..offset].rfind('\n').map_or(0, |i| i + 1); // '\n' is one byte
    let before = &text[line_start..offset];
    let eq = before.rfind('=')?;
    let key = before[..eq].trim_end();
    let start = key
        .char_indices()
        .rev()
        .find(|&(_, c)| !(c.is_alphanumeric() || c == '_' || c == '-' || c == '.'))
        .map_or(0, |(i, c)| i + c.len_utf8());
    let key = &key[start..];
    (!key.is_empty()).then(|| key.to_string())
}

impl Experiment {
    /// Reads, parses and checks a spec file.
    pub fn load(path: impl AsRef<Path>, registry: &Registry) -> Result<Self> {
        let path = path.as_ref();
        let text = crate::io::read_text(path)?;
        Self::parse(&text, path, registry)
    }

    /// Parses and checks spec text; `file` names it in errors and anchors relative paths.
    pub fn parse(text: &str, file: &Path, registry: &Registry) -> Result<Self> {
        let spec: Spec = toml::from_str(text).map_err(|e| toml_error(text, file, &e))?;
        let (problem, solver, base) = check(&spec, registry).map_err(|Bad(field, message)| {
            let (line, column) = locate::line_col(text, locate::offset_of(text, &field));
            Error::Spec {
                file: file.to_path_buf(),
                line,
                column,
                field,
                message,
            }
        })?;
        let located = |field: &str, message: String| {
            let (line, column) = locate::line_col(text, locate::offset_of(text, field));
            Error::Spec {
                file: file.to_path_buf(),
                line,
                column,
                field: field.to_string(),
                message,
            }
        };
        if let DataSpec::Csv { path, test, .. }
        | DataSpec::Safetensors { path, test, .. }
        | DataSpec::Episodes { path, test, .. } = &spec.data
        {
            let named =
                std::iter::once(("data.path", path)).chain(test.iter().map(|t| ("data.test", t)));
            for (field, p) in named {
                preflight::contained(file, p).map_err(|m| {
                    located(
                        field,
                        format!(
                            "{m}; give `--data PATH` on the command line to read a file elsewhere"
                        ),
                    )
                })?;
            }
        }
        Ok(Experiment {
            spec,
            file: file.to_path_buf(),
            text: text.to_string(),
            data_override: None,
            given: None,
            device_override: None,
            problem,
            solver,
            base,
            registry: registry.clone(),
        })
    }

    /// Trains and evaluates on `device` instead of the spec's (the command line's `--device`).
    pub fn set_device(&mut self, device: crate::device::DeviceSpec) {
        self.device_override = Some(device);
    }

    /// The device to train and evaluate on, opened: the one [`set_device`](Self::set_device)
    /// gave, else the spec's `device` (default `"cpu"`). An error when this build or this
    /// machine lacks it, located at the spec's `device` key when the spec named it.
    pub fn device(&self) -> Result<candle_core::Device> {
        let named = self.device_override.unwrap_or(self.spec.device);
        named.open().map_err(|e| {
            let message = match e {
                Error::InvalidParameter { reason, .. } => reason,
                other => other.to_string(),
            };
            if self.device_override.is_some() {
                return Error::invalid("--device", message);
            }
            let (line, column) =
                locate::line_col(&self.text, locate::offset_of(&self.text, "device"));
            Error::Spec {
                file: self.file.clone(),
                line,
                column,
                field: "device".into(),
                message,
            }
        })
    }

    /// The spec as read (with defaults filled in).
    pub fn spec(&self) -> &Spec {
        &self.spec
    }

    /// The spec as TOML text.
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string(&self.spec).map_err(|e| Error::invalid("spec", e.to_string()))
    }

    /// The constrained problem.
    pub fn problem(&self) -> &ConstrainedProblem {
        &self.problem
    }

    /// When each constraint counts as met: its own `feasibility`, else `solver.feasibility`.
    pub fn met_rule(&self) -> crate::problem::MetRule {
        crate::problem::MetRule::new(
            self.spec.solver.feasibility,
            self.problem
                .constraints()
                .iter()
                .map(|c| c.feasibility)
                .collect(),
        )
    }

    /// `model` scored on all of `data` under the spec's problem and tolerances.
    pub fn evaluate<M: candle_nn::Module + ?Sized, R: Rows + ?Sized>(
        &self,
        model: &M,
        data: &R,
        device: &Device,
    ) -> Result<crate::problem::Scores> {
        crate::problem::evaluate(&self.problem, model, data, device, &self.met_rule())
    }

    /// `model` scored on rows it was not trained on (held-out or test rows), each
    /// constraint with its bound at the spec's `problem.confidence`
    /// ([`Scores::certify`](crate::problem::Scores::certify)).
    pub fn evaluate_new_rows<M: candle_nn::Module + ?Sized, R: Rows + ?Sized>(
        &self,
        model: &M,
        data: &R,
        device: &Device,
    ) -> Result<crate::problem::Scores> {
        let rule = self.met_rule();
        let mut scores = crate::problem::evaluate(&self.problem, model, data, device, &rule)?;
        scores.certify(self.spec.problem.confidence, &rule)?;
        Ok(scores)
    }

    /// The solver settings (already checked).
    pub fn solver(&self) -> &PrimalDualConfig {
        &self.solver
    }

    /// Where the spec came from.
    pub fn file(&self) -> &Path {
        &self.file
    }

    /// The run's output folder: `outputs.dir/<name>`, relative to the spec file, which
    /// must lie inside the spec's folder or the working folder (`--out` goes elsewhere).
    pub fn output_dir(&self) -> Result<PathBuf> {
        let s = &self.spec;
        let dir = preflight::contained(&self.file, &s.outputs.dir).map_err(|m| {
            self.located(
                "outputs.dir",
                format!("{m}; give `--out DIR` on the command line to write elsewhere"),
            )
        })?;
        Ok(dir.join(&s.name))
    }

    /// An error located at `field` of the spec text.
    pub(crate) fn located(&self, field: &str, message: String) -> Error {
        let (line, column) = locate::line_col(&self.text, locate::offset_of(&self.text, field));
        Error::Spec {
            file: self.file.clone(),
            line,
            column,
            field: field.to_string(),
            message,
        }
    }

    /// The MLP's shape for `data`.
    pub fn mlp_config<R: Rows + ?Sized>(&self, data: &R) -> MlpConfig {
        MlpConfig {
            input: data.dim(crate::data::Block::Input),
            hidden: self.spec.model.hidden.clone(),
            output: data.dim(crate::data::Block::Target),
            activation: self.spec.model.activation,
        }
    }

    /// Builds the model for `data` with seeded weights in `varmap` (prefix `net`): the MLP,
    /// or the registered builder of a `kind = "custom"` model, standardised with `data`'s
    /// statistics when the spec asks (loading a checkpoint then replaces them with the
    /// stored ones), with the analytic base under it when the spec names one.
    pub fn build_model<R: Rows + ?Sized>(
        &self,
        data: &R,
        varmap: &VarMap,
        device: &Device,
    ) -> Result<BoxModel> {
        self.check_memory(data, 0.0)?;
        let seed = self.spec.solver.seed;
        let net: Box<dyn candle_nn::Module + Send + Sync> = match (
            &self.spec.model.kind,
            &self.spec.model.name,
        ) {
            (ModelKind::Custom, Some(name)) => {
                let build = self
                    .registry
                    .model(name)
                    .map_err(|m| self.located("model.name", m))?;
                let vb =
                    crate::model::seeded_var_builder(varmap, seed, candle_core::DType::F32, device);
                let ctx = ModelContext {
                    input: data.dim(crate::data::Block::Input),
                    output: data.dim(crate::data::Block::Target),
                    vb: vb.pp("net"),
                    device,
                    seed,
                    options: &self.spec.model.options,
                };
                let model = build(&ctx).map_err(|e| {
                    self.located("model", format!("the model builder `{name}` failed: {e}"))
                })?;
                if varmap.all_vars().is_empty() {
                    return Err(self.located(
                        "model.name",
                        format!("the model builder `{name}` made no variables: build them from `ctx.vb`, or nothing trains"),
                    ));
                }
                model
            }
            _ => Box::new(Mlp::seeded(
                &self.mlp_config(data),
                varmap,
                "net",
                seed,
                device,
            )?),
        };
        let net = if self.spec.model.standardize {
            let base = self.base.as_ref().map(|b| b as &dyn candle_nn::Module);
            crate::model::Standardizer::fit(data, base, device)?.store(varmap, device)?;
            Box::new(crate::model::Standardized::new(BoxModel(net), varmap)?)
        } else {
            net
        };
        Ok(BoxModel(match &self.base {
            Some(base) => Box::new(Residual::new(base.clone(), BoxModel(net))),
            None => net,
        }))
    }
}

impl std::fmt::Debug for Experiment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Experiment")
            .field("file", &self.file)
            .field("spec", &self.spec)
            .finish()
    }
}
