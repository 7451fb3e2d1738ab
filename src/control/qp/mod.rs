//! The second-order solver's subproblem: a small dense convex QP with an elastic `ℓ1`
//! penalty on its linearised constraints, by Mehrotra's predictor–corrector interior
//! point method.
//!
//! `min ½ dᵀHd + qᵀd + ρ Σ t  s.t.  g + G d ≤ t,  t ≥ 0,  lo ≤ d ≤ hi`
//!
//! The elastic `t` makes every subproblem feasible (a linearisation no step can meet
//! gives the step of least violation, and `t > 0` says so) and bounds the multipliers by
//! `ρ`, the weight of the merit function the step is judged by. Hand-written rather than
//! a general solver (Clarabel, OSQP): the box and the elastic variables eliminate in
//! closed form, leaving one `N × N` Cholesky factorisation per iteration (`N` = actions
//! in the plan, a few dozen), which a sparse conic solver's set-up alone would outweigh.

// Index loops: the same index runs through several parallel arrays in every formula.
#![allow(clippy::needless_range_loop)]

use crate::error::{Error, Result};

mod polish;

/// The subproblem's data, row-major.
pub(super) struct Qp<'a> {
    /// `N × N`, positive semi-definite.
    pub h: &'a [f64],
    pub q: &'a [f64],
    /// `M × N`.
    pub jac: &'a [f64],
    /// `M` constraint values at `d = 0`.
    pub g: &'a [f64],
    /// Bounds on `d` (each `lo ≤ 0 ≤ hi`, infinite allowed).
    pub lo: &'a [f64],
    pub hi: &'a [f64],
    /// `ρ > 0`.
    pub penalty: f64,
}

/// The subproblem's solution.
pub(super) struct QpSolution {
    pub d: Vec<f64>,
    /// Multipliers of `g + G d ≤ t`, in `[0, ρ]`.
    pub y: Vec<f64>,
    /// The elastic part: how far the step leaves each linearised constraint unmet.
    pub t: Vec<f64>,
}

struct Point {
    x: Vec<f64>,
    t: Vec<f64>,
    s: Vec<f64>,
    y: Vec<f64>,
    w: Vec<f64>,
    sl: Vec<f64>,
    zl: Vec<f64>,
    su: Vec<f64>,
    zu: Vec<f64>,
}

/// Residuals of the KKT conditions at a point.
struct Residuals {
    r1: Vec<f64>,
    r2: Vec<f64>,
    r3: Vec<f64>,
    r4: Vec<f64>,
    r5: Vec<f64>,
}

const MAX_ITERATIONS: usize = 100;

/// The complementarity (relative to the problem's scale) below which the active set the
/// interior point identifies is tried as the solution ([`polish`]), at every iteration
/// from there on until one verifies: on the control bench's problems the first success
/// comes several iterations before the residuals alone would stop.
const POLISH_MU: f64 = 1e-3;

/// Solves `qp` to relative tolerance `tol` on its residuals and complementarity,
/// compiled for the widest vector unit present (the crate is built for baseline x86-64).
/// `warm`: the last outer iteration's multipliers, whose active set is tried first.
pub(super) fn solve(qp: &Qp, tol: f64, warm: Option<&[f64]>) -> Result<QpSolution> {
    let mut k = SolveKernel {
        qp,
        tol,
        warm,
        out: None,
    };
    crate::kernels::dispatch(&mut k);
    k.out
        .unwrap_or_else(|| Err(Error::invalid("QP", "the solve did not run")))
}

struct SolveKernel<'a, 'b> {
    qp: &'a Qp<'b>,
    tol: f64,
    warm: Option<&'a [f64]>,
    out: Option<Result<QpSolution>>,
}

impl crate::kernels::Kernel for &mut SolveKernel<'_, '_> {
    #[inline(always)]
    fn run(self) {
        self.out = Some(solve_body(self.qp, self.tol, self.warm));
    }
}

