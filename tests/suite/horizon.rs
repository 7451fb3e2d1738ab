//! The horizon policy: the rolled-out gradient against finite differences, a linear system
//! with quadratic cost and box bounds against a QP solved here, host and autograd paths
//! against each other, and the receding-horizon warm start.

#![allow(clippy::unwrap_used)]
// The linear system reads as the matrices it is.
#![allow(clippy::needless_range_loop)]

use candle_core::{Device, Tensor};
use candle_nn::{Module, VarMap};
use suffice::control::{
    ActionStep, ControlConfig, Expansion, HorizonPolicy, HorizonProblem, HostHorizonProblem,
    MlpDynamics, Policy, host_lagrangian,
};
use suffice::model::HostMlp;
use suffice::ops::matmul;
use suffice::prelude::*;

/// Tracking a reference through a network model: `c_s = |s − r|² + ρ|a|²`, `g_s = s_0 − 0.5`,
/// `c_f = |s|²`, `g_f = s_1 − 0.2`.
struct Tracking {
    model: MlpDynamics,
    reference: Vec<f64>,
    rho: f64,
}

/// The network's products for Algorithm 2 (one backward pass a step), its Jacobian by `n`
/// of them for anything else.
impl HostHorizonProblem for Tracking {
    fn state_dim(&self) -> usize {
        self.model.state_dim()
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
        self.model.linearize(t, s, a, next, jac)
    }
    fn step(
        &mut self,
        t: usize,
        s: &[f64],
        a: &[f64],
        next: &mut [f64],
        _: &mut Vec<f64>,
    ) -> Result<()> {
        self.model.step(t, s, a, next)
    }
    fn step_vjp(
        &mut self,
        t: usize,
        p: &[f64],
        _: &[f64],
        gs: &mut [f64],
        ga: &mut [f64],
    ) -> Result<()> {
        self.model.vjp(t, p, gs, ga)
    }
    fn stage(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        _: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        let (n, w) = (s.len(), s.len() + a.len());
        for (i, (x, r)) in s.iter().zip(&self.reference).enumerate() {
            e.cost += (x - r) * (x - r);
            e.gradient[i] = 2.0 * (x - r);
            e.hessian[i * w + i] = 2.0;
        }
        for (j, u) in a.iter().enumerate() {
            e.cost += self.rho * u * u;
            e.gradient[n + j] = 2.0 * self.rho * u;
            e.hessian[(n + j) * w + n + j] = 2.0 * self.rho;
        }
        e.constraints[0] = s[0] - 0.5;
        e.jacobian[0] = 1.0;
        Ok(())
    }
    fn terminal(&mut self, s: &[f64], _: &[f64], e: &mut Expansion) -> Result<()> {
        let n = s.len();
        e.constraints[0] = s[1] - 0.2;
        e.jacobian[1] = 1.0;
        for (i, x) in s.iter().enumerate() {
            e.gradient[i] = 2.0 * x;
            e.hessian[i * n + i] = 2.0;
        }
        e.cost = s.iter().map(|x| x * x).sum();
        Ok(())
    }
}

fn network(increment: bool) -> (Mlp, MlpDynamics) {
    let vm = VarMap::new();
    let cfg = MlpConfig {
        input: 5,
        hidden: vec![16, 16],
        output: 3,
        activation: Activation::Tanh,
    };
    let net = Mlp::seeded(&cfg, &vm, "net", 3, &Device::Cpu).unwrap();
    let host = HostMlp::from_mlp(&net).unwrap();
    let dynamics = if increment {
        MlpDynamics::increment(host)
    } else {
        MlpDynamics::next_state(host)
    };
    (net, dynamics)
}

fn tracking(increment: bool) -> (Mlp, Tracking) {
    let (net, model) = network(increment);
    let problem = Tracking {
        model,
        reference: vec![0.3, -0.2, 0.1],
        rho: 0.1,
    };
    (net, problem)
}

#[test]
fn the_rolled_out_gradient_matches_finite_differences() {
    for increment in [false, true] {
        let (_, mut p) = tracking(increment);
        let (big_t, d) = (6, 2);
        let mut rng = Rng::seed_from(1);
        let plan: Vec<f64> = (0..big_t * d).map(|_| rng.uniform(-0.5, 0.5)).collect();
        let lambda: Vec<f64> = (0..big_t + 1).map(|_| rng.uniform(0.0, 1.0)).collect();
        let s0 = [0.2, -0.1, 0.4];
        let lagrangian = |p: &mut Tracking, plan: &[f64]| {
            let (c, g, _) = host_lagrangian(p, &s0, big_t, plan, &lambda).unwrap();
            c + g.iter().zip(&lambda).map(|(g, l)| g * l).sum::<f64>()
        };
        let (_, _, grad) = host_lagrangian(&mut p, &s0, big_t, &plan, &lambda).unwrap();
        // The network runs in f32: central differences at a step where its rounding
        // stays below the tolerance.
        let h = 1e-3;
        for k in 0..plan.len() {
            let (mut up, mut down) = (plan.clone(), plan.clone());
            up[k] += h;
            down[k] -= h;
            let fd = (lagrangian(&mut p, &up) - lagrangian(&mut p, &down)) / (2.0 * h);
            assert!(
                (fd - grad[k]).abs() < 2e-3 * (1.0 + fd.abs()),
                "increment {increment}, component {k}: {fd} by differences, {} by the adjoint",
                grad[k]
            );
        }
    }
}

