//! Small problems with known solutions, shared by the solver tests.
#![allow(dead_code, clippy::unwrap_used)]

use candle_core::{DType, Device, Tensor, Var};
use nalgebra::{DMatrix, DVector};
use suffice::prelude::*;

/// `min ‖x − c‖²  s.t.  A x ≤ b`, deterministic (every draw is the same), in f64.
pub struct Qp {
    pub x: Var,
    pub c: Vec<f64>,
    pub a: Vec<Vec<f64>>,
    pub b: Vec<f64>,
    c_t: Tensor,
    a_t: Tensor,
}

impl Qp {
    pub fn new(c: Vec<f64>, a: Vec<Vec<f64>>, b: Vec<f64>, x0: &[f64]) -> Self {
        let n = c.len();
        let m = a.len();
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::from_vec(x0.to_vec(), n, &dev).unwrap()).unwrap();
        let c_t = Tensor::from_vec(c.clone(), n, &dev).unwrap();
        let flat: Vec<f64> = a.iter().flatten().copied().collect();
        let a_t = Tensor::from_vec(flat, (m, n), &dev).unwrap();
        Qp {
            x,
            c,
            a,
            b,
            c_t,
            a_t,
        }
    }

    pub fn x(&self) -> Vec<f64> {
        self.x.as_tensor().to_vec1::<f64>().unwrap()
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
    fn params(&self) -> Vec<Var> {
        vec![self.x.clone()]
    }
    fn draw(&mut self) -> Result<()> {
        Ok(())
    }
    fn evaluate(&self) -> Result<Evaluation> {
        let x = self.x.as_tensor();
        let objective = x.sub(&self.c_t)?.sqr()?.sum_all()?;
        let ax = self.a_t.matmul(&x.unsqueeze(1)?)?.squeeze(1)?;
        let constraints = (0..self.a.len())
            .map(|i| Ok(ax.get(i)?))
            .collect::<Result<Vec<_>>>()?;
        Ok(Evaluation::new(objective, constraints))
    }
}

/// The KKT point of `min ‖x − c‖² s.t. A x ≤ b`, by enumerating active sets.
/// Returns `(x*, λ*)`, or `None` if no active set is non-degenerate and optimal.
pub fn kkt_by_active_sets(c: &[f64], a: &[Vec<f64>], b: &[f64]) -> Option<(Vec<f64>, Vec<f64>)> {
    let n = c.len();
    let m = a.len();
    let cv = DVector::from_column_slice(c);
    for mask in 0u32..(1 << m) {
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
        let feasible = (0..m).all(|i| (0..n).map(|j| a[i][j] * x[j]).sum::<f64>() <= b[i] + 1e-9);
        if feasible && lambda.iter().all(|&l| l >= -1e-9) {
            return Some((x.iter().copied().collect(), lambda));
        }
    }
    None
}

/// The smallest eigenvalue of `A_S A_Sᵀ` over the active set of the solution: a measure
/// of how well the multipliers are determined.
pub fn active_conditioning(a: &[Vec<f64>], lambda: &[f64]) -> f64 {
    let s: Vec<usize> = (0..a.len()).filter(|&i| lambda[i] > 1e-9).collect();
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