#[inline(always)]
fn solve_body(qp: &Qp, tol: f64, warm: Option<&[f64]>) -> Result<QpSolution> {
    let (n, m) = (qp.q.len(), qp.g.len());
    if qp.h.len() != n * n || qp.jac.len() != m * n || qp.lo.len() != n || qp.hi.len() != n {
        return Err(Error::Shape {
            context: "QP".into(),
            reason: format!("{n} variables, {m} constraints, inconsistent sizes"),
        });
    }
    let has_lo: Vec<bool> = qp.lo.iter().map(|v| v.is_finite()).collect();
    let has_hi: Vec<bool> = qp.hi.iter().map(|v| v.is_finite()).collect();
    let rho = qp.penalty;
    let mut p = Point {
        x: vec![0.0; n],
        t: qp.g.iter().map(|g| g.max(0.0) + 1.0).collect(),
        s: vec![0.0; m],
        y: vec![0.5 * rho; m],
        w: vec![0.5 * rho; m],
        sl: qp
            .lo
            .iter()
            .map(|l| if l.is_finite() { (-l).max(1e-2) } else { 1.0 })
            .collect(),
        zl: has_lo.iter().map(|&b| f64::from(u8::from(b))).collect(),
        su: qp
            .hi
            .iter()
            .map(|h| if h.is_finite() { h.max(1e-2) } else { 1.0 })
            .collect(),
        zu: has_hi.iter().map(|&b| f64::from(u8::from(b))).collect(),
    };
    for i in 0..m {
        p.s[i] = p.t[i] - qp.g[i];
    }
    let pairs =
        2 * m + has_lo.iter().filter(|b| **b).count() + has_hi.iter().filter(|b| **b).count();
    let scale = 1.0 + qp.q.iter().chain(qp.g).map(|v| v.abs()).fold(0.0, f64::max) + rho;
    let primal_scale = 1.0 + qp.g.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    // Near the outer solution the active set stops changing: one solve, no iterations.
    if let Some(y) = warm
        && let Some(solution) = polish::polish(qp, &polish::ActiveSet::guessed(qp, y), tol)
    {
        return Ok(solution);
    }
    let mut chol = vec![0.0; n * n];
    let mut orig = vec![0.0; n * n];
    for _ in 0..MAX_ITERATIONS {
        let r = residuals(qp, &p, &has_lo, &has_hi);
        let mu = if pairs == 0 {
            0.0
        } else {
            gap(&p, &has_lo, &has_hi) / pairs as f64
        };
        let largest = |vs: &[&Vec<f64>]| {
            vs.iter()
                .flat_map(|v| v.iter())
                .map(|v| v.abs())
                .fold(0.0, f64::max)
        };
        // Primal residuals on the constraints' scale, dual ones on the gradient's and the
        // penalty's: at a penalty of 1e8 a primal tolerance on the penalty's scale would
        // pass a violation of 1e-3, worth 1e5 in the objective.
        let met = largest(&[&r.r1, &r.r2]) <= tol * scale
            && largest(&[&r.r3, &r.r4, &r.r5]) <= tol * primal_scale;
        let worst = largest(&[&r.r1, &r.r2, &r.r3, &r.r4, &r.r5]);
        if !worst.is_finite() || !mu.is_finite() {
            return Err(Error::NonFinite {
                step: 0,
                quantity: "the QP subproblem's iterate".into(),
            });
        }
        // Complementarity well below the residuals: at a weakly active bound (multiplier
        // and slack both ~√μ) the plan's distance to the bound is what a projected
        // gradient reads, and √1e-16 is far inside the solver's 1e-6.
        if met && mu <= 1e-16 * scale {
            return Ok(done(p, qp));
        }
        if mu <= POLISH_MU * scale
            && let Some(solution) = polish::polish(qp, &polish::ActiveSet::of(qp, &p), tol)
        {
            return Ok(solution);
        }
        // The reduced matrix H + D_box + Gᵀ E⁻¹ G and its factor, shared by both solves.
        let e: Vec<f64> = (0..m).map(|i| p.t[i] / p.w[i] + p.s[i] / p.y[i]).collect();
        chol.copy_from_slice(qp.h);
        for i in 0..n {
            let mut db = 0.0;
            if has_lo[i] {
                db += p.zl[i] / p.sl[i];
            }
            if has_hi[i] {
                db += p.zu[i] / p.su[i];
            }
            chol[i * n + i] += db + 1e-14 * scale;
        }
        for k in 0..m {
            let row = &qp.jac[k * n..(k + 1) * n];
            let ek = 1.0 / e[k];
            for i in 0..n {
                let a = row[i] * ek;
                if a != 0.0 {
                    for j in 0..n {
                        chol[i * n + j] += a * row[j];
                    }
                }
            }
        }
        // The reduced matrix's spread grows as μ → 0 until its factorisation fails:
        // with the residuals met, the point reached is the solution; before that, a
        // shift of the diagonal rescues the step.
        orig.copy_from_slice(&chol);
        if cholesky(&mut chol, n).is_err() {
            if met {
                return Ok(done(p, qp));
            }
            chol.copy_from_slice(&orig);
            if !factor_regularised(&mut chol, n) {
                // No shift rescues it: the point reached is the step (the line search
                // judges it).
                return Ok(done(p, qp));
            }
        }
        // Predictor (σ = 0), then the corrector with the predictor's second-order term.
        let rc = |p: &Point, sigma_mu: f64, aff: Option<&Step>| {
            let prod = |a: &[f64], b: &[f64], da: Option<&[f64]>, db: Option<&[f64]>| -> Vec<f64> {
                (0..a.len())
                    .map(|i| {
                        let extra = match (da, db) {
                            (Some(x), Some(y)) => x[i] * y[i],
                            _ => 0.0,
                        };
                        a[i] * b[i] + extra - sigma_mu
                    })
                    .collect()
            };
            (
                prod(
                    &p.y,
                    &p.s,
                    aff.map(|a| a.y.as_slice()),
                    aff.map(|a| a.s.as_slice()),
                ),
                prod(
                    &p.w,
                    &p.t,
                    aff.map(|a| a.w.as_slice()),
                    aff.map(|a| a.t.as_slice()),
                ),
                prod(
                    &p.zl,
                    &p.sl,
                    aff.map(|a| a.zl.as_slice()),
                    aff.map(|a| a.sl.as_slice()),
                ),
                prod(
                    &p.zu,
                    &p.su,
                    aff.map(|a| a.zu.as_slice()),
                    aff.map(|a| a.su.as_slice()),
                ),
            )
        };
        let aff = newton(qp, &p, &r, &e, &chol, rc(&p, 0.0, None), (&has_lo, &has_hi));
        let alpha = step_length(&p, &aff, &has_lo, &has_hi, 1.0);
        let mu_aff = if pairs == 0 {
            0.0
        } else {
            gap_after(&p, &aff, alpha, &has_lo, &has_hi) / pairs as f64
        };
        let sigma = if mu > 0.0 {
            (mu_aff / mu).powi(3).min(1.0)
        } else {
            0.0
        };
        let step = newton(
            qp,
            &p,
            &r,
            &e,
            &chol,
            rc(&p, sigma * mu, Some(&aff)),
            (&has_lo, &has_hi),
        );
        let alpha = step_length(&p, &step, &has_lo, &has_hi, 0.995);
        advance(&mut p, &step, alpha);
    }
    Ok(done(p, qp))
}