/// `s' = A s + B a` with `c_s = sᵀ Q s + r a²`, `c_f = sᵀ Q_f s`, no constraints.
struct Linear {
    a: [[f64; 2]; 2],
    b: [f64; 2],
    q: [f64; 2],
    qf: [f64; 2],
    r: f64,
}

/// The Jacobian `[A B]`: Algorithm 2's products are the trait's default ones.
impl HostHorizonProblem for Linear {
    fn state_dim(&self) -> usize {
        2
    }
    fn stage_constraints(&self) -> usize {
        0
    }
    fn final_constraints(&self) -> usize {
        0
    }
    fn linearize(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        next: &mut [f64],
        jac: &mut [f64],
    ) -> Result<()> {
        for i in 0..2 {
            next[i] = self.a[i][0] * s[0] + self.a[i][1] * s[1] + self.b[i] * a[0];
            jac[i * 3..(i + 1) * 3].copy_from_slice(&[self.a[i][0], self.a[i][1], self.b[i]]);
        }
        Ok(())
    }
    fn stage(
        &mut self,
        _: usize,
        s: &[f64],
        a: &[f64],
        _: &[f64],
        e: &mut Expansion,
    ) -> Result<()> {
        for i in 0..2 {
            e.gradient[i] = 2.0 * self.q[i] * s[i];
            e.hessian[i * 3 + i] = 2.0 * self.q[i];
        }
        e.gradient[2] = 2.0 * self.r * a[0];
        e.hessian[8] = 2.0 * self.r;
        e.cost = self.q[0] * s[0] * s[0] + self.q[1] * s[1] * s[1] + self.r * a[0] * a[0];
        Ok(())
    }
    fn terminal(&mut self, s: &[f64], _: &[f64], e: &mut Expansion) -> Result<()> {
        for i in 0..2 {
            e.gradient[i] = 2.0 * self.qf[i] * s[i];
            e.hessian[i * 2 + i] = 2.0 * self.qf[i];
        }
        e.cost = self.qf[0] * s[0] * s[0] + self.qf[1] * s[1] * s[1];
        Ok(())
    }
}

/// The same system on tensors.
impl HorizonProblem for Linear {
    fn stage_constraints(&self) -> usize {
        0
    }
    fn final_constraints(&self) -> usize {
        0
    }
    fn dynamics(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        let at = Tensor::new(
            &[
                [self.a[0][0] as f32, self.a[1][0] as f32],
                [self.a[0][1] as f32, self.a[1][1] as f32],
            ],
            s.device(),
        )?;
        let b = Tensor::new(&[[self.b[0] as f32, self.b[1] as f32]], s.device())?;
        // The crate's product: candle's reads /proc/cpuinfo on every call.
        Ok((matmul(s, &at)? + matmul(a, &b)?)?)
    }
    fn stage(&self, _: usize, s: &Tensor, a: &Tensor) -> Result<(Tensor, Tensor)> {
        let q = Tensor::new(&[[self.q[0] as f32, self.q[1] as f32]], s.device())?;
        let c = ((s.sqr()? * q)?.sum_all()? + (a.sqr()?.sum_all()? * self.r)?)?;
        Ok((c, Tensor::zeros(0, s.dtype(), s.device())?))
    }
    fn terminal(&self, s: &Tensor) -> Result<(Tensor, Tensor)> {
        let q = Tensor::new(&[[self.qf[0] as f32, self.qf[1] as f32]], s.device())?;
        Ok((
            (s.sqr()? * q)?.sum_all()?,
            Tensor::zeros(0, s.dtype(), s.device())?,
        ))
    }
}

fn linear() -> Linear {
    Linear {
        a: [[1.0, 0.1], [0.0, 1.0]],
        b: [0.005, 0.1],
        q: [1.0, 0.1],
        qf: [10.0, 1.0],
        r: 0.01,
    }
}

