//! Active-set polishing (as OSQP's): from an interior point close to the solution, the
//! exact solution of the QP with the constraints and bounds the point identifies as
//! active held as equalities, accepted only when it verifies every KKT condition.
//!
//! An interior point reaches a weakly active bound only as `μ → 0` (slack and multiplier
//! both `~√μ`); the identified active set gets there in one linear solve, so the interior
//! point can stop many iterations earlier.

// Index loops: the same index runs through several parallel arrays in every formula.
#![allow(clippy::needless_range_loop)]

use super::{Point, Qp, QpSolution, cholesky, dot};

/// What the interior point says of each constraint.
#[derive(Clone, Copy, PartialEq)]
enum Role {
    /// `g + G d < 0`, `y = 0`.
    Inactive,
    /// `g + G d = 0`, `0 ≤ y ≤ ρ`.
    Active,
    /// `g + G d = t > 0`, `y = ρ` (the linearisation left unmet).
    Elastic,
}

/// Where a variable sits.
#[derive(Clone, Copy, PartialEq)]
enum Bound {
    Free,
    Lower,
    Upper,
}

/// A guess of which constraints and bounds hold with equality at the solution.
pub(super) struct ActiveSet {
    bounds: Vec<Bound>,
    roles: Vec<Role>,
}

impl ActiveSet {
    /// What an interior point identifies: a multiplier above its slack is active.
    pub(super) fn of(qp: &Qp, p: &Point) -> Self {
        let bounds = (0..qp.q.len())
            .map(|i| {
                if qp.lo[i].is_finite() && p.zl[i] > p.sl[i] {
                    Bound::Lower
                } else if qp.hi[i].is_finite() && p.zu[i] > p.su[i] {
                    Bound::Upper
                } else {
                    Bound::Free
                }
            })
            .collect();
        let roles = (0..qp.g.len())
            .map(|k| {
                if p.t[k] > p.w[k] {
                    Role::Elastic
                } else if p.y[k] > p.s[k] {
                    Role::Active
                } else {
                    Role::Inactive
                }
            })
            .collect();
        ActiveSet { bounds, roles }
    }

    /// The last outer iteration's: the constraints with positive multipliers `y` (at the
    /// penalty: elastic), the bounds the current point sits on (`lo = 0` or `hi = 0`).
    /// Near convergence of the outer iteration it is the solution's active set.
    pub(super) fn guessed(qp: &Qp, y: &[f64]) -> Self {
        let bounds = (0..qp.q.len())
            .map(|i| {
                if qp.lo[i] == 0.0 {
                    Bound::Lower
                } else if qp.hi[i] == 0.0 {
                    Bound::Upper
                } else {
                    Bound::Free
                }
            })
            .collect();
        let roles = (0..qp.g.len())
            .map(|k| match y.get(k) {
                Some(&v) if v >= qp.penalty => Role::Elastic,
                Some(&v) if v > 0.0 => Role::Active,
                _ => Role::Inactive,
            })
            .collect();
        ActiveSet { bounds, roles }
    }
}

