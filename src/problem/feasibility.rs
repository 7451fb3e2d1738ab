//! When a constraint counts as met, and how reports print numbers.

use crate::error::{Error, Result};
use crate::problem::Sense;
use serde::{Deserialize, Serialize};

/// When a constraint counts as met: `violation ≤ atol + rtol · |ε|`.
///
/// A binding constraint at a solution sits at `ε` up to rounding and the last steps'
/// noise, so "met" without a tolerance flips on the last bit. The defaults (`atol = 1e-6`,
/// `rtol = 1e-3`) accept 0.1 % of `ε`, plus `1e-6` for `ε` near 0. The same tolerance
/// judges the report, the infeasibility diagnosis and convergence.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Feasibility {
    /// Absolute part.
    #[serde(default = "default_atol")]
    pub atol: f64,
    /// Relative part (a fraction of `|ε|`).
    #[serde(default = "default_rtol")]
    pub rtol: f64,
}

fn default_atol() -> f64 {
    1e-6
}

fn default_rtol() -> f64 {
    1e-3
}

impl Default for Feasibility {
    fn default() -> Self {
        Feasibility {
            atol: default_atol(),
            rtol: default_rtol(),
        }
    }
}

impl Feasibility {
    /// Exact: met means `value ≤ ε` (or `= ε`) to the last bit.
    pub const EXACT: Feasibility = Feasibility {
        atol: 0.0,
        rtol: 0.0,
    };

    /// Checks that both parts are finite and ≥ 0.
    pub fn check(&self) -> Result<()> {
        for (name, v) in [
            ("feasibility.atol", self.atol),
            ("feasibility.rtol", self.rtol),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::invalid(
                    name,
                    format!("must be finite and ≥ 0, got {v}"),
                ));
            }
        }
        Ok(())
    }

    /// The violation allowed at tolerance `epsilon`.
    pub fn allowance(&self, epsilon: f64) -> f64 {
        self.atol + self.rtol * epsilon.abs()
    }

    /// Whether `value` meets `sense ε` within the tolerance.
    pub fn met(&self, sense: Sense, value: f64, epsilon: f64) -> bool {
        sense.violation(value, epsilon) <= self.allowance(epsilon)
    }
}

/// The tolerance of "met" per constraint: its own where it has one, else the run's.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MetRule {
    run: Feasibility,
    own: Vec<Option<Feasibility>>,
}

impl MetRule {
    /// The run's tolerance, and each constraint's own (missing entries: none).
    pub fn new(run: Feasibility, own: Vec<Option<Feasibility>>) -> Self {
        MetRule { run, own }
    }

    /// The tolerance that judges constraint `i`.
    pub fn of(&self, i: usize) -> Feasibility {
        self.own.get(i).copied().flatten().unwrap_or(self.run)
    }

    /// The run's tolerance.
    pub fn run(&self) -> Feasibility {
        self.run
    }

    /// Checks every tolerance.
    pub fn check(&self) -> Result<()> {
        self.run.check()?;
        self.own.iter().flatten().try_for_each(Feasibility::check)
    }

    /// Whether constraint `i`'s `value` meets `sense ε`.
    pub fn met(&self, i: usize, sense: Sense, value: f64, epsilon: f64) -> bool {
        self.of(i).met(sense, value, epsilon)
    }

    /// Whether every constraint's value meets its bound.
    pub fn all_met(&self, values: &[f64], eps: &[f64], senses: &[Sense]) -> bool {
        values
            .iter()
            .zip(eps.iter().zip(senses))
            .enumerate()
            .all(|(i, (v, (e, s)))| self.met(i, *s, *v, *e))
    }
}

/// A number as reports print it: six significant digits, so that a value and its
/// tolerance are shown alike.
pub fn sig(v: f64) -> String {
    if v == 0.0 || (1e-3..1e6).contains(&v.abs()) {
        let digits = if v == 0.0 {
            5
        } else {
            (5 - v.abs().log10().floor() as i32).max(0) as usize
        };
        format!("{v:.digits$}")
    } else {
        format!("{v:.5e}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numbers_print_with_six_significant_digits() {
        assert_eq!(sig(-0.7252981934759707), "-0.725298");
        assert_eq!(sig(12.3456789), "12.3457");
        assert_eq!(sig(1.5e-7), "1.50000e-7");
        assert_eq!(sig(0.0), "0.00000");
    }

    #[test]
    fn tolerance_is_absolute_plus_relative() {
        let f = Feasibility::default();
        assert!(f.met(Sense::AtMost, 1.0005, 1.0));
        assert!(!f.met(Sense::AtMost, 1.002, 1.0));
        assert!(f.met(Sense::Equal, 0.9995, 1.0));
        assert!(!f.met(Sense::Equal, 0.998, 1.0));
        assert!(Feasibility::EXACT.met(Sense::AtMost, 1.0, 1.0));
        assert!(!Feasibility::EXACT.met(Sense::AtMost, 1.0 + 1e-12, 1.0));
    }
}