/// The condensed QP `min ½ xᵀ H x + fᵀ x` over `|x_t| ≤ u`, built from the system's
/// matrices and solved by projected gradient: independent of the policy's rollout.
fn box_qp_reference(sys: &Linear, s0: [f64; 2], big_t: usize, u: f64) -> Vec<f64> {
    use nalgebra::{DMatrix, DVector, Matrix2, Vector2};
    let a = Matrix2::new(sys.a[0][0], sys.a[0][1], sys.a[1][0], sys.a[1][1]);
    let b = Vector2::new(sys.b[0], sys.b[1]);
    // s_t = A^t s0 + Σ_{k<t} A^{t-1-k} B x_k: rows of S (2 per step) and the free part.
    let mut s_mat = DMatrix::<f64>::zeros(2 * (big_t + 1), big_t);
    let mut free = DVector::<f64>::zeros(2 * (big_t + 1));
    let mut pow = Matrix2::identity();
    let mut pows = vec![pow];
    for _ in 0..big_t {
        pow = a * pow;
        pows.push(pow);
    }
    for t in 0..=big_t {
        let f = pows[t] * Vector2::new(s0[0], s0[1]);
        free[2 * t] = f[0];
        free[2 * t + 1] = f[1];
        for k in 0..t {
            let col = pows[t - 1 - k] * b;
            s_mat[(2 * t, k)] = col[0];
            s_mat[(2 * t + 1, k)] = col[1];
        }
    }
    let mut w = DVector::<f64>::zeros(2 * (big_t + 1));
    for t in 0..=big_t {
        let q = if t == big_t { sys.qf } else { sys.q };
        w[2 * t] = q[0];
        w[2 * t + 1] = q[1];
    }
    let wm = DMatrix::from_diagonal(&w);
    let h = (s_mat.transpose() * &wm * &s_mat + DMatrix::identity(big_t, big_t) * sys.r) * 2.0;
    let f = s_mat.transpose() * &wm * &free * 2.0;
    let step = 1.0 / h.symmetric_eigenvalues().max();
    let mut x = DVector::<f64>::zeros(big_t);
    for _ in 0..5_000 {
        let g = &h * &x + &f;
        x = (&x - g * step).map(|v| v.clamp(-u, u));
    }
    // Then exactly: the free components solve H_FF x_F = −(f_F + H_FA x_A) on the active
    // set the iteration found, and the active ones must push outwards (KKT).
    let active: Vec<bool> = x.iter().map(|v| (v.abs() - u).abs() < 1e-9).collect();
    let free: Vec<usize> = (0..big_t).filter(|&i| !active[i]).collect();
    let hff = DMatrix::from_fn(free.len(), free.len(), |i, j| h[(free[i], free[j])]);
    let rhs = DVector::from_fn(free.len(), |i, _| {
        let k = free[i];
        -(f[k]
            + (0..big_t)
                .filter(|&j| active[j])
                .map(|j| h[(k, j)] * x[j])
                .sum::<f64>())
    });
    let xf = hff.lu().solve(&rhs).unwrap();
    for (i, &k) in free.iter().enumerate() {
        x[k] = xf[i];
        assert!(x[k].abs() < u, "a free component left the box");
    }
    let g = &h * &x + &f;
    for k in (0..big_t).filter(|&k| active[k]) {
        assert!(g[k] * x[k].signum() <= 1e-9, "not a KKT point at {k}");
    }
    x.iter().copied().collect()
}

fn linear_config(u: f64, iterations: usize) -> ControlConfig {
    ControlConfig {
        step: ActionStep::Gradient { lr: 0.5 },
        dual_lr: 0.0,
        iterations,
        tol: 0.0,
        kkt_tol: 1e-6,
        stop_when_solved: false,
        lower: vec![-u],
        upper: vec![u],
    }
}

#[test]
fn a_linear_quadratic_problem_with_box_bounds_meets_the_condensed_qp() {
    let (big_t, u, s0) = (8, 4.0, [1.0, 0.5]);
    let reference = box_qp_reference(&linear(), s0, big_t, u);
    // Some bounds bind: the box matters.
    assert!(reference.iter().any(|x| (x.abs() - u).abs() < 1e-9));
    assert!(
        reference.iter().any(|x| x.abs() < u - 1e-3),
        "{reference:?}"
    );
    let mut policy = HorizonPolicy::new(linear_config(u, 3_000), big_t).unwrap();
    let host = policy.decide(&mut linear(), &s0, None).unwrap();
    for (x, r) in host.plan.iter().zip(&reference) {
        assert!(
            (x - r).abs() < 1e-5,
            "host plan {:?} vs reference {reference:?}",
            host.plan
        );
    }
    assert_eq!(host.action, host.plan[..1]);
    // Through autograd (f32), from the same start: the same plan to f32 accuracy.
    let mut policy = HorizonPolicy::new(linear_config(u, 3_000), big_t).unwrap();
    let state = Tensor::new(&[[s0[0] as f32, s0[1] as f32]], &Device::Cpu).unwrap();
    let tensors = policy.decide_autograd(&linear(), &state, None).unwrap();
    for (x, r) in tensors.plan.iter().zip(&reference) {
        assert!(
            (x - r).abs() < 1e-3,
            "autograd plan {:?} vs reference {reference:?}",
            tensors.plan
        );
    }
}

