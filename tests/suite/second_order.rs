//! The second-order horizon solver (`SqpPolicy`) against exact answers: an LQ problem with
//! box and state constraints certified by an exact KKT solve on the active set, a network
//! model's derivatives against finite differences, infeasible and uncontrollable cases.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use nalgebra::{DMatrix, DVector};
use suffice::Result;
use suffice::control::{
    Expansion, HostHorizonProblem, JetDynamics, ModuleDynamics, Outcome, Policy, SqpConfig,
    SqpPolicy,
};
use suffice::model::{Activation, HostLayer, HostMlp, JetMlp};

const DT: f64 = 0.1;
const X_MAX: f64 = 0.625;

/// Two double integrators `(x, v_x, y, v_y)` pushed by `(a_x, a_y) ∈ [−1, 1]²` towards
/// `(1, 0.5)`, with `x ≤ 0.625` at every step and at the end: the state constraint binds on
/// the later steps, the bounds on the first.
struct Lq;

const TARGET: [f64; 4] = [1.5, 0.0, 0.5, 0.0];
const Q: [f64; 4] = [1.0, 0.1, 1.0, 0.1];
const R: f64 = 0.01;
const QF: f64 = 10.0;

fn lq_matrices() -> (DMatrix<f64>, DMatrix<f64>) {
    let mut a = DMatrix::<f64>::identity(4, 4);
    a[(0, 1)] = DT;
    a[(2, 3)] = DT;
    let mut b = DMatrix::<f64>::zeros(4, 2);
    b[(0, 0)] = 0.5 * DT * DT;
    b[(1, 0)] = DT;
    b[(2, 1)] = 0.5 * DT * DT;
    b[(3, 1)] = DT;
    (a, b)
}

impl HostHorizonProblem for Lq {
    fn state_dim(&self) -> usize {
        4
    }
    fn stage_constraints(&self) -> usize {
        1
    }
    fn final_constraints(&self) -> usize {
        1
    }
    fn linearize(
        &mut self,
        _: usize,
        s: &[f64],
        u: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        let (a, b) = lq_matrices();
        for i in 0..4 {
            next[i] = (0..4).map(|j| a[(i, j)] * s[j]).sum::<f64>()
                + (0..2).map(|j| b[(i, j)] * u[j]).sum::<f64>();
            for j in 0..4 {
                jac[i * 6 + j] = a[(i, j)];
            }
            for j in 0..2 {
                jac[i * 6 + 4 + j] = b[(i, j)];
            }
        }
        Ok(())
    }
    fn stage(
        &mut self,
        _: usize,
        s: &[f64],
        u: &[f64],
        _: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        for i in 0..4 {
            let r = s[i] - TARGET[i];
            e.cost += Q[i] * r * r;
            e.gradient[i] = 2.0 * Q[i] * r;
            e.hessian[i * 6 + i] = 2.0 * Q[i];
        }
        for j in 0..2 {
            e.cost += R * u[j] * u[j];
            e.gradient[4 + j] = 2.0 * R * u[j];
            e.hessian[(4 + j) * 6 + 4 + j] = 2.0 * R;
        }
        e.constraints[0] = s[0] - X_MAX;
        e.jacobian[0] = 1.0;
        Ok(())
    }
    fn terminal(&mut self, s: &[f64], _: &[f64], e: &mut Expansion) -> Result<()> {
        for i in 0..4 {
            let r = s[i] - TARGET[i];
            e.cost += QF * Q[i] * r * r;
            e.gradient[i] = 2.0 * QF * Q[i] * r;
            e.hessian[i * 4 + i] = 2.0 * QF * Q[i];
        }
        e.constraints[0] = s[0] - X_MAX;
        e.jacobian[0] = 1.0;
        Ok(())
    }
}

fn lq_policy(horizon: usize) -> SqpPolicy {
    SqpPolicy::new(
        SqpConfig {
            lower: vec![-1.0; 2],
            upper: vec![1.0; 2],
            ..SqpConfig::default()
        },
        horizon,
    )
    .unwrap()
}