/// The solution, each bound whose multiplier exceeds its slack (active, as the interior
/// point identifies it) met exactly rather than approached.
#[inline(always)]
fn done(mut p: Point, qp: &Qp) -> QpSolution {
    for i in 0..p.x.len() {
        if qp.lo[i].is_finite() && p.zl[i] > p.sl[i] {
            p.x[i] = qp.lo[i];
        } else if qp.hi[i].is_finite() && p.zu[i] > p.su[i] {
            p.x[i] = qp.hi[i];
        }
    }
    QpSolution {
        d: p.x,
        y: p.y,
        t: p.t,
    }
}

#[inline(always)]
fn residuals(qp: &Qp, p: &Point, has_lo: &[bool], has_hi: &[bool]) -> Residuals {
    let (n, m) = (qp.q.len(), qp.g.len());
    let mut r1 = qp.q.to_vec();
    for i in 0..n {
        r1[i] += dot(&qp.h[i * n..(i + 1) * n], &p.x);
        if has_lo[i] {
            r1[i] -= p.zl[i];
        }
        if has_hi[i] {
            r1[i] += p.zu[i];
        }
    }
    let mut r3 = vec![0.0; m];
    for k in 0..m {
        let row = &qp.jac[k * n..(k + 1) * n];
        for (r, a) in r1.iter_mut().zip(row) {
            *r += a * p.y[k];
        }
        r3[k] = dot(row, &p.x) - p.t[k] + p.s[k] + qp.g[k];
    }
    let r2 = (0..m).map(|k| qp.penalty - p.y[k] - p.w[k]).collect();
    let masked = |on: &[bool], f: &dyn Fn(usize) -> f64| -> Vec<f64> {
        (0..n).map(|i| if on[i] { f(i) } else { 0.0 }).collect()
    };
    let r4 = masked(has_lo, &|i| p.x[i] - qp.lo[i] - p.sl[i]);
    let r5 = masked(has_hi, &|i| qp.hi[i] - p.x[i] - p.su[i]);
    Residuals { r1, r2, r3, r4, r5 }
}

