//! The statistics behind the tables: intervals over seeds and tasks, paired tests.

use suffice::rng::Rng;

/// Two-sided 97.5 % quantiles of Student's t for 1–30 degrees of freedom.
const T975: [f64; 30] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
    2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
    2.052, 2.048, 2.045, 2.042,
];

/// Mean of a sample; `None` when it is empty.
pub fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Sample standard deviation; 0 for fewer than two values.
pub fn sd(v: &[f64]) -> f64 {
    match mean(v) {
        Some(m) if v.len() > 1 => {
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
        }
        _ => 0.0,
    }
}

/// Mean and the half-width of its 95 % t-interval; `None` for fewer than two values.
pub fn t_interval(v: &[f64]) -> Option<(f64, f64)> {
    let m = mean(v)?;
    let df = v.len().checked_sub(1).filter(|&d| d > 0)?;
    let t = T975.get(df - 1).copied().unwrap_or(1.96);
    Some((m, t * sd(v) / (v.len() as f64).sqrt()))
}

/// Wilson score 95 % interval of a proportion `k / n`, in [0, 1].
pub fn wilson(k: usize, n: usize) -> (f64, f64) {
    let (m, z) = (n.max(1) as f64, 1.96f64);
    let p = k as f64 / m;
    let centre = (p + z * z / (2.0 * m)) / (1.0 + z * z / m);
    let half = z * (p * (1.0 - p) / m + z * z / (4.0 * m * m)).sqrt() / (1.0 + z * z / m);
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// McNemar's exact test: two-sided p-value of `b` discordant pairs one way and `c` the
/// other under a fair coin.
pub fn mcnemar(b: usize, c: usize) -> f64 {
    let n = b + c;
    if n == 0 {
        return 1.0;
    }
    // P(X ≤ min(b, c)) for X ~ Bin(n, ½), doubled; the pmf by its ratio recurrence.
    let k = b.min(c);
    let mut pmf = 0.5f64.powi(n as i32);
    let mut tail = pmf;
    for i in 0..k {
        pmf *= (n - i) as f64 / (i + 1) as f64;
        tail += pmf;
    }
    (2.0 * tail).min(1.0)
}

/// A paired comparison over tasks: the mean of per-task differences, its 95 % percentile
/// bootstrap interval (tasks resampled) and the two-sided p-value of a sign-flip
/// permutation test. `None` without differences.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Paired {
    /// Mean difference.
    pub mean: f64,
    /// 95 % interval.
    pub ci: (f64, f64),
    /// Two-sided p-value.
    pub p: f64,
    /// Tasks compared.
    pub n: usize,
}

/// Resamples used by [`paired`].
const RESAMPLES: usize = 10_000;

/// The paired comparison of per-task differences `d`, seeded.
pub fn paired(d: &[f64], seed: u64) -> Option<Paired> {
    let m = mean(d)?;
    let n = d.len();
    let mut rng = Rng::seed_from(seed);
    let mut means = Vec::with_capacity(RESAMPLES);
    let mut extreme = 0usize;
    for _ in 0..RESAMPLES {
        let boot: f64 = (0..n).map(|_| d[rng.below(n)]).sum();
        means.push(boot / n as f64);
    }
    // The sign-flip test: each task's difference keeps its size, its sign is a coin.
    for _ in 0..RESAMPLES {
        let s: f64 = d
            .iter()
            .map(|x| if rng.below(2) == 0 { *x } else { -*x })
            .sum();
        extreme += ((s / n as f64).abs() >= m.abs() - 1e-15) as usize;
    }
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((RESAMPLES as f64 * q) as usize).min(RESAMPLES - 1)];
    Some(Paired {
        mean: m,
        ci: (at(0.025), at(0.975)),
        p: (extreme + 1) as f64 / (RESAMPLES + 1) as f64,
        n,
    })
}

/// A paired comparison with the training seed as the unit: `d[s][t]` is the difference
/// on task `t` between two models trained with seed `s` (tasks within a seed are not
/// independent, so they are never counted as replicates).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OverSeeds {
    /// Mean over seeds of each seed's mean over tasks.
    pub mean: f64,
    /// 95 % t-interval over the seed means (`n − 1` degrees of freedom).
    pub t_ci: (f64, f64),
    /// 95 % percentile interval of a two-level bootstrap: seeds resampled, then tasks
    /// within each drawn seed, independently (a nested design; where the seeds share
    /// their tasks it understates the tasks' part of the variance by about 1/n).
    pub boot_ci: (f64, f64),
    /// Two-sided p of the exact sign-flip test over the seed means (all `2^n` signs).
    pub p: f64,
    /// Seeds compared.
    pub seeds: usize,
}

