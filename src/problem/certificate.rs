//! How far a constraint's value on held-out rows can be trusted: a one-sided upper
//! confidence bound on the value the model would have on new rows from the same source,
//! and the verdict it supports.
//!
//! The rows are taken as independent draws from that source, and the model as fixed
//! (trained on other rows), which is what makes the bound a statement about new data;
//! on the training rows it is not one. The bound depends on the term:
//!
//! - an expectation `E[h · I_K]` (or `E[h | K]`): the mean plus Student's `t` quantile
//!   times the standard error, `x̄ + t_{n−1}(level) · s/√n`, each row one value (`h · I_K`
//!   over all rows for the joint estimator, `h` over the rows in `K` for the conditional
//!   one). Approximate: it rests on the mean being near normal, which holds as `n` grows
//!   for any `h` of finite variance, and errs low for few rows of a heavy-tailed `h`;
//! - a rate `P(h > τ | K)`: the Clopper–Pearson bound, exact for a count of successes;
//! - a pointwise constraint (`h ≤ ε` at every sample of `K`): rows can only bound the
//!   share of new samples above `ε` (Clopper–Pearson on the count above it), never that
//!   there are none, so its verdict is at best "met on these rows only";
//! - an equality `= ε`: the two-sided interval at the same level, "met with confidence"
//!   when both ends are within the constraint's tolerance of `ε`.
//!
//! A term whose function gives several values per row (a component term) has no bound:
//! its values share rows and are not independent draws.

use super::{MetRule, Sense, TermKind, TermScore, Verdict};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};

/// How a constraint's bound was computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoundMethod {
    /// `x̄ + t_{n−1}(level) · s/√n` (approximate; see the module docs).
    StudentT,
    /// Clopper–Pearson on a count of rows (exact).
    ClopperPearson,
}

/// What a held-out constraint value supports.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Confidence {
    /// The bound meets `ε`: met on new rows at the stated level.
    MetWithConfidence,
    /// The value meets `ε` but its bound does not (or there is no bound).
    MetOnTheseRowsOnly,
    /// The value itself misses `ε`.
    NotMet,
}

/// A constraint's held-out bound and verdict.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Certificate {
    /// The confidence level, in (0, 1).
    pub level: f64,
    /// How the bound was computed; `None` where there is none.
    pub method: Option<BoundMethod>,
    /// The upper bound: on the constraint's value, or for a pointwise constraint on the
    /// share of samples above `ε`. `None` where the rows give none (fewer than two in
    /// the region, a component term).
    pub upper: Option<f64>,
    /// For an equality, the interval's lower end.
    pub lower: Option<f64>,
    /// The verdict.
    pub confidence: Confidence,
    /// Why there is no bound, or what it is on, where that needs saying.
    pub note: Option<String>,
}

/// The certificate of constraint `i`'s score at `level` (`None` for the objective and a
/// term over an empty region).
pub(super) fn certify(t: &TermScore, i: usize, level: f64, rule: &MetRule) -> Option<Certificate> {
    let (epsilon, sense, verdict, value) = (t.epsilon?, t.sense?, t.verdict?, t.value?);
    if verdict == Verdict::EmptyRegion || t.kind == TermKind::Objective {
        return None;
    }
    let met_here = verdict == Verdict::Met;
    let verdict_from = |upper_met: bool| match (met_here, upper_met) {
        (false, _) => Confidence::NotMet,
        (true, true) => Confidence::MetWithConfidence,
        (true, false) => Confidence::MetOnTheseRowsOnly,
    };
    let none = |note: &str| Certificate {
        level,
        method: None,
        upper: None,
        lower: None,
        confidence: verdict_from(false),
        note: Some(note.into()),
    };
    if t.kind == TermKind::Pointwise {
        let n = t.in_region.round() as u64;
        let k = t.violated.unwrap_or(0) as u64;
        return Some(Certificate {
            level,
            method: Some(BoundMethod::ClopperPearson),
            upper: Some(clopper_pearson_upper(k, n, level)),
            lower: None,
            confidence: if met_here {
                Confidence::MetOnTheseRowsOnly
            } else {
                Confidence::NotMet
            },
            note: Some("a bound on the share of new samples above ε".into()),
        });
    }
    let Some(units) = t.units.filter(|u| u.count >= 2.0) else {
        return Some(none(if t.units.is_none() {
            "no bound for a term of several values per row"
        } else {
            "no bound from fewer than two rows"
        }));
    };
    if units.indicator {
        let (k, n) = (units.sum.round() as u64, units.count.round() as u64);
        let upper = clopper_pearson_upper(k, n, level);
        return Some(Certificate {
            level,
            method: Some(BoundMethod::ClopperPearson),
            upper: Some(upper),
            lower: None,
            confidence: verdict_from(rule.met(i, sense, upper, epsilon)),
            note: None,
        });
    }
    let n = units.count;
    let mean = units.sum / n;
    let var = ((units.squares - n * mean * mean) / (n - 1.0)).max(0.0);
    let se = (var / n).sqrt();
    let t_of = |p: f64| {
        StudentsT::new(0.0, 1.0, n - 1.0)
            .map(|d| d.inverse_cdf(p))
            .unwrap_or(f64::NAN)
    };
    let (lower, upper, upper_met) = match sense {
        Sense::AtMost => {
            let upper = value + t_of(level) * se;
            (None, upper, rule.met(i, sense, upper, epsilon))
        }
        Sense::Equal => {
            let half = t_of(0.5 + level / 2.0) * se;
            let (lo, hi) = (value - half, value + half);
            let both = rule.met(i, sense, lo, epsilon) && rule.met(i, sense, hi, epsilon);
            (Some(lo), hi, both)
        }
    };
    if !upper.is_finite() {
        return Some(none("the spread of the values gives no finite bound"));
    }
    Some(Certificate {
        level,
        method: Some(BoundMethod::StudentT),
        upper: Some(upper),
        lower,
        confidence: verdict_from(upper_met),
        note: None,
    })
}

/// How far above the value of `units` its one-sided `level` bound lies: `t · s/√n`, or
/// for a count of successes the Clopper–Pearson bound minus the share. `None` for fewer
/// than two rows.
pub fn half_width(units: &Units, level: f64) -> Option<f64> {
    if units.count < 2.0 || !(level > 0.0 && level < 1.0) {
        return None;
    }
    let n = units.count;
    let mean = units.sum / n;
    if units.indicator {
        let upper = clopper_pearson_upper(units.sum.round() as u64, n.round() as u64, level);
        return Some((upper - mean).max(0.0));
    }
    let var = ((units.squares - n * mean * mean) / (n - 1.0)).max(0.0);
    let t = StudentsT::new(0.0, 1.0, n - 1.0).ok()?.inverse_cdf(level);
    Some(t * (var / n).sqrt()).filter(|h| h.is_finite())
}

/// The one-sided upper `level` bound on a success probability from `k` successes in `n`
/// trials (Clopper–Pearson): 1 when every trial succeeded or there were none.
pub(crate) fn clopper_pearson_upper(k: u64, n: u64, level: f64) -> f64 {
    if n == 0 || k >= n {
        return 1.0;
    }
    statrs::function::beta::inv_beta_reg((k + 1) as f64, (n - k) as f64, level)
}

/// The values a bound is computed from: one per independent row.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Units {
    /// Rows (the joint estimator: all of them; the conditional one: those in the region).
    pub count: f64,
    /// `Σ x` over them.
    pub sum: f64,
    /// `Σ x²` over them.
    pub squares: f64,
    /// Whether every value is 0 or 1 (a rate's indicator).
    pub indicator: bool,
}
