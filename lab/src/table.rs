//! Cells of result tables: values over seeds summarised, "—" where there is nothing.

use crate::stats;

/// A value per seed, summarised.
#[derive(Clone, Copy, Debug, Default)]
pub struct Spread {
    /// Mean over seeds.
    pub mean: f64,
    /// Standard deviation over seeds.
    pub sd: f64,
    /// Smallest and largest seed.
    pub range: (f64, f64),
    /// Seeds.
    pub n: usize,
}

impl Spread {
    /// From per-seed values; `None` when there are none or one is not finite.
    pub fn of(v: &[f64]) -> Option<Self> {
        if v.iter().any(|x| !x.is_finite()) {
            return None;
        }
        Some(Spread {
            mean: stats::mean(v)?,
            sd: stats::sd(v),
            range: (
                v.iter().copied().fold(f64::INFINITY, f64::min),
                v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            ),
            n: v.len(),
        })
    }
}

impl std::fmt::Display for Spread {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let p = f.precision().unwrap_or(3);
        if self.n == 1 {
            // One value has no spread to show.
            return write!(f, "{:.p$}", self.mean);
        }
        write!(
            f,
            "{:.p$} ± {:.p$} ({:.p$}–{:.p$})",
            self.mean, self.sd, self.range.0, self.range.1
        )
    }
}

/// A spread at `precision` digits, or "—".
pub fn spread_cell(v: Option<Spread>, precision: usize) -> String {
    v.map_or("—".into(), |s| format!("{s:.precision$}"))
}

/// The mean at `digits` digits, or "—" without values.
pub fn mean_cell(v: &[f64], digits: usize) -> String {
    stats::mean(v).map_or("—".to_string(), |m| format!("{m:.digits$}"))
}

/// The mean ± the half-width of its 95 % t-interval, the mean alone for one value, or
/// "—" without values.
pub fn interval_cell(v: &[f64], digits: usize) -> String {
    match stats::t_interval(v) {
        Some((m, h)) => format!("{m:.digits$} ± {h:.digits$}"),
        None => mean_cell(v, digits),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells() {
        assert_eq!(mean_cell(&[], 2), "—");
        assert_eq!(interval_cell(&[1.0], 2), "1.00");
        assert_eq!(
            spread_cell(Spread::of(&[1.0, 3.0]), 1),
            "2.0 ± 1.4 (1.0–3.0)"
        );
        assert_eq!(spread_cell(Spread::of(&[f64::NAN]), 1), "—");
    }
}