/// The tracking problem on tensors, through the candle network the host copy came from.
struct TrackingTensors {
    net: Mlp,
}

impl HorizonProblem for TrackingTensors {
    fn stage_constraints(&self) -> usize {
        1
    }
    fn final_constraints(&self) -> usize {
        1
    }
    fn dynamics(&self, s: &Tensor, a: &Tensor) -> Result<Tensor> {
        Ok(self.net.forward(&Tensor::cat(&[s, a], 1)?)?)
    }
    fn stage(&self, _: usize, s: &Tensor, a: &Tensor) -> Result<(Tensor, Tensor)> {
        let r = Tensor::new(&[[0.3f32, -0.2, 0.1]], s.device())?;
        let c = (s.sub(&r)?.sqr()?.sum_all()? + (a.sqr()?.sum_all()? * 0.1)?)?;
        Ok((c, s.narrow(1, 0, 1)?.flatten_all()?.affine(1.0, -0.5)?))
    }
    fn terminal(&self, s: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((
            s.sqr()?.sum_all()?,
            s.narrow(1, 1, 1)?.flatten_all()?.affine(1.0, -0.2)?,
        ))
    }
}

fn tracking_config() -> ControlConfig {
    ControlConfig {
        step: ActionStep::Gradient { lr: 0.05 },
        dual_lr: 0.5,
        iterations: 40,
        tol: 0.0,
        kkt_tol: 1e-6,
        stop_when_solved: false,
        lower: vec![-1.0; 2],
        upper: vec![1.0; 2],
    }
}

#[test]
fn host_and_autograd_paths_take_the_same_iterates_on_a_network_model() {
    let (net, mut host_problem) = tracking(false);
    let s0 = [0.2f64, -0.1, 0.4];
    let mut a = HorizonPolicy::new(tracking_config(), 10).unwrap();
    let host = a.decide(&mut host_problem, &s0, None).unwrap();
    let mut b = HorizonPolicy::new(tracking_config(), 10).unwrap();
    let state = Tensor::new(&[[0.2f32, -0.1, 0.4]], &Device::Cpu).unwrap();
    let tensors = b
        .decide_autograd(&TrackingTensors { net }, &state, None)
        .unwrap();
    assert_eq!(host.iterations, 40);
    assert_eq!(host.lambda.len(), 11);
    for (x, y) in host
        .plan
        .iter()
        .zip(&tensors.plan)
        .chain(host.lambda.iter().zip(&tensors.lambda))
    {
        assert!((x - y).abs() < 1e-3, "host {x} vs autograd {y}");
    }
    assert!((host.cost - tensors.cost).abs() < 1e-3 * (1.0 + host.cost.abs()));
    // Some multipliers are active: the constraints shaped the plan.
    assert!(host.lambda.iter().any(|l| *l > 0.0));
}

#[test]
fn the_warm_start_is_the_last_plan_moved_one_step_on() {
    let (_, mut p) = tracking(true);
    let mut policy = HorizonPolicy::new(tracking_config(), 4).unwrap();
    assert!(policy.warm_start(1).is_none());
    let first = policy.decide(&mut p, &[0.2, -0.1, 0.4], None).unwrap();
    let (plan, lambda) = policy.warm_start(1).unwrap();
    let d = 2;
    assert_eq!(plan[..3 * d], first.plan[d..]);
    assert_eq!(plan[3 * d..], first.plan[3 * d..]);
    // Stage multipliers shift the same way; the final one stays.
    assert_eq!(lambda[..3], first.lambda[1..4]);
    assert_eq!(lambda[3], first.lambda[3]);
    assert_eq!(lambda[4], first.lambda[4]);
    // The next decision starts there: with no iterations to move, its plan is the shift.
    let mut still = HorizonPolicy::new(
        ControlConfig {
            step: ActionStep::Gradient { lr: 1e-12 },
            ..tracking_config()
        },
        4,
    )
    .unwrap();
    still
        .decide(&mut p, &[0.2, -0.1, 0.4], Some(&first.plan))
        .unwrap();
    let (shifted, _) = still.warm_start(1).unwrap();
    let next = still.decide(&mut p, &[0.0, 0.0, 0.0], None).unwrap();
    for (x, y) in next.plan.iter().zip(&shifted) {
        assert!((x - y).abs() < 1e-9);
    }
    policy.reset();
    assert!(policy.warm_start(1).is_none());
    // A guess of the wrong length is an error, not a panic.
    assert!(policy.decide(&mut p, &[0.0; 3], Some(&[0.0; 3])).is_err());
    assert!(policy.decide(&mut p, &[0.0; 2], None).is_err());
}