/// The solution with the constraints and bounds of `set` held as equalities, or `None`
/// where it does not verify to relative tolerance `tol` (or its system is singular).
/// Primal conditions are relative to the constraints' size, dual ones to the gradient's
/// and the multipliers': not to the penalty, which can be 1e8 where a linearisation is
/// unmeetable, and would let an almost-met inactive constraint pass.
#[inline(always)]
pub(super) fn polish(qp: &Qp, set: &ActiveSet, tol: f64) -> Option<QpSolution> {
    let (n, m, rho) = (qp.q.len(), qp.g.len(), qp.penalty);
    let primal_tol = tol * (1.0 + qp.g.iter().fold(0.0f64, |a, v| a.max(v.abs())));
    // Fixed variables at their bound; the rest free.
    let mut x = vec![0.0; n];
    let mut free = Vec::with_capacity(n);
    for i in 0..n {
        match set.bounds[i] {
            Bound::Lower => x[i] = qp.lo[i],
            Bound::Upper => x[i] = qp.hi[i],
            Bound::Free => free.push(i),
        }
    }
    let roles = &set.roles;
    let active: Vec<usize> = (0..m).filter(|&k| roles[k] == Role::Active).collect();
    let (nf, na) = (free.len(), active.len());
    if na > nf {
        return None;
    }
    let row = |k: usize| &qp.jac[k * n..(k + 1) * n];
    // rhs = −(q + H x_fixed + ρ Σ_elastic G_k), on the free variables.
    let mut rhs = vec![0.0; nf];
    for (a, &i) in free.iter().enumerate() {
        let hrow = &qp.h[i * n..(i + 1) * n];
        let mut v = qp.q[i] + dot(hrow, &x);
        for k in 0..m {
            if roles[k] == Role::Elastic {
                v += rho * row(k)[i];
            }
        }
        rhs[a] = -v;
    }
    let mut l = vec![0.0; nf * nf];
    for (a, &i) in free.iter().enumerate() {
        for (b, &j) in free.iter().enumerate() {
            l[a * nf + b] = qp.h[i * n + j];
        }
    }
    cholesky(&mut l, nf).ok()?;
    let forward = |v: &mut [f64]| {
        for i in 0..nf {
            for k in 0..i {
                v[i] -= l[i * nf + k] * v[k];
            }
            v[i] /= l[i * nf + i];
        }
    };
    let backward = |v: &mut [f64]| {
        for i in (0..nf).rev() {
            for k in i + 1..nf {
                v[i] -= l[k * nf + i] * v[k];
            }
            v[i] /= l[i * nf + i];
        }
    };
    // V = L⁻¹ G_AFᵀ (one column per active constraint), u = L⁻¹ rhs.
    let mut v = vec![0.0; na * nf];
    for (c, &k) in active.iter().enumerate() {
        let col = &mut v[c * nf..(c + 1) * nf];
        for (a, &i) in free.iter().enumerate() {
            col[a] = row(k)[i];
        }
        forward(col);
    }
    let mut u = rhs.clone();
    forward(&mut u);
    // (G H⁻¹ Gᵀ) y = G H⁻¹ rhs + g_A + G_A x_fixed.
    let mut s = vec![0.0; na * na];
    let mut b = vec![0.0; na];
    for c in 0..na {
        let vc = &v[c * nf..(c + 1) * nf];
        for e in 0..na {
            s[c * na + e] = dot(vc, &v[e * nf..(e + 1) * nf]);
        }
        b[c] = dot(vc, &u) + qp.g[active[c]] + dot(row(active[c]), &x);
    }
    cholesky(&mut s, na).ok()?;
    let y_a = super::cholesky_solve(&s, na, b);
    // x_F = H⁻¹ (rhs − G_AFᵀ y).
    let mut w = rhs;
    for (c, &k) in active.iter().enumerate() {
        for (a, &i) in free.iter().enumerate() {
            w[a] -= row(k)[i] * y_a[c];
        }
    }
    forward(&mut w);
    backward(&mut w);
    for (a, &i) in free.iter().enumerate() {
        x[i] = w[a];
    }
    let mut y: Vec<f64> = roles
        .iter()
        .map(|r| if *r == Role::Elastic { rho } else { 0.0 })
        .collect();
    let y_size = y.iter().chain(&y_a).fold(0.0f64, |a, v| a.max(v.abs()));
    let dual_tol = tol * (1.0 + qp.q.iter().fold(y_size, |a, v| a.max(v.abs())));
    for (c, &k) in active.iter().enumerate() {
        if !(y_a[c] >= -dual_tol && y_a[c] <= rho + dual_tol) {
            return None;
        }
        y[k] = y_a[c].clamp(0.0, rho);
    }
    // The conditions the construction does not give: bounds and their multipliers'
    // signs, the inactive constraints met, the elastic ones unmet.
    let mut t = vec![0.0; m];
    for k in 0..m {
        let value = qp.g[k] + dot(row(k), &x);
        match roles[k] {
            Role::Inactive if value > primal_tol => return None,
            Role::Elastic if value < -primal_tol => return None,
            Role::Elastic => t[k] = value.max(0.0),
            _ => {}
        }
    }
    let free_set: Vec<bool> = {
        let mut f = vec![false; n];
        free.iter().for_each(|&i| f[i] = true);
        f
    };
    for i in 0..n {
        if free_set[i] {
            if x[i] < qp.lo[i] - primal_tol || x[i] > qp.hi[i] + primal_tol {
                return None;
            }
            x[i] = x[i].clamp(qp.lo[i], qp.hi[i]);
            continue;
        }
        // The bound's multiplier: the Lagrangian's gradient with the bound left out.
        let mut grad = qp.q[i] + dot(&qp.h[i * n..(i + 1) * n], &x);
        for k in 0..m {
            grad += qp.jac[k * n + i] * y[k];
        }
        let at_lower = set.bounds[i] == Bound::Lower;
        if (at_lower && grad < -dual_tol) || (!at_lower && grad > dual_tol) {
            return None;
        }
    }
    if !x.iter().chain(&y).all(|v| v.is_finite()) {
        return None;
    }
    Some(QpSolution { d: x, y, t })
}

