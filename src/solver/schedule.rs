//! The primal learning rate over the run, and the controls of a primal step beyond the
//! optimiser itself: gradient-norm clipping and parameter groups with their own rates.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// The learning rate at optimiser step `t` is `lr · factor(t)`. Each form may start with a
/// linear warm-up over `warmup` steps (from `lr / warmup` to `lr`), after which its decay
/// runs from step `warmup` on. The factor depends on the step count only, which a
/// checkpoint holds, so a resumed run continues the schedule exactly.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Schedule {
    /// The rate as given (after the warm-up).
    Constant {
        /// Warm-up steps.
        #[serde(default)]
        warmup: u64,
    },
    /// Multiplied by `factor` every `every` steps.
    Step {
        /// Steps between drops.
        every: u64,
        /// The multiplier at each drop, in (0, 1].
        factor: f64,
        /// Warm-up steps.
        #[serde(default)]
        warmup: u64,
    },
    /// Half a cosine from 1 down to `floor` over `steps` steps, then `floor`.
    Cosine {
        /// Steps of the decay.
        steps: u64,
        /// The final factor, in [0, 1].
        #[serde(default)]
        floor: f64,
        /// Warm-up steps.
        #[serde(default)]
        warmup: u64,
    },
}

impl Default for Schedule {
    fn default() -> Self {
        Schedule::Constant { warmup: 0 }
    }
}

impl Schedule {
    /// The multiplier of the rate at optimiser step `t` (1 for the first step).
    pub fn factor(&self, t: u64) -> f64 {
        let (warmup, s) = match *self {
            Schedule::Constant { warmup }
            | Schedule::Step { warmup, .. }
            | Schedule::Cosine { warmup, .. } => (warmup, t.max(1)),
        };
        if s <= warmup {
            return s as f64 / warmup as f64;
        }
        let k = s - warmup - 1;
        match *self {
            Schedule::Constant { .. } => 1.0,
            Schedule::Step { every, factor, .. } => {
                factor.powi((k / every.max(1)).min(i32::MAX as u64) as i32)
            }
            Schedule::Cosine { steps, floor, .. } => {
                let p = (k as f64 / steps.max(1) as f64).min(1.0);
                floor + (1.0 - floor) * 0.5 * (1.0 + (std::f64::consts::PI * p).cos())
            }
        }
    }

    /// Checks the parameters; errors name `schedule.<field>`.
    pub fn check(&self) -> Result<()> {
        match *self {
            Schedule::Constant { .. } => Ok(()),
            Schedule::Step { every, factor, .. } => {
                if every == 0 {
                    return Err(Error::invalid("schedule.every", "must be at least 1"));
                }
                if !(factor > 0.0 && factor <= 1.0) {
                    return Err(Error::invalid(
                        "schedule.factor",
                        format!("must be in (0, 1], got {factor}"),
                    ));
                }
                Ok(())
            }
            Schedule::Cosine { steps, floor, .. } => {
                if steps == 0 {
                    return Err(Error::invalid("schedule.steps", "must be at least 1"));
                }
                if !(0.0..=1.0).contains(&floor) {
                    return Err(Error::invalid(
                        "schedule.floor",
                        format!("must be in [0, 1], got {floor}"),
                    ));
                }
                Ok(())
            }
        }
    }
}

/// Parameters whose names start with `prefix`, with a rate (and a weight decay) of their
/// own: `lr_scale` multiplies the solver's rate; `weight_decay`, where given, replaces the
/// optimiser's. A parameter in several groups takes the first.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamGroup {
    /// Names that start with this (`net.skip`, say).
    pub prefix: String,
    /// The multiplier of the rate, > 0.
    #[serde(default = "one")]
    pub lr_scale: f64,
    /// The weight decay of these parameters, ≥ 0.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weight_decay: Option<f64>,
}

fn one() -> f64 {
    1.0
}

/// Checks each group's own values; errors name `groups[i].<field>`.
pub(crate) fn check_groups(groups: &[ParamGroup]) -> Result<()> {
    for (i, g) in groups.iter().enumerate() {
        if !(g.lr_scale.is_finite() && g.lr_scale > 0.0) {
            return Err(Error::invalid(
                format!("groups[{i}].lr_scale"),
                format!("must be finite and > 0, got {}", g.lr_scale),
            ));
        }
        if let Some(w) = g.weight_decay.filter(|w| !(w.is_finite() && *w >= 0.0)) {
            return Err(Error::invalid(
                format!("groups[{i}].weight_decay"),
                format!("must be finite and ≥ 0, got {w}"),
            ));
        }
        // The first group a name matches applies: a later, narrower prefix never would.
        if let Some(j) = groups[..i]
            .iter()
            .position(|e| g.prefix.starts_with(&e.prefix))
        {
            return Err(Error::invalid(
                format!("groups[{i}].prefix"),
                format!(
                    "every parameter under `{}` is in groups[{j}] (`{}`) already: a parameter \
                     takes the first group whose prefix its name starts with, so put the \
                     narrower group first",
                    g.prefix, groups[j].prefix
                ),
            ));
        }
    }
    Ok(())
}

