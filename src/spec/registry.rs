//! Names a spec can refer to: user regions, functions, model builders, analytic bases and
//! data generators.

use crate::data::Dataset;
use crate::error::{Error, Result};
use crate::function::{SampleFn, SharedFn};
use crate::region::{Region, SharedRegion};
use candle_core::Tensor;
use candle_nn::Module;
use std::collections::BTreeMap;
use std::sync::Arc;

/// A data generator: `(samples, seed) → data set`.
pub type Generator = Arc<dyn Fn(usize, u64) -> Result<Dataset> + Send + Sync>;

/// What a registered model builder is given: the data's widths, a seeded `VarBuilder`
/// (prefix `net`) to make its variables with, the device and the spec's `model.options`.
pub struct ModelContext<'a> {
    /// Input width: state and action side by side.
    pub input: usize,
    /// Output width: the target's.
    pub output: usize,
    /// Builds the model's variables, drawn from the spec's seed by name.
    pub vb: candle_nn::VarBuilder<'a>,
    /// The device the model runs on.
    pub device: &'a candle_core::Device,
    /// `solver.seed`, for anything else the builder draws.
    pub seed: u64,
    pub(crate) options: &'a toml::Table,
}

impl<'a> ModelContext<'a> {
    /// The context a spec's run gives a builder, made by hand: to call a registered
    /// builder from library code as `suffice train` calls it (`vb` as
    /// [`seeded_var_builder`](crate::model::seeded_var_builder) makes it, prefix `net`).
    ///
    /// ```
    /// use candle_core::{DType, Device};
    /// use candle_nn::VarMap;
    /// use suffice::spec::ModelContext;
    /// #[derive(serde::Deserialize)]
    /// struct Options { hidden: usize }
    /// let (varmap, dev) = (VarMap::new(), Device::Cpu);
    /// let vb = suffice::model::seeded_var_builder(&varmap, 7, DType::F32, &dev).pp("net");
    /// let options: toml::Table = toml::from_str("hidden = 16")?;
    /// let ctx = ModelContext::new(3, 2, vb, &dev, 7, &options);
    /// assert_eq!(ctx.options::<Options>()?.hidden, 16);
    /// // A builder would make its layers from `ctx.vb`: here, one linear layer.
    /// let layer = suffice::nn::linear(ctx.input, ctx.output, ctx.vb.pp("l1"))?;
    /// assert_eq!(layer.weight().dims(), [2, 3]);
    /// assert!(varmap.data().lock().unwrap().contains_key("net.l1.weight"));
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn new(
        input: usize,
        output: usize,
        vb: candle_nn::VarBuilder<'a>,
        device: &'a candle_core::Device,
        seed: u64,
        options: &'a toml::Table,
    ) -> Self {
        ModelContext {
            input,
            output,
            vb,
            device,
            seed,
            options,
        }
    }

    /// The spec's `model.options`, read into the builder's own settings type; an
    /// unknown or ill-typed key is an error naming `model.options`.
    pub fn options<T: serde::de::DeserializeOwned>(&self) -> Result<T> {
        T::deserialize(toml::Value::Table(self.options.clone()))
            .map_err(|e| Error::invalid("model.options", e.to_string()))
    }

    /// The raw `model.options` table.
    pub fn options_table(&self) -> &toml::Table {
        self.options
    }
}

/// A model builder: [`ModelContext`] → the model.
pub type ModelBuilder =
    Arc<dyn Fn(&ModelContext) -> Result<Box<dyn Module + Send + Sync>> + Send + Sync>;

/// An analytic model shared between specs.
#[derive(Clone)]
pub struct Base(pub Arc<dyn Module + Send + Sync>);

impl Module for Base {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        self.0.forward(xs)
    }
}

/// What `kind = "custom"` regions, functions and models, `model.residual` and generated
/// data refer to. [`Registry::default`] has the built-in generator `multiscale`.
#[derive(Clone)]
pub struct Registry {
    regions: BTreeMap<String, SharedRegion>,
    functions: BTreeMap<String, SharedFn>,
    models: BTreeMap<String, ModelBuilder>,
    bases: BTreeMap<String, Base>,
    generators: BTreeMap<String, Generator>,
    labels: BTreeMap<String, crate::data::episodes::LabelFn>,
}

impl Default for Registry {
    fn default() -> Self {
        let mut r = Registry::empty();
        r.register_generator("multiscale", |n, seed| {
            crate::data::synthetic::multiscale(n, seed)
        });
        r
    }
}

/// A registered region or function: described by its name where it has no description
/// of its own (a closure), so reports say which one.
struct Named<T> {
    name: String,
    inner: T,
}

impl<T: Region> Region for Named<T> {
    fn mask(&self, batch: &crate::data::Batch) -> Result<Tensor> {
        self.inner.mask(batch)
    }
    fn describe(&self) -> String {
        match self.inner.describe() {
            d if d == "custom region" => format!("`{}`", self.name),
            d => d,
        }
    }
    fn is_everywhere(&self) -> bool {
        self.inner.is_everywhere()
    }
}