/// The condensed LQ problem built here from the system's matrices, independent of the
/// solver's rollout: `cost = ½ uᵀ H u + qᵀ u + const`, the state constraints `C u ≤ c`.
fn condensed(
    s0: &[f64],
    horizon: usize,
) -> (DMatrix<f64>, DVector<f64>, DMatrix<f64>, DVector<f64>) {
    let (a, b) = lq_matrices();
    let n_u = 2 * horizon;
    let mut h = DMatrix::<f64>::zeros(n_u, n_u);
    let mut q = DVector::<f64>::zeros(n_u);
    let mut c = DMatrix::<f64>::zeros(horizon + 1, n_u);
    let mut rhs = DVector::<f64>::zeros(horizon + 1);
    // s_t = F_t + S_t u.
    let mut f = DVector::from_column_slice(s0);
    let mut s = DMatrix::<f64>::zeros(4, n_u);
    let target = DVector::from_column_slice(&TARGET);
    for t in 0..=horizon {
        let weight = if t == horizon { QF } else { 1.0 };
        let qm = DMatrix::from_diagonal(&DVector::from_iterator(
            4,
            Q.iter().map(|v| 2.0 * weight * v),
        ));
        h += s.transpose() * &qm * &s;
        q += s.transpose() * &qm * (&f - &target);
        c.set_row(t, &s.row(0));
        rhs[t] = X_MAX - f[0];
        if t < horizon {
            h[(2 * t, 2 * t)] += 2.0 * R;
            h[(2 * t + 1, 2 * t + 1)] += 2.0 * R;
            let mut e = DMatrix::<f64>::zeros(2, n_u);
            e[(0, 2 * t)] = 1.0;
            e[(1, 2 * t + 1)] = 1.0;
            s = &a * &s + &b * e;
            f = &a * &f;
        }
    }
    (h, q, c, rhs)
}

#[test]
fn a_box_and_state_constrained_lq_problem_is_solved_to_1e6_in_actions_and_multipliers() {
    let horizon = 20;
    let s0 = [0.0; 4];
    let mut policy = lq_policy(horizon);
    let d = policy.decide(&mut Lq, &s0, None).unwrap();
    assert_eq!(d.status.outcome, Outcome::Converged, "{:?}", d.status);
    assert!(d.status.kkt.max() <= 1e-6);
    // The exact KKT point on the active set the solver found: one linear solve.
    let (h, q, c, rhs) = condensed(&s0, horizon);
    let n_u = 2 * horizon;
    let u = DVector::from_column_slice(&d.plan);
    let slack = &rhs - &c * &u;
    let active: Vec<usize> = (0..=horizon).filter(|&k| slack[k] < 1e-7).collect();
    let at_lower: Vec<usize> = (0..n_u).filter(|&i| d.plan[i] <= -1.0 + 1e-6).collect();
    let at_upper: Vec<usize> = (0..n_u).filter(|&i| d.plan[i] >= 1.0 - 1e-6).collect();
    assert!(
        active.len() >= 4,
        "the state constraint binds at {active:?}"
    );
    assert!(!at_upper.is_empty(), "the bounds bind");
    let rows = active.len() + at_lower.len() + at_upper.len();
    let mut kkt = DMatrix::<f64>::zeros(n_u + rows, n_u + rows);
    let mut b = DVector::<f64>::zeros(n_u + rows);
    kkt.view_mut((0, 0), (n_u, n_u)).copy_from(&h);
    b.rows_mut(0, n_u).copy_from(&(-&q));
    let mut r = n_u;
    for &k in &active {
        for j in 0..n_u {
            kkt[(r, j)] = c[(k, j)];
            kkt[(j, r)] = c[(k, j)];
        }
        b[r] = rhs[k];
        r += 1;
    }
    for (set, sign, bound) in [(&at_lower, -1.0, -1.0), (&at_upper, 1.0, 1.0)] {
        for &i in set {
            kkt[(r, i)] = sign;
            kkt[(i, r)] = sign;
            b[r] = sign * bound;
            r += 1;
        }
    }
    let exact = kkt.lu().solve(&b).expect("a regular KKT system");
    let u_star = exact.rows(0, n_u);
    let nu = exact.rows(n_u, rows);
    // Certified: feasible, multipliers ≥ 0 — a KKT point of a convex QP, the optimum.
    let worst = (&rhs - &c * u_star).min();
    assert!(
        worst > -1e-12,
        "{worst:e}, active {active:?}, slack {slack}"
    );
    assert!(u_star.iter().all(|v| v.abs() <= 1.0 + 1e-12));
    assert!(nu.min() >= 0.0, "{nu}");
    let du = (&u - u_star).amax();
    assert!(du <= 1e-6, "max |u − u*| = {du:e}");
    let mut lambda_star = vec![0.0; horizon + 1];
    for (i, &k) in active.iter().enumerate() {
        lambda_star[k] = nu[i];
    }
    let dl = d
        .lambda
        .iter()
        .zip(&lambda_star)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(dl <= 1e-6, "max |λ − λ*| = {dl:e}");
    // A linear-quadratic problem is one QP: a few iterations, not hundreds.
    assert!(d.iterations <= 5, "{} iterations", d.iterations);
}

