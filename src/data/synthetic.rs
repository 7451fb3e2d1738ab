//! Generated data sets, for examples and tests.

use super::Dataset;
use crate::error::Result;
use crate::rng::Rng;
use std::f64::consts::PI;

/// The `multiscale` label: a smooth 3-vector whose norm is `10^(1.5 s0 + 0.5 a − 0.5)`,
/// from about 0.003 to 30 over `s ∈ [−1, 1]²`, `a ∈ [−1, 1]`.
pub fn multiscale_label(s: [f64; 2], a: f64) -> [f32; 3] {
    let magnitude = 10f64.powf(1.5 * s[0] + 0.5 * a - 0.5);
    let d = [
        (PI * s[1]).cos() + 0.5 * a,
        (PI * s[1]).sin() - 0.3 * s[0],
        0.8 * a * s[0] + 0.2,
    ];
    let n = d.iter().map(|v| v * v).sum::<f64>().sqrt();
    [
        (magnitude * d[0] / n) as f32,
        (magnitude * d[1] / n) as f32,
        (magnitude * d[2] / n) as f32,
    ]
}

/// `n` samples of [`multiscale_label`] at uniform states and actions: labels over four
/// orders of magnitude, about a third of them below 0.1 in norm.
pub fn multiscale(n: usize, seed: u64) -> Result<Dataset> {
    let mut rng = Rng::seed_from(seed);
    let (mut s, mut a, mut f) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for _ in 0..n {
        let st = [rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)];
        let ac = rng.uniform(-1.0, 1.0);
        s.push([st[0] as f32, st[1] as f32]);
        a.push([ac as f32]);
        f.push(multiscale_label(st, ac));
    }
    Dataset::from_rows(&s, &a, &f)
}