#[inline(always)]
fn gap(p: &Point, has_lo: &[bool], has_hi: &[bool]) -> f64 {
    let mut g = dot(&p.y, &p.s) + dot(&p.w, &p.t);
    for i in 0..p.x.len() {
        if has_lo[i] {
            g += p.zl[i] * p.sl[i];
        }
        if has_hi[i] {
            g += p.zu[i] * p.su[i];
        }
    }
    g
}

struct Step {
    x: Vec<f64>,
    t: Vec<f64>,
    s: Vec<f64>,
    y: Vec<f64>,
    w: Vec<f64>,
    sl: Vec<f64>,
    zl: Vec<f64>,
    su: Vec<f64>,
    zu: Vec<f64>,
}

/// One Newton step for complementarity targets `rc` (`y∘s − σμ`, …), by the closed-form
/// elimination of the box, `t`, `s` and `w` onto `Δx` (the module doc's reduced system).
#[inline(always)]
fn newton(
    qp: &Qp,
    p: &Point,
    r: &Residuals,
    e: &[f64],
    chol: &[f64],
    (rc_y, rc_w, rc_l, rc_u): (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>),
    (has_lo, has_hi): (&[bool], &[bool]),
) -> Step {
    let (n, m) = (qp.q.len(), qp.g.len());
    let mut b1: Vec<f64> = r.r1.iter().map(|v| -v).collect();
    for i in 0..n {
        if has_lo[i] {
            b1[i] -= (rc_l[i] + p.zl[i] * r.r4[i]) / p.sl[i];
        }
        if has_hi[i] {
            b1[i] += (rc_u[i] + p.zu[i] * r.r5[i]) / p.su[i];
        }
    }
    let b3: Vec<f64> = (0..m)
        .map(|k| -r.r3[k] - (rc_w[k] + p.t[k] * r.r2[k]) / p.w[k] + rc_y[k] / p.y[k])
        .collect();
    for k in 0..m {
        let c = b3[k] / e[k];
        for (b, a) in b1.iter_mut().zip(&qp.jac[k * n..(k + 1) * n]) {
            *b += a * c;
        }
    }
    let dx = cholesky_solve(chol, n, b1);
    let dy: Vec<f64> = (0..m)
        .map(|k| (dot(&qp.jac[k * n..(k + 1) * n], &dx) - b3[k]) / e[k])
        .collect();
    let dw: Vec<f64> = (0..m).map(|k| r.r2[k] - dy[k]).collect();
    let dt: Vec<f64> = (0..m)
        .map(|k| (-rc_w[k] - p.t[k] * dw[k]) / p.w[k])
        .collect();
    let ds: Vec<f64> = (0..m)
        .map(|k| (-rc_y[k] - p.s[k] * dy[k]) / p.y[k])
        .collect();
    let mut dsl = vec![0.0; n];
    let mut dzl = vec![0.0; n];
    let mut dsu = vec![0.0; n];
    let mut dzu = vec![0.0; n];
    for i in 0..n {
        if has_lo[i] {
            dsl[i] = dx[i] + r.r4[i];
            dzl[i] = (-rc_l[i] - p.zl[i] * dsl[i]) / p.sl[i];
        }
        if has_hi[i] {
            dsu[i] = r.r5[i] - dx[i];
            dzu[i] = (-rc_u[i] - p.zu[i] * dsu[i]) / p.su[i];
        }
    }
    Step {
        x: dx,
        t: dt,
        s: ds,
        y: dy,
        w: dw,
        sl: dsl,
        zl: dzl,
        su: dsu,
        zu: dzu,
    }
}