/// `x ≤ 0.625` on the given state, which starts at 0.7 (moving away): no action reaches
/// it, and it is the only one violated.
#[test]
fn a_constraint_on_the_given_state_is_reported_infeasible_with_its_multiplier_at_zero() {
    let mut policy = lq_policy(10);
    let s0 = [0.7, -3.0, 0.0, 0.0];
    for _ in 0..3 {
        let d = policy.decide(&mut Lq, &s0, None).unwrap();
        assert_eq!(d.status.outcome, Outcome::Infeasible, "{:?}", d.status);
        assert_eq!(d.status.unreachable, vec![0]);
        assert_eq!(d.lambda[0], 0.0);
        // Everything else is solved: only the unreachable constraint is violated.
        let rest = d.constraints[1..].iter().copied().fold(f64::MIN, f64::max);
        assert!(rest <= 1e-6, "{rest}");
    }
}

/// Moving fast towards the wall with too little braking: the bounds cannot stop it before
/// `x = 0.625`, so the plan is the one of least violation and says so.
#[test]
fn constraints_the_bounds_cannot_meet_are_reported_infeasible() {
    let mut policy = lq_policy(10);
    let d = policy.decide(&mut Lq, &[0.5, 3.0, 0.0, 0.0], None).unwrap();
    assert_eq!(d.status.outcome, Outcome::Infeasible, "{:?}", d.status);
    assert!(d.status.unreachable.is_empty(), "reachable, but not enough");
    // Full braking at every step: the least violation.
    assert!(
        d.plan.iter().step_by(2).all(|a| (a + 1.0).abs() < 1e-6),
        "{:?}",
        d.plan
    );
}