impl<T: SampleFn> SampleFn for Named<T> {
    fn eval(&self, prediction: &Tensor, batch: &crate::data::Batch) -> Result<Tensor> {
        self.inner.eval(prediction, batch)
    }
    fn describe(&self) -> String {
        match self.inner.describe() {
            d if d == "custom function" => format!("`{}`", self.name),
            d => d,
        }
    }
}

fn names<V>(m: &BTreeMap<String, V>) -> String {
    if m.is_empty() {
        "none are registered".into()
    } else {
        format!(
            "registered: {}",
            m.keys().cloned().collect::<Vec<_>>().join(", ")
        )
    }
}

impl Registry {
    /// A registry with nothing in it.
    pub fn empty() -> Self {
        Registry {
            regions: BTreeMap::new(),
            functions: BTreeMap::new(),
            models: BTreeMap::new(),
            bases: BTreeMap::new(),
            generators: BTreeMap::new(),
            labels: BTreeMap::new(),
        }
    }

    /// Registers a region under `name`.
    pub fn register_region(
        &mut self,
        name: impl Into<String>,
        region: impl Region + 'static,
    ) -> &mut Self {
        let name = name.into();
        let named = Named {
            name: name.clone(),
            inner: region,
        };
        self.regions.insert(name, Arc::new(named));
        self
    }

    /// Registers a per-sample function under `name`.
    pub fn register_function(
        &mut self,
        name: impl Into<String>,
        function: impl SampleFn + 'static,
    ) -> &mut Self {
        let name = name.into();
        let named = Named {
            name: name.clone(),
            inner: function,
        };
        self.functions.insert(name, Arc::new(named));
        self
    }

    /// Registers a model builder under `name`, for `[model] kind = "custom"`. It builds
    /// every variable from `ctx.vb` (so they are seeded, trained and checkpointed) and
    /// returns the model; the crate's layers in [`crate::nn`] are the fast ones.
    pub fn register_model<M, F>(&mut self, name: impl Into<String>, build: F) -> &mut Self
    where
        M: Module + Send + Sync + 'static,
        F: Fn(&ModelContext) -> Result<M> + Send + Sync + 'static,
    {
        let build: ModelBuilder =
            Arc::new(move |ctx| build(ctx).map(|m| Box::new(m) as Box<dyn Module + Send + Sync>));
        self.models.insert(name.into(), build);
        self
    }

    /// Registers an analytic model (input: state and action; output: target) under `name`.
    pub fn register_base(
        &mut self,
        name: impl Into<String>,
        base: impl Module + Send + Sync + 'static,
    ) -> &mut Self {
        self.bases.insert(name.into(), Base(Arc::new(base)));
        self
    }

    /// Registers a data generator under `name`.
    pub fn register_generator(
        &mut self,
        name: impl Into<String>,
        generator: impl Fn(usize, u64) -> Result<Dataset> + Send + Sync + 'static,
    ) -> &mut Self {
        self.generators.insert(name.into(), Arc::new(generator));
        self
    }

    /// Registers a label function for episode logs under `name` (`[data] label_function`):
    /// `(s_t, the actions from t on, s_{t+k})` → the label, one value per name in
    /// `columns`.
    pub fn register_label(
        &mut self,
        name: impl Into<String>,
        columns: &[&str],
        label: impl Fn(&[f32], &[f32], &[f32]) -> Vec<f32> + Send + Sync + 'static,
    ) -> &mut Self {
        let names = columns.iter().map(|c| c.to_string()).collect();
        self.labels.insert(
            name.into(),
            crate::data::episodes::LabelFn::new(names, label),
        );
        self
    }

    pub(crate) fn label(
        &self,
        name: &str,
    ) -> std::result::Result<crate::data::episodes::LabelFn, String> {
        self.labels
            .get(name)
            .cloned()
            .ok_or_else(|| format!("no label function named `{name}` ({})", names(&self.labels)))
    }

    pub(crate) fn region(&self, name: &str) -> std::result::Result<SharedRegion, String> {
        self.regions
            .get(name)
            .cloned()
            .ok_or_else(|| format!("no region named `{name}` ({})", names(&self.regions)))
    }

    pub(crate) fn function(&self, name: &str) -> std::result::Result<SharedFn, String> {
        self.functions
            .get(name)
            .cloned()
            .ok_or_else(|| format!("no function named `{name}` ({})", names(&self.functions)))
    }

    pub(crate) fn model(&self, name: &str) -> std::result::Result<ModelBuilder, String> {
        self.models
            .get(name)
            .cloned()
            .ok_or_else(|| format!("no model named `{name}` ({})", names(&self.models)))
    }

    pub(crate) fn base(&self, name: &str) -> std::result::Result<Base, String> {
        self.bases
            .get(name)
            .cloned()
            .ok_or_else(|| format!("no analytic base named `{name}` ({})", names(&self.bases)))
    }

    pub(crate) fn generator(&self, name: &str) -> std::result::Result<Generator, String> {
        self.generators.get(name).cloned().ok_or_else(|| {
            format!(
                "no data generator named `{name}` ({})",
                names(&self.generators)
            )
        })
    }
}