/// [`OverSeeds`] of `d` (seeds × tasks), seeded; seeds without tasks are left out;
/// `None` for fewer than two seeds left, or more than 20 (the exact test enumerates every
/// sign).
pub fn over_seeds(d: &[Vec<f64>], seed: u64) -> Option<OverSeeds> {
    // A seed with no tasks (no task where both models kept the ball, say) has no mean:
    // it is left out, and `seeds` says how many remain.
    let d: Vec<&Vec<f64>> = d.iter().filter(|v| !v.is_empty()).collect();
    let n = d.len();
    if !(2..=20).contains(&n) {
        return None;
    }
    let per_seed: Vec<f64> = d.iter().map(|v| mean(v).unwrap_or(0.0)).collect();
    let (m, h) = t_interval(&per_seed)?;
    // Ties within rounding count as extreme: a tolerance on the scale of the values.
    let tol = 1e-12 * per_seed.iter().map(|x| x.abs()).sum::<f64>() / n as f64;
    let mut extreme = 0usize;
    for signs in 0u32..(1 << n) {
        let s: f64 = per_seed
            .iter()
            .enumerate()
            .map(|(i, x)| if signs >> i & 1 == 1 { -x } else { *x })
            .sum();
        extreme += ((s / n as f64).abs() >= m.abs() - tol) as usize;
    }
    let mut rng = Rng::seed_from(seed);
    let mut means = Vec::with_capacity(RESAMPLES);
    for _ in 0..RESAMPLES {
        let total: f64 = (0..n)
            .map(|_| {
                let tasks = &d[rng.below(n)];
                let k = tasks.len();
                (0..k).map(|_| tasks[rng.below(k)]).sum::<f64>() / k as f64
            })
            .sum();
        means.push(total / n as f64);
    }
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((RESAMPLES as f64 * q) as usize).min(RESAMPLES - 1)];
    Some(OverSeeds {
        mean: m,
        t_ci: (m - h, m + h),
        boot_ci: (at(0.025), at(0.975)),
        p: extreme as f64 / (1u64 << n) as f64,
        seeds: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mcnemar_matches_the_binomial_tail() {
        // 2·P(X ≤ 1), X ~ Bin(10, ½) = 2·11/1024.
        assert!((mcnemar(1, 9) - 22.0 / 1024.0).abs() < 1e-12);
        assert_eq!(mcnemar(5, 5), 1.0);
        assert_eq!(mcnemar(0, 0), 1.0);
    }

    #[test]
    fn t_interval_and_wilson_by_hand() {
        let (m, h) = t_interval(&[1.0, 2.0, 3.0]).expect("three values");
        assert!((m - 2.0).abs() < 1e-12 && (h - 4.303 / 3f64.sqrt()).abs() < 1e-12);
        assert!(t_interval(&[1.0]).is_none());
        let (lo, hi) = wilson(0, 100);
        assert!(lo == 0.0 && (hi - 0.037).abs() < 1e-3);
    }

    #[test]
    fn over_seeds_counts_seeds_not_tasks() {
        // Five seeds, each a constant shift of its own across 200 tasks: a task-level
        // test sees 1 000 "replicates"; with the seed as the unit the five means decide.
        let shifts = [0.3, -0.1, 0.4, 0.2, -0.2];
        let d: Vec<Vec<f64>> = shifts.iter().map(|&s| vec![s; 200]).collect();
        let o = over_seeds(&d, 1).expect("five seeds");
        assert!((o.mean - 0.12).abs() < 1e-12);
        assert!(o.t_ci.0 < 0.0 && o.t_ci.1 > 0.0, "{o:?}");
        assert!(o.boot_ci.0 < 0.0 && o.boot_ci.1 > 0.0, "{o:?}");
        assert!(o.p > 0.05, "{o:?}");
        let flat: Vec<f64> = d.concat();
        assert!(paired(&flat, 1).expect("tasks").p < 0.001);
        // Every seed positive: the exact sign-flip p is 2/2⁵.
        let up: Vec<Vec<f64>> = (1..=5).map(|k| vec![k as f64; 3]).collect();
        let o = over_seeds(&up, 1).expect("five seeds");
        assert!((o.p - 2.0 / 32.0).abs() < 1e-12 && o.t_ci.0 > 0.0, "{o:?}");
        assert!(over_seeds(&up[..1], 1).is_none());
    }

    #[test]
    fn paired_separates_a_shift_from_noise() {
        let mut rng = Rng::seed_from(3);
        let noise: Vec<f64> = (0..400).map(|_| rng.normal()).collect();
        let shifted: Vec<f64> = noise.iter().map(|x| x + 0.5).collect();
        let a = paired(&shifted, 1).expect("values");
        assert!(a.ci.0 > 0.3 && a.ci.1 < 0.7 && a.p < 0.001, "{a:?}");
        let b = paired(&noise, 1).expect("values");
        assert!(b.ci.0 < 0.0 && b.ci.1 > 0.0 && b.p > 0.05, "{b:?}");
    }
}