#[test]
fn bad_input_is_an_error_that_names_it() {
    let mut policy = lq_policy(5);
    let e = policy
        .decide(&mut Lq, &[0.0; 3], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("state"), "{e}");
    let e = policy
        .decide(&mut Lq, &[0.0, f64::NAN, 0.0, 0.0], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("state[1]"), "{e}");
    let e = policy
        .decide(&mut Lq, &[0.0; 4], Some(&[0.0; 3]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("plan"), "{e}");
    let bad = SqpConfig {
        lower: vec![1.0],
        upper: vec![-1.0],
        ..SqpConfig::default()
    };
    let e = SqpPolicy::new(bad, 5).unwrap_err().to_string();
    assert!(e.contains("sqp.lower[0]"), "{e}");
    let e = SqpPolicy::new(SqpConfig::default(), 5)
        .unwrap_err()
        .to_string();
    assert!(e.contains("sqp.upper"), "{e}");
}

/// A seeded tanh (or PReLU) network of widths `widths`.
fn network(widths: &[usize], activation: Activation, seed: u64) -> HostMlp {
    let mut rng = suffice::rng::Rng::seed_from(seed);
    let layers: Vec<HostLayer<f64>> = widths
        .windows(2)
        .map(|w| {
            let scale = 1.0 / (w[0] as f64).sqrt();
            HostLayer {
                weight: (0..w[0] * w[1])
                    .map(|_| rng.uniform(-scale, scale))
                    .collect(),
                bias: (0..w[1]).map(|_| rng.uniform(-0.1, 0.1)).collect(),
                n_in: w[0],
                n_out: w[1],
            }
        })
        .collect();
    let slopes = match activation {
        Activation::Prelu => widths[1..widths.len() - 1]
            .iter()
            .map(|&n| vec![0.25; n])
            .collect(),
        _ => Vec::new(),
    };
    HostMlp::from_weights(&layers, &slopes, activation).unwrap()
}

#[test]
fn the_networks_jacobian_and_curvature_match_finite_differences() {
    for activation in [Activation::Tanh, Activation::Prelu] {
        let host = network(&[3, 16, 16, 2], activation, 4);
        let jet = JetMlp::from_host(&host);
        let mut tape = suffice::model::Jet::default();
        let x = [0.3, -0.2, 0.5];
        let (mut y, mut jac) = ([0.0; 2], [0.0; 6]);
        jet.linearize(&x, &mut y, &mut jac, &mut tape).unwrap();
        let mut f32_net = host.clone();
        let y32 = f32_net.forward(&x.map(|v| v as f32)).unwrap();
        for i in 0..2 {
            assert!((y[i] - f64::from(y32[i])).abs() < 1e-5);
        }
        let value = |x: &[f64]| {
            let (mut y, mut j) = ([0.0; 2], [0.0; 6]);
            jet.linearize(x, &mut y, &mut j, &mut suffice::model::Jet::default())
                .unwrap();
            (y, j)
        };
        let p = [0.7, -1.3];
        let mut hess = [0.0; 9];
        jet.curvature(&tape, &p, &mut hess).unwrap();
        let h = 1e-6;
        for c in 0..3 {
            let (mut xp, mut xm) = (x, x);
            xp[c] += h;
            xm[c] -= h;
            let ((yp, jp), (ym, jm)) = (value(&xp), value(&xm));
            for i in 0..2 {
                let fd = (yp[i] - ym[i]) / (2.0 * h);
                assert!(
                    (fd - jac[i * 3 + c]).abs() < 1e-8,
                    "{activation:?} ∂y{i}/∂x{c}"
                );
            }
            // Column c of ∇²(pᵀy): the change of pᵀJ along x_c.
            for r in 0..3 {
                let fd: f64 = (0..2)
                    .map(|i| p[i] * (jp[i * 3 + r] - jm[i * 3 + r]))
                    .sum::<f64>()
                    / (2.0 * h);
                assert!(
                    (fd - hess[r * 3 + c]).abs() < 1e-6,
                    "{activation:?} H[{r}][{c}]: {fd} vs {}",
                    hess[r * 3 + c]
                );
            }
        }
        if activation == Activation::Prelu {
            assert!(hess.iter().all(|v| *v == 0.0));
        }
    }
}

/// A PReLU network with its kinks rounded: within `(1 − a) τ log 2` per unit of the
/// exact one, twice differentiable (its curvature matches finite differences), and a
/// width that is not a number is refused.
#[test]
fn a_smoothed_prelu_network_is_close_and_twice_differentiable() {
    let host = network(&[3, 16, 16, 2], Activation::Prelu, 4);
    let exact = JetMlp::from_host(&host);
    let smooth = JetMlp::from_host(&host).smoothed(0.01).unwrap();
    let mut tape = suffice::model::Jet::default();
    let x = [0.3, -0.2, 0.5];
    let (mut y0, mut y1, mut j, mut jac) = ([0.0; 2], [0.0; 2], [0.0; 6], [0.0; 6]);
    exact.linearize(&x, &mut y0, &mut j, &mut tape).unwrap();
    smooth.linearize(&x, &mut y1, &mut jac, &mut tape).unwrap();
    let gap = (y0[0] - y1[0]).abs().max((y0[1] - y1[1]).abs());
    assert!(gap > 0.0 && gap < 0.05, "{gap}");
    let p = [0.7, -1.3];
    let mut hess = [0.0; 9];
    smooth.curvature(&tape, &p, &mut hess).unwrap();
    assert!(hess.iter().any(|v| *v != 0.0));
    let h = 1e-6;
    for c in 0..3 {
        let (mut xp, mut xm) = (x, x);
        xp[c] += h;
        xm[c] -= h;
        let jac_at = |x: &[f64]| {
            let (mut y, mut j) = ([0.0; 2], [0.0; 6]);
            smooth
                .linearize(x, &mut y, &mut j, &mut suffice::model::Jet::default())
                .unwrap();
            j
        };
        let (jp, jm) = (jac_at(&xp), jac_at(&xm));
        for r in 0..3 {
            let fd: f64 = (0..2)
                .map(|i| p[i] * (jp[i * 3 + r] - jm[i * 3 + r]))
                .sum::<f64>()
                / (2.0 * h);
            assert!(
                (fd - hess[r * 3 + c]).abs() < 1e-5 * (1.0 + fd.abs()),
                "H[{r}][{c}]: {fd} vs {}",
                hess[r * 3 + c]
            );
        }
    }
    for bad in [f64::NAN, -1.0, f64::INFINITY] {
        let e = JetMlp::from_host(&host)
            .smoothed(bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("tau"), "{e}");
    }
}

/// The pendulum-like task through a network: bring `θ` to 0 with `|u| ≤ 1`, `ω² ≤ 1` on
/// the way and `θ_T² ≤ 0.01`. Written once for both policies and both models.
struct Swing {
    model: SwingModel,
}

/// The same network on the host with its curvature, or as a candle model by autograd.
enum SwingModel {
    Jet(JetDynamics),
    Candle(ModuleDynamics<CandleNet>),
}

impl HostHorizonProblem for Swing {
    fn state_dim(&self) -> usize {
        2
    }
    fn stage_constraints(&self) -> usize {
        1
    }
    fn final_constraints(&self) -> usize {
        1
    }
    fn linearize(
        &mut self,
        t: usize,
        s: &[f64],
        a: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        match &mut self.model {
            SwingModel::Jet(m) => m.linearize(t, s, a, next, jac),
            SwingModel::Candle(m) => m.linearize(s, a, next, jac),
        }
    }
    fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        match &mut self.model {
            SwingModel::Jet(m) => m.curvature(t, p, hess),
            SwingModel::Candle(_) => Ok(()),
        }
    }
    fn stage(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        l: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        e.cost = s[0] * s[0] + 0.1 * s[1] * s[1] + 0.01 * a[0] * a[0];
        e.gradient
            .copy_from_slice(&[2.0 * s[0], 0.2 * s[1], 0.02 * a[0]]);
        e.hessian[0] = 2.0;
        e.hessian[4] = 0.2 + 2.0 * l[0];
        e.hessian[8] = 0.02;
        e.constraints[0] = s[1] * s[1] - 1.0;
        e.jacobian.copy_from_slice(&[0.0, 2.0 * s[1], 0.0]);
        Ok(())
    }
    fn terminal(&mut self, s: &[f64], mu: &[f64], e: &mut Expansion) -> Result<()> {
        e.cost = 10.0 * (s[0] * s[0] + s[1] * s[1]);
        e.gradient.copy_from_slice(&[20.0 * s[0], 20.0 * s[1]]);
        e.hessian
            .copy_from_slice(&[20.0 + 2.0 * mu[0], 0.0, 0.0, 20.0]);
        e.constraints[0] = s[0] * s[0] - 0.01;
        e.jacobian.copy_from_slice(&[2.0 * s[0], 0.0]);
        Ok(())
    }
}