#[cfg(test)]
mod tests {
    use super::super::tests::projection;
    use super::*;

    /// An interior point that names constraint 0 active or not, and each variable's
    /// lower bound active or not.
    fn guess(constraint: bool, lower: [bool; 2]) -> Point {
        let on = |b: bool| if b { (1.0, 1e-3) } else { (1e-3, 1.0) };
        let (y, s) = on(constraint);
        let (l0, l1) = (on(lower[0]), on(lower[1]));
        Point {
            x: vec![0.5, 0.5],
            t: vec![1e-3],
            s: vec![s],
            y: vec![y],
            w: vec![1.0],
            sl: vec![l0.1, l1.1],
            zl: vec![l0.0, l1.0],
            su: vec![1.0, 1.0],
            zu: vec![1e-3, 1e-3],
        }
    }

    #[test]
    fn the_right_active_set_gives_the_exact_solution() {
        let s = polish(
            &projection(),
            &ActiveSet::of(&projection(), &guess(true, [false, true])),
            1e-12,
        )
        .unwrap();
        assert_eq!(s.d, vec![1.0, 0.0]);
        assert!((s.y[0] - 1.0).abs() < 1e-15 && s.t[0] == 0.0);
    }

    #[test]
    fn a_wrong_active_set_does_not_verify() {
        let qp = projection();
        // Nothing active: the unconstrained minimum (2, ½) breaks d₀ + d₁ ≤ 1.
        assert!(
            polish(
                &qp,
                &ActiveSet::of(&qp, &guess(false, [false, false])),
                1e-12
            )
            .is_none()
        );
        // d₀ held at 0: then d₁ = 1 and the constraint's multiplier would be −½.
        assert!(polish(&qp, &ActiveSet::of(&qp, &guess(true, [true, false])), 1e-12).is_none());
        // The constraint active but d₁'s bound left free: d = (1.25, −0.25) leaves the box.
        assert!(
            polish(
                &qp,
                &ActiveSet::of(&qp, &guess(true, [false, false])),
                1e-12
            )
            .is_none()
        );
    }

    #[test]
    fn the_last_iterations_multipliers_and_the_bounds_reached_guess_the_active_set() {
        // d₀ may still move down, d₁ sits on its lower bound.
        let qp = Qp {
            lo: &[-1.0, 0.0],
            ..projection()
        };
        let s = polish(&qp, &ActiveSet::guessed(&qp, &[1.0]), 1e-12).unwrap();
        assert_eq!(s.d, vec![1.0, 0.0]);
        // A stale guess (the constraint inactive) does not verify: the interior point runs.
        assert!(polish(&qp, &ActiveSet::guessed(&qp, &[0.0]), 1e-12).is_none());
        let cold = super::super::solve(&qp, 1e-12, None).unwrap();
        let warm = super::super::solve(&qp, 1e-12, Some(&[0.0])).unwrap();
        for (a, b) in cold.d.iter().zip(&warm.d) {
            assert!((a - b).abs() < 1e-9, "{:?} vs {:?}", cold.d, warm.d);
        }
    }
}
