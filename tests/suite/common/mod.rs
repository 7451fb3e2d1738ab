//! Small problems with known solutions, shared by the solver tests.
#![allow(dead_code, clippy::unwrap_used)]

use candle_core::{DType, Device, Tensor, Var};
use nalgebra::{DMatrix, DVector};
use suffice::prelude::*;

pub mod cli;
pub mod stats;
pub mod threads;
pub mod tiny_parquet;

/// `min ‖x − c‖²  s.t.  A x ≤ b` (rows marked in `senses` as equalities: `= b`),
/// deterministic (every draw is the same), in f64 unless built `in_dtype`.
pub struct Qp {
    pub x: Var,
    pub c: Vec<f64>,
    pub a: Vec<Vec<f64>>,
    pub b: Vec<f64>,
    pub senses: Vec<suffice::problem::Sense>,
    /// All constraints in one tensor ([`Evaluation::stacked`]) instead of one each.
    pub stacked: bool,
    c_t: Tensor,
    a_t: Tensor,
}

impl Qp {
    pub fn new(c: Vec<f64>, a: Vec<Vec<f64>>, b: Vec<f64>, x0: &[f64]) -> Self {
        Self::in_dtype(c, a, b, x0, DType::F64)
    }

    pub fn in_dtype(c: Vec<f64>, a: Vec<Vec<f64>>, b: Vec<f64>, x0: &[f64], dtype: DType) -> Self {
        let n = c.len();
        let m = a.len();
        let dev = Device::Cpu;
        let t = |v: Vec<f64>, shape: (usize, usize)| {
            Tensor::from_vec(v, shape, &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap()
        };
        let x = Var::from_tensor(&t(x0.to_vec(), (1, n)).squeeze(0).unwrap()).unwrap();
        let c_t = t(c.clone(), (1, n)).squeeze(0).unwrap();
        let flat: Vec<f64> = a.iter().flatten().copied().collect();
        let a_t = t(flat, (m, n));
        Qp {
            x,
            c,
            a,
            senses: vec![Default::default(); b.len()],
            b,
            stacked: false,
            c_t,
            a_t,
        }
    }

    /// `min ‖x − (1, −2, 0.5)‖²` s.t. `x₀ ≤ 0.2`, `−x₁ ≤ 0.5`, `0.3 Σx ≤ 0.1`, from 0.
    pub fn three_rows() -> Self {
        Qp::new(
            vec![1.0, -2.0, 0.5],
            vec![
                vec![1.0, 0.0, 0.0],
                vec![0.0, -1.0, 0.0],
                vec![0.3, 0.3, 0.3],
            ],
            vec![0.2, 0.5, 0.1],
            &[0.0, 0.0, 0.0],
        )
    }

    /// The same problem with the rows `rows` as equalities.
    pub fn with_equalities(mut self, rows: &[usize]) -> Self {
        for &i in rows {
            self.senses[i] = suffice::problem::Sense::Equal;
        }
        self
    }

    pub fn x(&self) -> Vec<f64> {
        self.x
            .as_tensor()
            .to_dtype(DType::F64)
            .unwrap()
            .to_vec1::<f64>()
            .unwrap()
    }

    pub fn objective_at(&self, x: &[f64]) -> f64 {
        x.iter().zip(&self.c).map(|(x, c)| (x - c).powi(2)).sum()
    }
}

impl StochasticProblem for Qp {
    fn constraint_names(&self) -> Vec<String> {
        (0..self.a.len()).map(|i| format!("row{i}")).collect()
    }
    fn tolerances(&self) -> Vec<f64> {
        self.b.clone()
    }
    fn senses(&self) -> Vec<suffice::problem::Sense> {
        self.senses.clone()
    }
    fn params(&self) -> Vec<Var> {
        vec![self.x.clone()]
    }
    fn draw(&mut self) -> Result<()> {
        Ok(())
    }
    fn evaluate(&self) -> Result<Evaluation> {
        let x = self.x.as_tensor();
        let objective = x.sub(&self.c_t)?.sqr()?.sum_all()?;
        // Rows times x, summed: candle's `matmul` reads /proc/cpuinfo on every call, which
        // was most of the property tests' time.
        let ax = self.a_t.broadcast_mul(&x.unsqueeze(0)?)?.sum(1)?;
        if self.stacked {
            return Ok(Evaluation::stacked(objective, ax));
        }
        let constraints = (0..self.a.len())
            .map(|i| Ok(ax.get(i)?))
            .collect::<Result<Vec<_>>>()?;
        Ok(Evaluation::new(objective, constraints))
    }
}

/// The KKT point of `min ‖x − c‖² s.t. A x ≤ b`, by enumerating active sets.
/// Returns `(x*, λ*)`, or `None` if no active set is non-degenerate and optimal.
pub fn kkt_by_active_sets(c: &[f64], a: &[Vec<f64>], b: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
    kkt_mixed(c, a, b, &vec![false; b.len()])
}

/// The same with the rows where `equal[i]` as equalities (always active, λ of any sign).
pub fn kkt_mixed(
    c: &[f64],
    a: &[Vec<f64>],
    b: &[f64],
    equal: &[bool],
) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = c.len();
    let m = a.len();
    let cv = DVector::from_column_slice(c);
    for mask in 0u32..(1 << m) {
        if (0..m).any(|i| equal[i] && mask & (1 << i) == 0) {
            continue;
        }
        let s: Vec<usize> = (0..m).filter(|i| mask & (1 << i) != 0).collect();
        let mut lambda = vec![0.0; m];
        let x = if s.is_empty() {
            cv.clone()
        } else {
            let a_s = DMatrix::from_fn(s.len(), n, |r, j| a[s[r]][j]);
            let b_s = DVector::from_iterator(s.len(), s.iter().map(|&i| b[i]));
            let gram = &a_s * a_s.transpose();
            let inv = gram.try_inverse()?;
            // Stationarity 2(x − c) + A_Sᵀ λ_S = 0 with A_S x = b_S.
            let l_s = (inv * (&a_s * &cv - b_s)) * 2.0;
            for (k, &i) in s.iter().enumerate() {
                lambda[i] = l_s[k];
            }
            &cv - a_s.transpose() * l_s / 2.0
        };
        let feasible = (0..m).all(|i| {
            let ax = (0..n).map(|j| a[i][j] * x[j]).sum::<f64>();
            ax <= b[i] + 1e-9 && (!equal[i] || ax >= b[i] - 1e-9)
        });
        if feasible && (0..m).all(|i| equal[i] || lambda[i] >= -1e-9) {
            return Some((x.iter().copied().collect(), lambda));
        }
    }
    None
}