/// The largest `α ≤ 1` keeping every positive variable at least `(1 − fraction)` of
/// the way from its boundary.
#[inline(always)]
fn step_length(p: &Point, d: &Step, has_lo: &[bool], has_hi: &[bool], fraction: f64) -> f64 {
    let mut alpha: f64 = 1.0;
    let mut limit = |v: &[f64], dv: &[f64], on: Option<&[bool]>| {
        for i in 0..v.len() {
            if on.is_none_or(|o| o[i]) && dv[i] < 0.0 {
                alpha = alpha.min(-fraction * v[i] / dv[i]);
            }
        }
    };
    limit(&p.t, &d.t, None);
    limit(&p.s, &d.s, None);
    limit(&p.y, &d.y, None);
    limit(&p.w, &d.w, None);
    limit(&p.sl, &d.sl, Some(has_lo));
    limit(&p.zl, &d.zl, Some(has_lo));
    limit(&p.su, &d.su, Some(has_hi));
    limit(&p.zu, &d.zu, Some(has_hi));
    alpha
}

/// The complementarity gap at `p + a d`, without forming the point.
#[inline(always)]
fn gap_after(p: &Point, d: &Step, a: f64, has_lo: &[bool], has_hi: &[bool]) -> f64 {
    let pair = |u: &[f64], du: &[f64], v: &[f64], dv: &[f64], on: Option<&[bool]>| -> f64 {
        (0..u.len())
            .filter(|&i| on.is_none_or(|o| o[i]))
            .map(|i| (u[i] + a * du[i]) * (v[i] + a * dv[i]))
            .sum()
    };
    pair(&p.y, &d.y, &p.s, &d.s, None)
        + pair(&p.w, &d.w, &p.t, &d.t, None)
        + pair(&p.zl, &d.zl, &p.sl, &d.sl, Some(has_lo))
        + pair(&p.zu, &d.zu, &p.su, &d.su, Some(has_hi))
}

/// `p += a d`, in place.
#[inline(always)]
fn advance(p: &mut Point, d: &Step, a: f64) {
    let add = |v: &mut [f64], dv: &[f64]| v.iter_mut().zip(dv).for_each(|(v, d)| *v += a * d);
    add(&mut p.x, &d.x);
    add(&mut p.t, &d.t);
    add(&mut p.s, &d.s);
    add(&mut p.y, &d.y);
    add(&mut p.w, &d.w);
    add(&mut p.sl, &d.sl);
    add(&mut p.zl, &d.zl);
    add(&mut p.su, &d.su);
    add(&mut p.zu, &d.zu);
}

