//! The controller's problem over a horizon: bring the pendulum upright and hold it,
//! `c_s = θ² + 0.1 ω² + 0.01 u²`, `c_f = 10 (θ² + ω²)`, the speed bounded on the way
//! (`ω² ≤ 4`) and the final angle within 0.05 rad (`θ² ≤ 0.0025`), through either model.

use super::system::Pendulum;
use suffice::Result;
use suffice::control::{
    ActionStep, ControlConfig, Expansion, HorizonPolicy, HostHorizonProblem, JetDynamics,
    MlpDynamics, SqpConfig, SqpPolicy, jacobian_product,
};
use suffice::model::{HostMlp, JetMlp};

/// The model a controller plans with.
pub enum Model {
    /// The faulty analytic model.
    Analytic(Pendulum),
    /// A learned network predicting the change of state: its `f32` host path for
    /// Algorithm 2's products, its `f64` jet for the second-order solver.
    Learned(Box<MlpDynamics>, Box<JetDynamics>),
}

impl Model {
    /// The analytic model `p`.
    pub fn analytic(p: Pendulum) -> Self {
        Model::Analytic(p)
    }

    /// A network trained on increments.
    pub fn learned(net: &HostMlp) -> Self {
        Model::Learned(
            Box::new(MlpDynamics::increment(net.clone())),
            Box::new(JetDynamics::increment(JetMlp::from_host(net))),
        )
    }

    /// The same, the second-order solver planning through a copy whose PReLU kinks are
    /// rounded over `tau` ([`JetMlp::smoothed`]).
    pub fn learned_smoothed(net: &HostMlp, tau: f64) -> Result<Self> {
        Ok(Model::Learned(
            Box::new(MlpDynamics::increment(net.clone())),
            Box::new(JetDynamics::increment(
                JetMlp::from_host(net).smoothed(tau)?,
            )),
        ))
    }
}

/// The horizon problem through `model`.
pub struct Balance {
    /// What it plans with.
    pub model: Model,
}

/// Algorithm 2 takes the network's vector–Jacobian products (one backward pass per step)
/// instead of its Jacobian; the analytic model and SQP read the Jacobian. The analytic
/// model is Gauss–Newton (no curvature), a network gives its own.
impl HostHorizonProblem for Balance {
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
            Model::Learned(_, m) => m.linearize(t, s, a, next, jac),
            Model::Analytic(p) => {
                let (n, js, ju) = p.euler([s[0], s[1]], a[0]);
                next.copy_from_slice(&n);
                jac.copy_from_slice(&[js[0][0], js[0][1], ju[0], js[1][0], js[1][1], ju[1]]);
                Ok(())
            }
        }
    }
    fn curvature(&mut self, t: usize, p: &[f64], hess: &mut [f64]) -> Result<()> {
        match &mut self.model {
            Model::Learned(_, m) => m.curvature(t, p, hess),
            Model::Analytic(_) => Ok(()),
        }
    }
    fn step(
        &mut self,
        t: usize,
        s: &[f64],
        a: &[f64],
        next: &mut [f64],
        jac: &mut Vec<f64>,
    ) -> Result<()> {
        match &mut self.model {
            Model::Learned(m, _) => m.step(t, s, a, next),
            Model::Analytic(_) => {
                jac.resize(6, 0.0);
                self.linearize(t, s, a, next, jac)
            }
        }
    }
    fn step_vjp(
        &mut self,
        t: usize,
        p: &[f64],
        jac: &[f64],
        gs: &mut [f64],
        ga: &mut [f64],
    ) -> Result<()> {
        match &mut self.model {
            Model::Learned(m, _) => m.vjp(t, p, gs, ga),
            Model::Analytic(_) => jacobian_product(p, jac, gs, ga),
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
        let (th, om, u) = (s[0], s[1], a[0]);
        e.cost = th * th + 0.1 * om * om + 0.01 * u * u;
        e.gradient.copy_from_slice(&[2.0 * th, 0.2 * om, 0.02 * u]);
        e.hessian[0] = 2.0;
        e.hessian[4] = 0.2 + 2.0 * l[0];
        e.hessian[8] = 0.02;
        e.constraints[0] = om * om - 4.0;
        e.jacobian.copy_from_slice(&[0.0, 2.0 * om, 0.0]);
        Ok(())
    }
    fn terminal(&mut self, s: &[f64], mu: &[f64], e: &mut Expansion) -> Result<()> {
        let (th, om) = (s[0], s[1]);
        e.cost = 10.0 * (th * th + om * om);
        e.gradient.copy_from_slice(&[20.0 * th, 20.0 * om]);
        e.hessian
            .copy_from_slice(&[20.0 + 2.0 * mu[0], 0.0, 0.0, 20.0]);
        e.constraints[0] = th * th - 0.0025;
        e.jacobian.copy_from_slice(&[2.0 * th, 0.0]);
        Ok(())
    }
}

/// The second-order controller: the same horizon and torque limit, solved by SQP to a
/// KKT residual of 1e-6.
pub fn sqp_policy() -> Result<SqpPolicy> {
    SqpPolicy::new(
        SqpConfig {
            lower: vec![-super::system::U_MAX],
            upper: vec![super::system::U_MAX],
            ..SqpConfig::default()
        },
        20,
    )
}

/// The controller: `T = 20` (1 s), 30 Adam iterations per decision, the torque limit.
pub fn policy() -> Result<HorizonPolicy> {
    HorizonPolicy::new(
        ControlConfig {
            step: ActionStep::Adam { lr: 0.3 },
            dual_lr: 0.5,
            iterations: 30,
            tol: 0.0,
            kkt_tol: 1e-6,
            stop_when_solved: false,
            lower: vec![-super::system::U_MAX],
            upper: vec![super::system::U_MAX],
        },
        20,
    )
}
