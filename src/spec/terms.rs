//! Building the problem's terms from their TOML form: regions, functions, constraints.

use super::registry::Registry;
use super::schema::{self, FunctionSpec, RegionSpec};
use super::{Check, bad, lib};
use crate::function::{
    AbsError, ErrorNorm, Huber, NormalizedAbsError, NormalizedError, SharedFn, SquaredError,
};
use crate::problem::{ConstrainedProblem, Constraint, Term};
use crate::region::{self, And, Not, Or, SharedRegion};
use std::sync::Arc;

pub(super) fn positive(field: &str, v: f64) -> Check<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(field, format!("expected a finite number > 0, got {v}")))
    }
}

pub(super) fn region(spec: &RegionSpec, at: &str, reg: &Registry) -> Check<SharedRegion> {
    Ok(match spec {
        RegionSpec::Everywhere => Arc::new(region::everywhere()),
        RegionSpec::NormAtLeast { block, delta } => {
            positive(&format!("{at}.delta"), *delta)?;
            Arc::new(
                region::norm_at_least(*block, *delta)
                    .map_err(|e| lib(&format!("{at}.delta"), e))?,
            )
        }
        RegionSpec::NormBelow { block, delta } => {
            positive(&format!("{at}.delta"), *delta)?;
            Arc::new(
                region::norm_below(*block, *delta).map_err(|e| lib(&format!("{at}.delta"), e))?,
            )
        }
        RegionSpec::AbsAtLeast { block, delta } | RegionSpec::AbsBelow { block, delta } => {
            positive(&format!("{at}.delta"), *delta)?;
            let r = if matches!(spec, RegionSpec::AbsBelow { .. }) {
                region::abs_below(*block, *delta)
            } else {
                region::abs_at_least(*block, *delta)
            };
            Arc::new(r.map_err(|e| lib(&format!("{at}.delta"), e))?)
        }
        RegionSpec::Components { block, columns } => Arc::new(
            region::components(*block, columns.clone())
                .map_err(|e| lib(&format!("{at}.columns"), e))?,
        ),
        RegionSpec::Box {
            block,
            lower,
            upper,
        } => Arc::new(
            region::in_box(*block, lower.clone(), upper.clone())
                .map_err(|e| lib(&format!("{at}.upper"), e))?,
        ),
        RegionSpec::HalfSpace {
            block,
            normal,
            offset,
        } => Arc::new(
            region::half_space(*block, normal.clone(), *offset)
                .map_err(|e| lib(&format!("{at}.normal"), e))?,
        ),
        RegionSpec::And { regions } | RegionSpec::Or { regions } => {
            if regions.is_empty() {
                return Err(bad(format!("{at}.regions"), "expected at least one region"));
            }
            let parts = regions
                .iter()
                .enumerate()
                .map(|(i, r)| region(r, &format!("{at}.regions[{i}]"), reg))
                .collect::<Check<Vec<_>>>()?;
            if matches!(spec, RegionSpec::And { .. }) {
                Arc::new(And(parts))
            } else {
                Arc::new(Or(parts))
            }
        }
        RegionSpec::Not { region: inner } => {
            Arc::new(Not(region(inner, &format!("{at}.region"), reg)?))
        }
        RegionSpec::Custom { name } => {
            reg.region(name).map_err(|m| bad(format!("{at}.name"), m))?
        }
    })
}

pub(super) fn function(spec: &FunctionSpec, at: &str, reg: &Registry) -> Check<SharedFn> {
    Ok(match spec {
        FunctionSpec::ErrorNorm => Arc::new(ErrorNorm),
        FunctionSpec::SquaredError => Arc::new(SquaredError),
        FunctionSpec::NormalizedError { floor } => Arc::new(
            NormalizedError::with_floor(*floor).map_err(|e| lib(&format!("{at}.floor"), e))?,
        ),
        FunctionSpec::AbsError => Arc::new(AbsError),
        FunctionSpec::NormalizedAbsError { floor } => Arc::new(
            NormalizedAbsError::with_floor(*floor).map_err(|e| lib(&format!("{at}.floor"), e))?,
        ),
        FunctionSpec::Huber { delta } => {
            Arc::new(Huber::new(*delta).map_err(|e| lib(&format!("{at}.delta"), e))?)
        }
        FunctionSpec::Custom { name } => reg
            .function(name)
            .map_err(|m| bad(format!("{at}.name"), m))?,
    })
}