#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(a, b)| a * b).sum()
}

/// Factors `a` in place, shifting its diagonal (from 1e-12 of its largest entry, ×100)
/// when rounding has left it indefinite; `false` if no shift helps.
#[inline(always)]
fn factor_regularised(a: &mut [f64], n: usize) -> bool {
    let original = a.to_vec();
    let scale = (0..n).map(|i| a[i * n + i].abs()).fold(0.0, f64::max);
    let mut shift = 0.0;
    for _ in 0..5 {
        if cholesky(a, n).is_ok() {
            return true;
        }
        shift = if shift == 0.0 {
            1e-12 * scale
        } else {
            100.0 * shift
        };
        a.copy_from_slice(&original);
        for i in 0..n {
            a[i * n + i] += shift;
        }
    }
    false
}

/// In-place lower Cholesky factor of the `n × n` row-major `a`; an error if `a` is not
/// positive definite.
#[inline(always)]
pub(super) fn cholesky(a: &mut [f64], n: usize) -> Result<()> {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if !(d > 0.0 && d.is_finite()) {
            return Err(Error::invalid(
                "QP",
                format!("the reduced matrix is not positive definite (pivot {j}: {d})"),
            ));
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut v = a[i * n + j];
            for k in 0..j {
                v -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = v / d;
        }
    }
    Ok(())
}

/// Solves `L Lᵀ x = b` with the factor from [`cholesky`].
#[inline(always)]
pub(super) fn cholesky_solve(l: &[f64], n: usize, mut b: Vec<f64>) -> Vec<f64> {
    for i in 0..n {
        for k in 0..i {
            b[i] -= l[i * n + k] * b[k];
        }
        b[i] /= l[i * n + i];
    }
    for i in (0..n).rev() {
        for k in i + 1..n {
            b[i] -= l[k * n + i] * b[k];
        }
        b[i] /= l[i * n + i];
    }
    b
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `min ½‖d − c‖²` over `d₀ + d₁ ≤ 1`, `0 ≤ d ≤ 2`: the projection of `c = (2, ½)`,
    /// worked by hand: `d = (1, 0)` with `y = 1` and the lower bound on `d₁` active
    /// (its multiplier ½).
    pub(super) fn projection() -> Qp<'static> {
        Qp {
            h: &[1.0, 0.0, 0.0, 1.0],
            q: &[-2.0, -0.5],
            jac: &[1.0, 1.0],
            g: &[-1.0],
            lo: &[0.0, 0.0],
            hi: &[2.0, 2.0],
            penalty: 100.0,
        }
    }

    #[test]
    fn a_projection_worked_by_hand() {
        let s = solve(&projection(), 1e-12, None).unwrap();
        assert!(
            (s.d[0] - 1.0).abs() < 1e-9 && s.d[1].abs() < 1e-9,
            "{:?}",
            s.d
        );
        assert!((s.y[0] - 1.0).abs() < 1e-9, "{:?}", s.y);
        assert!(s.t[0] < 1e-9);
    }

    /// `d ≤ −3` with `−1 ≤ d ≤ 1` cannot hold: the elastic step goes as far as the box
    /// lets (`d = −1`), leaves `t = 2` unmet, and its multiplier is the penalty.
    #[test]
    fn an_unmeetable_linearisation_gives_the_least_violation() {
        let qp = Qp {
            h: &[1.0],
            q: &[0.0],
            jac: &[1.0],
            g: &[3.0],
            lo: &[-1.0],
            hi: &[1.0],
            penalty: 10.0,
        };
        let s = solve(&qp, 1e-12, None).unwrap();
        assert!((s.d[0] + 1.0).abs() < 1e-8, "{:?}", s.d);
        assert!((s.t[0] - 2.0).abs() < 1e-8 && (s.y[0] - 10.0).abs() < 1e-6);
    }
}
