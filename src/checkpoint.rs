//! Checkpoints: the model's weights and the whole solver state in one safetensors file,
//! written atomically, so that a run can stop and resume exactly.
//!
//! The file holds every model variable under its `VarMap` name, Adam's moments under
//! `__adam.m.<name>` and `__adam.v.<name>`, and in the header (key `suffice`) the step
//! counter, `λ`, the dual rule's state, the optimiser's step count and the batch sampler
//! (its permutation, position and RNG state), as TOML.

use crate::data::Sampler;
use crate::error::{Error, Result};
use crate::solver::{PrimalDual, StochasticProblem};
use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;

/// The solver's state as stored in the header.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolverState {
    /// Steps taken.
    pub step: u64,
    /// Multipliers.
    pub lambda: Vec<f64>,
    /// The dual rule's internal state.
    pub rule: Vec<f64>,
    /// The primal optimiser's step count.
    pub optimizer_steps: u64,
    /// The batch sampler, when there is one.
    pub sampler: Option<Sampler>,
    /// Per-sample multipliers of the pointwise constraints.
    #[serde(default)]
    pub pointwise: Vec<Vec<f64>>,
}

fn names_by_id(varmap: &VarMap) -> Result<HashMap<candle_core::TensorId, String>> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::invalid("varmap", "the VarMap's lock is poisoned"))?;
    Ok(data
        .iter()
        .map(|(k, v)| (v.as_tensor().id(), k.clone()))
        .collect())
}

/// Writes model and solver state to `path` (atomically).
pub fn save(
    path: &Path,
    varmap: &VarMap,
    solver: &PrimalDual,
    sampler: Option<&Sampler>,
) -> Result<()> {
    let mut tensors: Vec<(String, Tensor)> = {
        let data = varmap
            .data()
            .lock()
            .map_err(|_| Error::invalid("varmap", "the VarMap's lock is poisoned"))?;
        data.iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect()
    };
    let ids = names_by_id(varmap)?;
    let mut optimizer_steps = 0;
    if let Some(opt) = solver.optimizer() {
        optimizer_steps = opt.steps();
        for (var, (m, v)) in opt.vars().iter().zip(opt.moments()) {
            let name = ids.get(&var.as_tensor().id()).ok_or_else(|| {
                Error::invalid(
                    "varmap",
                    "the solver trains a variable that is not in this VarMap",
                )
            })?;
            tensors.push((format!("__adam.m.{name}"), m.clone()));
            tensors.push((format!("__adam.v.{name}"), v.clone()));
        }
    }
    let state = SolverState {
        step: solver.steps(),
        lambda: solver.lambda().to_vec(),
        rule: solver.rule().state(),
        optimizer_steps,
        sampler: sampler.cloned(),
        pointwise: solver.pointwise_multipliers().to_vec(),
    };
    let header =
        toml::to_string(&state).map_err(|e| Error::invalid("checkpoint", e.to_string()))?;
    let meta = HashMap::from([("suffice".to_string(), header)]);
    let bytes =
        safetensors::tensor::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), Some(meta))
            .map_err(|e| Error::invalid("checkpoint", e.to_string()))?;
    crate::io::write_atomic(path, &bytes)
}

/// Sets every variable of `varmap` from `tensors` (read from `path`).
fn set_weights(tensors: &HashMap<String, Tensor>, varmap: &VarMap, path: &Path) -> Result<()> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::invalid("varmap", "the VarMap's lock is poisoned"))?;
    for (name, var) in data.iter() {
        let t = tensors.get(name).ok_or_else(|| Error::Data {
            origin: path.display().to_string(),
            row: 0,
            column: "<checkpoint>".into(),
            reason: format!("no tensor for variable `{name}`"),
        })?;
        var.set(&t.to_device(var.device())?)?;
    }
    Ok(())
}

/// Reads only the model weights of a checkpoint into `varmap` (build the model first).
pub fn load_weights(path: &Path, varmap: &VarMap) -> Result<()> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    set_weights(
        &candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?,
        varmap,
        path,
    )
}

/// Reads a checkpoint: sets every variable of `varmap` (build the model first), restores
/// the solver (initialised on the same problem) and returns the stored sampler.
pub fn load(path: &Path, varmap: &VarMap, solver: &mut PrimalDual) -> Result<Option<Sampler>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = |m: String| Error::Data {
        origin: path.display().to_string(),
        row: 0,
        column: "<checkpoint>".into(),
        reason: m,
    };
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| bad(e.to_string()))?;
    let text = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("suffice"))
        .ok_or_else(|| bad("no solver state in the header".into()))?;
    let state: SolverState = toml::from_str(text).map_err(|e| bad(e.to_string()))?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)?;
    set_weights(&tensors, varmap, path)?;
    let ids = names_by_id(varmap)?;
    if let Some(opt) = solver.optimizer_mut() {
        if !opt.moments().is_empty() {
            let moments = opt
                .vars()
                .iter()
                .map(|var| {
                    let name = ids
                        .get(&var.as_tensor().id())
                        .ok_or_else(|| bad("unknown variable".into()))?;
                    let get = |k: String| {
                        tensors
                            .get(&k)
                            .cloned()
                            .ok_or_else(|| bad(format!("no tensor `{k}`")))
                    };
                    Ok((
                        get(format!("__adam.m.{name}"))?,
                        get(format!("__adam.v.{name}"))?,
                    ))
                })
                .collect::<Result<Vec<_>>>()?;
            opt.restore(moments, state.optimizer_steps)?;
        }
    } else if state.step > 0 {
        return Err(Error::invalid(
            "solver",
            "initialise the solver on its problem before loading a checkpoint",
        ));
    }
    solver.set_lambda(state.lambda)?;
    solver.set_pointwise_multipliers(state.pointwise)?;
    solver.rule_mut().set_state(&state.rule)?;
    solver.set_steps(state.step);
    Ok(state.sampler)
}

/// Resumes a run: initialises `solver` on `problem`, loads the checkpoint into `varmap`
/// and the solver, and puts the sampler back, so the next step is the one the saved run
/// would have taken.
pub fn resume<P: StochasticProblem + ?Sized>(
    path: &Path,
    varmap: &VarMap,
    solver: &mut PrimalDual,
    problem: &mut P,
) -> Result<()> {
    solver.init(&*problem)?;
    if let Some(sampler) = load(path, varmap, solver)? {
        problem.restore_sampler(sampler)?;
    }
    Ok(())
}
