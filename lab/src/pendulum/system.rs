//! The pendulum: the real one (viscous and Coulomb joint friction, a torque limit),
//! integrated finely, and the faulty analytic model its data are collected with.

/// Control interval, s.
pub const DT: f64 = 0.05;
/// Torque limit, N·m: below `m g l` (9.81), so the pendulum cannot be held far from upright.
pub const U_MAX: f64 = 3.0;
const G: f64 = 9.81;
/// The speed over which Coulomb friction turns on (a smooth sign).
const STICTION: f64 = 0.05;

/// A point mass on a massless rod; `θ` from upright, `ω = θ̇`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pendulum {
    /// Mass at the rod's end, kg.
    pub mass: f64,
    /// Rod length, m.
    pub length: f64,
    /// Viscous friction, N·m·s.
    pub viscous: f64,
    /// Coulomb friction, N·m.
    pub coulomb: f64,
}

impl Pendulum {
    /// The simulated system.
    pub fn real() -> Self {
        Pendulum {
            mass: 1.0,
            length: 1.0,
            viscous: 0.1,
            coulomb: 0.3,
        }
    }

    /// What the analytic model believes: no friction and the mass 30 % high.
    pub fn faulty() -> Self {
        Pendulum {
            mass: 1.3,
            length: 1.0,
            viscous: 0.0,
            coulomb: 0.0,
        }
    }

    fn inertia(&self) -> f64 {
        self.mass * self.length * self.length
    }

    fn accel(&self, th: f64, om: f64, u: f64) -> f64 {
        let friction = self.viscous * om + self.coulomb * (om / STICTION).tanh();
        (self.mass * G * self.length * th.sin() - friction + u) / self.inertia()
    }

    /// The state one control interval on under torque `u` (clamped to the limit): RK4 in
    /// 20 substeps, fine enough that halving them changes the state by less than 1e-9.
    pub fn step(&self, s: [f64; 2], u: f64) -> [f64; 2] {
        let u = u.clamp(-U_MAX, U_MAX);
        let h = DT / 20.0;
        let f = |x: [f64; 2]| [x[1], self.accel(x[0], x[1], u)];
        let mut x = s;
        for _ in 0..20 {
            let k1 = f(x);
            let k2 = f([x[0] + 0.5 * h * k1[0], x[1] + 0.5 * h * k1[1]]);
            let k3 = f([x[0] + 0.5 * h * k2[0], x[1] + 0.5 * h * k2[1]]);
            let k4 = f([x[0] + h * k3[0], x[1] + h * k3[1]]);
            for i in 0..2 {
                x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        x
    }

    /// The analytic model's one-interval prediction (semi-implicit Euler) and its
    /// Jacobians `(∂s'/∂s, ∂s'/∂u)`, for the controller that collects data.
    pub fn euler(&self, s: [f64; 2], u: f64) -> ([f64; 2], [[f64; 2]; 2], [f64; 2]) {
        let (th, om) = (s[0], s[1]);
        let i = self.inertia();
        let om2 = om + DT * self.accel(th, om, u);
        let d_th = DT * self.mass * G * self.length * th.cos() / i;
        let sech2 = 1.0 - (om / STICTION).tanh().powi(2);
        let d_om = 1.0 - DT * (self.viscous + self.coulomb * sech2 / STICTION) / i;
        let d_u = DT / i;
        let next = [th + DT * om2, om2];
        let js = [[1.0 + DT * d_th, DT * d_om], [d_th, d_om]];
        (next, js, [DT * d_u, d_u])
    }
}
