//! The statistics the bench records' tests recompute: mean and sample deviation, exact
//! McNemar, a paired t-test, Holm's correction and a Clopper–Pearson bound.

use statrs::distribution::{Beta, ContinuousCDF, StudentsT};

/// Mean and sample standard deviation (n − 1).
pub fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt(),
    )
}

/// Two-sided exact McNemar: the binomial tail of the discordant pairs.
pub fn mcnemar(b: u64, c: u64) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    let choose = |n: u64, k: u64| (0..k).fold(1.0, |a, i| a * (n - i) as f64 / (i + 1) as f64);
    let tail: f64 = (0..=b.min(c)).map(|k| choose(n, k)).sum::<f64>() / 2f64.powi(n as i32);
    (2.0 * tail).min(1.0)
}

/// Paired differences' mean, deviation, t and two-sided p.
pub fn paired_t(d: &[f64]) -> (f64, f64, f64, f64) {
    let (m, s) = mean_sd(d);
    let n = d.len() as f64;
    let t = m / (s / n.sqrt());
    let p = 2.0 * (1.0 - StudentsT::new(0.0, 1.0, n - 1.0).unwrap().cdf(t.abs()));
    (m, s, t, p)
}

/// Holm's step-down adjustment, in the order of `p`.
pub fn holm(p: &[f64]) -> Vec<f64> {
    let k = p.len();
    let mut order: Vec<usize> = (0..k).collect();
    order.sort_by(|&i, &j| p[i].total_cmp(&p[j]));
    let mut out = vec![0.0; k];
    let mut running: f64 = 0.0;
    for (rank, &i) in order.iter().enumerate() {
        running = running.max(((k - rank) as f64 * p[i]).min(1.0));
        out[i] = running;
    }
    out
}

/// One-sided `level` Clopper–Pearson lower bound on a rate from `x` successes of `n`.
pub fn clopper_pearson_lower(x: u64, n: u64, level: f64) -> f64 {
    if x == 0 {
        return 0.0;
    }
    Beta::new(x as f64, (n - x + 1) as f64)
        .unwrap()
        .inverse_cdf(1.0 - level)
}
