//! What a constraint asks: `≤ ε` or `= ε`.

use serde::{Deserialize, Serialize};

/// The sense of a constraint `E[h · I_K] ∘ ε`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sense {
    /// `≤ ε`: the multiplier is projected onto `λ ≥ 0`.
    #[default]
    AtMost,
    /// `= ε`: the multiplier is free in sign.
    Equal,
}

impl Sense {
    /// The multiplier after the projection this sense needs.
    pub fn project(self, lambda: f64) -> f64 {
        match self {
            Sense::AtMost => lambda.max(0.0),
            Sense::Equal => lambda,
        }
    }

    /// Whether `lambda` is a valid multiplier for this sense.
    pub fn admits(self, lambda: f64) -> bool {
        lambda.is_finite() && (self == Sense::Equal || lambda >= 0.0)
    }

    /// By how much `value` misses `ε` (0 when it does not).
    pub fn violation(self, value: f64, epsilon: f64) -> f64 {
        match self {
            Sense::AtMost => (value - epsilon).max(0.0),
            Sense::Equal => (value - epsilon).abs(),
        }
    }

    /// `≤` or `=`.
    pub fn symbol(self) -> &'static str {
        match self {
            Sense::AtMost => "≤",
            Sense::Equal => "=",
        }
    }

    /// The symbol of the sense's negation: `>` or `≠`.
    pub fn negated(self) -> &'static str {
        match self {
            Sense::AtMost => ">",
            Sense::Equal => "≠",
        }
    }
}
