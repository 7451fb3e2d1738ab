//! Names a spec can refer to: user regions, functions, analytic bases and data generators.

use crate::data::Dataset;
use crate::error::Result;
use crate::function::{SampleFn, SharedFn};
use crate::region::{Region, SharedRegion};
use candle_core::Tensor;
use candle_nn::Module;
use std::collections::BTreeMap;
use std::sync::Arc;

/// A data generator: `(samples, seed) → data set`.
pub type Generator = Arc<dyn Fn(usize, u64) -> Result<Dataset> + Send + Sync>;

/// An analytic model shared between specs.
#[derive(Clone)]
pub struct Base(pub Arc<dyn Module + Send + Sync>);

impl Module for Base {
    fn forward(&self, xs: &Tensor) -> candle_core::Result<Tensor> {
        self.0.forward(xs)
    }
}

/// What `kind = "custom"` regions and functions, `model.residual` and generated data
/// refer to. [`Registry::default`] has the built-in generator `multiscale`.
#[derive(Clone)]
pub struct Registry {
    regions: BTreeMap<String, SharedRegion>,
    functions: BTreeMap<String, SharedFn>,
    bases: BTreeMap<String, Base>,
    generators: BTreeMap<String, Generator>,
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
            bases: BTreeMap::new(),
            generators: BTreeMap::new(),
        }
    }

    /// Registers a region under `name`.
    pub fn register_region(
        &mut self,
        name: impl Into<String>,
        region: impl Region + 'static,
    ) -> &mut Self {
        self.regions.insert(name.into(), Arc::new(region));
        self
    }

    /// Registers a per-sample function under `name`.
    pub fn register_function(
        &mut self,
        name: impl Into<String>,
        function: impl SampleFn + 'static,
    ) -> &mut Self {
        self.functions.insert(name.into(), Arc::new(function));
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