/// A pointwise constraint is `h ≤ ε` at every sample with one multiplier each: a sense,
/// a dual rule or a rate of its own would be ignored, so they are refused.
fn pointwise_fits(c: &schema::ConstraintSpec, at: &str) -> Check<()> {
    if c.sense != crate::problem::Sense::AtMost {
        return Err(bad(
            format!("{at}.sense"),
            "a pointwise constraint is `h ≤ ε` at every sample: `at_most` only",
        ));
    }
    if c.dual.is_some() {
        return Err(bad(
            format!("{at}.dual"),
            "a pointwise constraint's per-sample multipliers take `solver.pointwise_lr`, not a dual rule",
        ));
    }
    if c.rate.is_some() {
        return Err(bad(
            format!("{at}.rate"),
            "a rate is an expectation: give it under `problem.constraints`",
        ));
    }
    if c.feasibility.is_some() {
        return Err(bad(
            format!("{at}.feasibility"),
            "a pointwise constraint is judged at every sample by `solver.feasibility`",
        ));
    }
    Ok(())
}

/// Checks and builds a list of constraints (expected or pointwise); fields under `list[i]`.
pub(super) fn constraints_of(
    specs: &[schema::ConstraintSpec],
    list: &str,
    reg: &Registry,
) -> Check<Vec<Constraint>> {
    let mut out = Vec::with_capacity(specs.len());
    for (i, c) in specs.iter().enumerate() {
        let at = format!("{list}[{i}]");
        if c.name.trim().is_empty() {
            return Err(bad(format!("{at}.name"), "expected a non-empty name"));
        }
        if let Some(j) = specs[..i]
            .iter()
            .position(|d| crate::problem::same_name(&d.name, &c.name))
        {
            return Err(bad(
                format!("{at}.name"),
                format!("`{}` names two constraints (also {list}[{j}])", c.name),
            ));
        }
        crate::problem::printable_name(&c.name).map_err(|m| bad(format!("{at}.name"), m))?;
        let equal = c.sense == crate::problem::Sense::Equal;
        if list.ends_with("pointwise") {
            pointwise_fits(c, &at)?;
        }
        if !(c.epsilon.is_finite() && (c.epsilon >= 0.0 || equal)) {
            return Err(bad(
                format!("{at}.epsilon"),
                format!("expected a finite ε ≥ 0, got {}", c.epsilon),
            ));
        }
        let function = function(&c.function, &format!("{at}.function"), reg)?;
        let region = region(&c.region, &format!("{at}.region"), reg)?;
        let built = match &c.rate {
            None => Constraint::plain(
                c.name.clone(),
                Term { function, region },
                c.epsilon,
                c.sense,
            ),
            Some(rate) => {
                if c.sense != crate::problem::Sense::AtMost {
                    return Err(bad(format!("{at}.sense"), "a rate constraint is `≤` only"));
                }
                if !(rate.threshold.is_finite()) {
                    return Err(bad(
                        format!("{at}.rate.threshold"),
                        "expected a finite number",
                    ));
                }
                positive(&format!("{at}.rate.width"), rate.width)?;
                if c.epsilon > 1.0 {
                    return Err(bad(format!("{at}.epsilon"), "a rate is a share in [0, 1]"));
                }
                let p = ConstrainedProblem::builder()
                    .objective(crate::function::ErrorNorm, region::everywhere())
                    .rate(
                        &c.name,
                        function,
                        region,
                        rate.threshold,
                        rate.width,
                        c.epsilon,
                    )
                    .build()
                    .map_err(|e| lib(&format!("{at}.rate"), e))?;
                p.constraints()
                    .first()
                    .cloned()
                    .ok_or_else(|| bad(format!("{at}.rate"), "the rate was not built"))?
            }
        };
        if let Some(f) = c.feasibility {
            f.check()
                .map_err(|e| lib(&format!("{at}.feasibility"), e))?;
        }
        out.push(Constraint {
            feasibility: c.feasibility,
            ..built
        });
    }
    Ok(out)
}