/// A 3 → 16 → 16 → 2 network that is a pendulum-like increment plus seeded nonlinear
/// terms: `Δθ ≈ 0.1 ω`, `Δω ≈ 0.2 u − 0.05 θ` through three near-linear units, the other
/// units random (a random network alone drifts where no action can hold it).
fn pendulum_like(activation: Activation, seed: u64) -> HostMlp {
    let mut rng = suffice::rng::Rng::seed_from(seed);
    let mut r = |s: f64| rng.uniform(-s, s);
    let mut w1: Vec<f64> = (0..48).map(|_| r(0.3)).collect();
    for i in 0..3 {
        for j in 0..3 {
            w1[i * 3 + j] = if i == j { 0.5 } else { 0.0 };
        }
    }
    let mut w2: Vec<f64> = (0..256).map(|_| r(0.05)).collect();
    for i in 0..3 {
        w2[i * 16 + i] = 1.0;
    }
    let mut w3: Vec<f64> = (0..32).map(|_| r(0.01)).collect();
    w3[1] = 0.2;
    w3[16 + 2] = 0.4;
    w3[16] = -0.1;
    let layers = vec![
        HostLayer {
            weight: w1,
            bias: (0..16).map(|_| r(0.05)).collect(),
            n_in: 3,
            n_out: 16,
        },
        HostLayer {
            weight: w2,
            bias: (0..16).map(|_| r(0.05)).collect(),
            n_in: 16,
            n_out: 16,
        },
        HostLayer {
            weight: w3,
            bias: vec![0.0; 2],
            n_in: 16,
            n_out: 2,
        },
    ];
    // The three carrying units pass both signs alike.
    let slopes = match activation {
        Activation::Prelu => vec![(0..16).map(|i| if i < 3 { 1.0 } else { 0.25 }).collect(); 2],
        _ => Vec::new(),
    };
    HostMlp::from_weights(&layers, &slopes, activation).unwrap()
}