/// The smallest eigenvalue of `A_S A_Sᵀ` over the active set of the solution: a measure
/// of how well the multipliers are determined.
pub fn active_conditioning(a: &[Vec<f64>], lambda: &[f64]) -> f64 {
    let s: Vec<usize> = (0..a.len()).filter(|&i| lambda[i].abs() > 1e-9).collect();
    if s.is_empty() {
        return 1.0;
    }
    let n = a[0].len();
    let a_s = DMatrix::from_fn(s.len(), n, |r, j| a[s[r]][j]);
    let gram = &a_s * a_s.transpose();
    gram.symmetric_eigenvalues().min()
}

pub fn dtype_ok() -> DType {
    DType::F64
}

/// `n` samples whose labels are standard normal noise, independent of the input: no model
/// gets their mean error anywhere near zero.
pub fn noise_labels(n: usize, seed: u64) -> Dataset {
    let mut rng = Rng::seed_from(seed);
    let rows: Vec<[f32; 1]> = (0..n).map(|_| [rng.uniform(-1.0, 1.0) as f32]).collect();
    let noise: Vec<[f32; 3]> = (0..n)
        .map(|_| {
            [
                rng.normal() as f32,
                rng.normal() as f32,
                rng.normal() as f32,
            ]
        })
        .collect();
    Dataset::from_rows(&rows, &rows, &noise).unwrap()
}

/// A `(rows, cols)` f32 matrix of seeded draws from U(−2, 2).
pub fn input(rows: usize, cols: usize, seed: u64) -> Tensor {
    let mut r = Rng::seed_from(seed);
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| r.uniform(-2.0, 2.0) as f32)
        .collect();
    Tensor::from_vec(v, (rows, cols), &Device::Cpu).unwrap()
}

/// Eq. 5 in small: the normalized error where `‖f‖ ≥ 0.1`, the error norm of the small
/// labels within 0.02.
pub fn eq5_problem() -> ConstrainedProblem {
    let k = norm_at_least(Block::Target, 0.1).unwrap();
    ConstrainedProblem::builder()
        .objective(NormalizedError::new(), k)
        .constraint("small", ErrorNorm, k.not(), 0.02)
        .build()
        .unwrap()
}