/// Per parameter: the multiplier of the rate and the weight decay, from the groups and
/// the parameters' names. Every group must hold a parameter (a misspelt prefix is an
/// error naming it and what there is).
pub(crate) fn resolve_groups(
    groups: &[ParamGroup],
    names: &[String],
    count: usize,
    decay: f64,
) -> Result<Vec<(f64, f64)>> {
    if groups.is_empty() {
        return Ok(vec![(1.0, decay); count]);
    }
    if names.len() != count {
        return Err(Error::invalid(
            "groups",
            "parameter groups need the parameters' names (ModelLearning::builder(..).names(..), \
             or ModelLearning::from_varmap)",
        ));
    }
    check_groups(groups)?;
    let first = |n: &String| groups.iter().position(|g| n.starts_with(&g.prefix));
    for (i, g) in groups.iter().enumerate() {
        let taken = names
            .iter()
            .filter(|n| n.starts_with(&g.prefix))
            .map(first)
            .collect::<Vec<_>>();
        if let Some(&Some(j)) = taken
            .first()
            .filter(|_| taken.iter().all(|&k| k != Some(i)))
        {
            return Err(Error::invalid(
                format!("groups[{i}].prefix"),
                format!(
                    "every parameter under `{}` is in groups[{j}] already (the first group \
                     whose prefix a name starts with applies)",
                    g.prefix
                ),
            ));
        }
        if !names.iter().any(|n| n.starts_with(&g.prefix)) {
            let mut known = names.to_vec();
            known.sort();
            return Err(Error::invalid(
                format!("groups[{i}].prefix"),
                format!(
                    "no parameter's name starts with `{}` (the parameters: {})",
                    g.prefix,
                    known.join(", ")
                ),
            ));
        }
    }
    Ok(names
        .iter()
        .map(|n| match groups.iter().find(|g| n.starts_with(&g.prefix)) {
            Some(g) => (g.lr_scale, g.weight_decay.unwrap_or(decay)),
            None => (1.0, decay),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedules_have_their_shapes() {
        let c = Schedule::Constant { warmup: 4 };
        assert_eq!(
            (1..=6).map(|t| c.factor(t)).collect::<Vec<_>>(),
            [0.25, 0.5, 0.75, 1.0, 1.0, 1.0]
        );
        let s = Schedule::Step {
            every: 2,
            factor: 0.5,
            warmup: 0,
        };
        assert_eq!(
            (1..=5).map(|t| s.factor(t)).collect::<Vec<_>>(),
            [1.0, 1.0, 0.5, 0.5, 0.25]
        );
        let k = Schedule::Cosine {
            steps: 10,
            floor: 0.1,
            warmup: 0,
        };
        assert_eq!(k.factor(1), 1.0);
        assert!((k.factor(6) - 0.55).abs() < 1e-12);
        assert!((k.factor(11) - 0.1).abs() < 1e-12);
        assert!((k.factor(1000) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn groups_resolve_by_prefix_and_a_misspelt_one_is_named() {
        let names: Vec<String> = ["net.a.weight", "net.b.weight"].map(String::from).into();
        let g = |p: &str| ParamGroup {
            prefix: p.into(),
            lr_scale: 0.1,
            weight_decay: Some(0.5),
        };
        let r = resolve_groups(&[g("net.b")], &names, 2, 0.0).unwrap();
        assert_eq!(r, [(1.0, 0.0), (0.1, 0.5)]);
        let e = resolve_groups(&[g("net.c")], &names, 2, 0.0).unwrap_err();
        assert!(
            e.to_string().contains("groups[0].prefix") && e.to_string().contains("net.a.weight")
        );
        assert!(resolve_groups(&[g("net")], &[], 2, 0.0).is_err());
        // A narrower group after a wider one would change nothing: refused, both named.
        let e = resolve_groups(&[g("net"), g("net.a")], &names, 2, 0.0).unwrap_err();
        assert!(
            e.to_string().contains("groups[1].prefix") && e.to_string().contains("groups[0]"),
            "{e}"
        );
        // First the narrower one: it applies to its parameters, the wider to the rest.
        let wide = ParamGroup {
            lr_scale: 0.5,
            ..g("net")
        };
        let r = resolve_groups(&[g("net.a"), wide.clone()], &names, 2, 0.0).unwrap();
        assert_eq!(r, [(0.1, 0.5), (0.5, 0.5)]);
        // A group every one of whose parameters an earlier group took is refused too.
        let e = resolve_groups(&[g("net.b.w"), g("net.b")], &names[1..], 1, 0.0).unwrap_err();
        assert!(e.to_string().contains("groups[1].prefix"), "{e}");
    }
}