fn swing(activation: Activation) -> Swing {
    Swing {
        model: SwingModel::Jet(JetDynamics::increment(JetMlp::from_host(&pendulum_like(
            activation, 7,
        )))),
    }
}

fn swing_policy() -> SqpPolicy {
    SqpPolicy::new(
        SqpConfig {
            lower: vec![-1.0],
            upper: vec![1.0],
            ..SqpConfig::default()
        },
        20,
    )
    .unwrap()
}

#[test]
fn a_network_problem_converges_and_warm_starts_take_fewer_iterations() {
    for activation in [Activation::Tanh, Activation::Prelu] {
        let mut problem = swing(activation);
        let mut policy = swing_policy();
        let mut state = [0.8, 0.0];
        let mut first = 0;
        let mut later = Vec::new();
        for k in 0..5 {
            let d = policy.decide(&mut problem, &state, None).unwrap();
            assert_eq!(
                d.status.outcome,
                Outcome::Converged,
                "{activation:?} decision {k}: {:?}",
                d.status
            );
            assert!(d.status.kkt.max() <= 1e-6);
            assert!(d.action[0].abs() <= 1.0);
            if k == 0 {
                first = d.iterations;
            } else {
                later.push(d.iterations);
            }
            // Move on through the model itself: the warm start is then nearly right.
            let (mut next, mut jac) = ([0.0; 2], [0.0; 6]);
            problem
                .linearize(0, &state, &d.action, &mut next, &mut jac)
                .unwrap();
            state = next;
        }
        let worst = later.iter().copied().max().unwrap();
        assert!(
            worst <= first,
            "{activation:?}: first {first}, then {later:?}"
        );
    }
}

/// The pendulum-like network as a plain candle model (linear layers and tanh), f64.
struct CandleNet(Vec<candle_nn::Linear>);

impl candle_core::Module for CandleNet {
    fn forward(&self, x: &candle_core::Tensor) -> candle_core::Result<candle_core::Tensor> {
        let mut h = x.clone();
        for (k, l) in self.0.iter().enumerate() {
            h = l.forward(&h)?;
            if k + 1 < self.0.len() {
                h = h.tanh()?;
            }
        }
        Ok(h)
    }
}

/// Any candle model through autograd (Gauss–Newton, no curvature) reaches the same
/// solution as the host network with its exact curvature.
#[test]
fn a_candle_model_through_autograd_reaches_the_host_networks_solution() {
    use candle_core::{Device, Tensor};
    let host = pendulum_like(Activation::Tanh, 7);
    let (layers, _) = host.weights();
    let linears = layers
        .iter()
        .map(|l| {
            let w: Vec<f64> = l.weight.iter().map(|&v| f64::from(v)).collect();
            let b: Vec<f64> = l.bias.iter().map(|&v| f64::from(v)).collect();
            candle_nn::Linear::new(
                Tensor::from_vec(w, (l.n_out, l.n_in), &Device::Cpu).unwrap(),
                Some(Tensor::from_vec(b, l.n_out, &Device::Cpu).unwrap()),
            )
        })
        .collect();
    let mut through_candle = Swing {
        model: SwingModel::Candle(ModuleDynamics::increment(
            CandleNet(linears),
            &Device::Cpu,
            candle_core::DType::F64,
        )),
    };
    let mut on_host = swing(Activation::Tanh);
    let s0 = [0.8, 0.0];
    let a = swing_policy().decide(&mut on_host, &s0, None).unwrap();
    let b = swing_policy()
        .decide(&mut through_candle, &s0, None)
        .unwrap();
    assert!(
        a.status.converged() && b.status.converged(),
        "{:?} {:?}",
        a.status,
        b.status
    );
    let gap = a
        .plan
        .iter()
        .zip(&b.plan)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    // Both within 1e-6 of stationarity; the action weight 0.01 makes the cost flat in the
    // plan (curvature 0.02), so plans within 1e-6 / 0.02 of each other are both solved.
    assert!(gap < 1e-4, "max plan difference {gap:e}");
    assert!((a.cost - b.cost).abs() <= 1e-9 * a.cost.abs().max(1.0));
    // Exact curvature converges in fewer iterations than Gauss–Newton.
    assert!(
        a.iterations <= b.iterations,
        "{} vs {}",
        a.iterations,
        b.iterations
    );
}

