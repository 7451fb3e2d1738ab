//! The duality-gap estimate: the best feasible primal value against `min_θ L(θ, λ)` at
//! the final `λ`, approximated by more primal descent on a copy of `θ`.

use super::optim::PrimalOptimizer;
use super::primal_dual::PrimalDual;
use super::problem::StochasticProblem;
use super::report::GapEstimate;
use crate::error::{Error, Result};
use crate::problem::MetRule;

/// `(objective, L)` on all the data at the current `θ`, and whether it is feasible.
fn whole<P: StochasticProblem + ?Sized>(
    problem: &P,
    lambda: &[f64],
    rule: &MetRule,
    empty: &[bool],
) -> Result<(f64, f64, bool)> {
    let (objective, values) = problem.evaluate_full()?;
    let eps = problem.tolerances();
    let senses = problem.senses();
    let l = objective
        + lambda
            .iter()
            .zip(values.iter().zip(&eps))
            .map(|(l, (v, e))| l * (v - e))
            .sum::<f64>();
    // A constraint over an empty region measured nothing: not feasible.
    let feasible = rule.all_met(&values, &eps, &senses) && !empty.iter().any(|&e| e);
    Ok((objective, l, feasible))
}

/// Runs `steps` steps of the solver's primal optimiser (fresh state) on the plain
/// Lagrangian at the solver's final `λ`, then puts `θ` and the sampler back.
pub(super) fn estimate<P: StochasticProblem + ?Sized>(
    problem: &mut P,
    solver: &PrimalDual,
    steps: u64,
    primal: Option<f64>,
    rule: &MetRule,
) -> Result<GapEstimate> {
    let lambda = solver.lambda().to_vec();
    let run = solver
        .optimizer()
        .ok_or_else(|| Error::invalid("solver", "not initialised"))?;
    // The descent minimises L itself: the run's clipping and group rates, no weight decay
    // (it is not part of L), a constant rate.
    let config = run.config().without_weight_decay();
    let controls = super::Controls {
        schedule: super::Schedule::default(),
        clip_grad_norm: run.controls().clip_grad_norm,
        per_param: run
            .controls()
            .per_param
            .iter()
            .map(|&(scale, _)| (scale, 0.0))
            .collect(),
    };
    let empty = problem.empty_regions()?;
    let params = problem.params();
    let saved = params
        .iter()
        .map(|v| Ok(v.as_tensor().copy()?))
        .collect::<Result<Vec<_>>>()?;
    let sampler = problem.sampler().cloned();
    let mut best = primal;
    let result = (|| {
        let mut opt = PrimalOptimizer::new(config, params.clone())?.with_controls(controls)?;
        let eps = problem.tolerances();
        let late = steps - steps / 10;
        let mut at_late = None;
        for k in 0..steps {
            if k == late {
                at_late = Some(whole(&*problem, &lambda, rule, &empty)?.1);
            }
            problem.draw()?;
            let eval = problem.evaluate()?;
            let mut loss = eval.objective.clone();
            if let Some(values) = super::step::stacked(&eval, eps.len())? {
                let e = super::dual::multipliers(&eps, &values)?;
                let l = super::dual::multipliers(&lambda, &values)?;
                loss = (loss + values.sub(&e)?.mul(&l)?.sum_all()?)?;
            }
            opt.step(&super::step::gradients(&*problem, &loss)?)?;
        }
        let (objective, dual, feasible) = whole(&*problem, &lambda, rule, &empty)?;
        if !dual.is_finite() {
            return Err(Error::NonFinite {
                step: solver.steps(),
                quantity: "Lagrangian of the duality-gap descent".into(),
            });
        }
        if feasible {
            best = Some(best.map_or(objective, |b: f64| b.min(objective)));
        }
        Ok(GapEstimate {
            primal: best,
            dual,
            gap: best.map(|p| p - dual),
            steps,
            descent_still_moving: at_late.map_or(0.0, |l: f64| l - dual),
        })
    })();
    for (v, t) in params.iter().zip(&saved) {
        v.set(t)?;
    }
    if let Some(s) = sampler {
        problem.restore_sampler(s)?;
    }
    result
}