/// The reference optimum of a nonlinear network problem: a long run of Algorithm 2 on
/// the same model, stopped when its own KKT residual is within 1e-6. The second-order
/// solver's cost is the same to 1e-6 (relative), in a few iterations instead of hundreds.
#[test]
fn a_network_problem_reaches_the_cost_of_a_long_kkt_checked_algorithm2_run() {
    use suffice::control::{ActionStep, ControlConfig, HorizonPolicy};
    let s0 = [0.8, 0.0];
    let d = swing_policy()
        .decide(&mut swing(Activation::Tanh), &s0, None)
        .unwrap();
    assert!(d.status.converged(), "{:?}", d.status);
    // The same problem: Algorithm 2 reads its Jacobians' products.
    let mut first = swing(Activation::Tanh);
    let mut long = HorizonPolicy::new(
        ControlConfig {
            step: ActionStep::Adam { lr: 0.05 },
            dual_lr: 0.5,
            iterations: 30_000,
            stop_when_solved: true,
            lower: vec![-1.0],
            upper: vec![1.0],
            ..ControlConfig::default()
        },
        20,
    )
    .unwrap();
    let reference = long.decide(&mut first, &s0, None).unwrap();
    assert!(reference.status.converged(), "{:?}", reference.status);
    let rel = (d.cost - reference.cost).abs() / reference.cost.abs();
    assert!(
        rel <= 1e-6,
        "SQP {} against {} (relative {rel:e})",
        d.cost,
        reference.cost
    );
    assert!(
        d.iterations * 20 < reference.iterations,
        "{} vs {}",
        d.iterations,
        reference.iterations
    );
}

/// [`Lq`] without its state constraint and with no bounds: nothing to be active, the
/// optimum is one linear solve, and one SQP iteration reaches it.
struct LqFree;

impl HostHorizonProblem for LqFree {
    fn state_dim(&self) -> usize {
        4
    }
    fn stage_constraints(&self) -> usize {
        0
    }
    fn final_constraints(&self) -> usize {
        0
    }
    fn linearize(
        &mut self,
        t: usize,
        s: &[f64],
        u: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        Lq.linearize(t, s, u, next, jac)
    }
    fn stage(
        &mut self,
        t: usize,
        s: &[f64],
        u: &[f64],
        _: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        let mut full = Expansion {
            gradient: vec![0.0; 6],
            hessian: vec![0.0; 36],
            constraints: vec![0.0; 1],
            jacobian: vec![0.0; 6],
            ..Expansion::default()
        };
        Lq.stage(t, s, u, &[0.0], &mut full)?;
        e.cost = full.cost;
        e.gradient.copy_from_slice(&full.gradient);
        e.hessian.copy_from_slice(&full.hessian);
        Ok(())
    }
    fn terminal(&mut self, s: &[f64], _: &[f64], e: &mut Expansion) -> Result<()> {
        let mut full = Expansion {
            gradient: vec![0.0; 4],
            hessian: vec![0.0; 16],
            constraints: vec![0.0; 1],
            jacobian: vec![0.0; 4],
            ..Expansion::default()
        };
        Lq.terminal(s, &[0.0], &mut full)?;
        e.cost = full.cost;
        e.gradient.copy_from_slice(&full.gradient);
        e.hessian.copy_from_slice(&full.hessian);
        Ok(())
    }
}

#[test]
fn an_unconstrained_unbounded_lq_problem_is_one_newton_step() {
    let horizon = 10;
    let s0 = [0.3, -0.2, 0.1, 0.0];
    let mut policy = SqpPolicy::new(
        SqpConfig {
            lower: vec![f64::NEG_INFINITY; 2],
            upper: vec![f64::INFINITY; 2],
            ..SqpConfig::default()
        },
        horizon,
    )
    .unwrap();
    let d = policy.decide(&mut LqFree, &s0, None).unwrap();
    assert!(d.status.converged(), "{:?}", d.status);
    assert_eq!(d.iterations, 1);
    assert!(d.lambda.is_empty() && d.constraints.is_empty());
    let (h, q, _, _) = condensed(&s0, horizon);
    let exact = h.lu().solve(&(-q)).unwrap();
    let gap = (DVector::from_column_slice(&d.plan) - exact).amax();
    assert!(gap < 1e-9, "{gap:e}");
}
