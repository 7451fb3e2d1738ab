//! Dual update rules: how the multipliers `λ` follow the constraint slacks.
//!
//! Every rule sees the slacks `g_i = E[h_i · I_Ki] − ε_i` of one step and moves `λ`;
//! the solver then projects each inequality's `λ` onto `λ ≥ 0` (an equality's stays
//! free), whatever the rule did. A rule may also change the term it adds to the primal
//! loss ([`DualRule::penalty`]).

use crate::error::{Error, Result};
use crate::problem::Sense;
use candle_core::Tensor;
use serde::{Deserialize, Serialize};

/// A rule for the dual (multiplier) update.
pub trait DualRule: Send {
    /// Name for reports.
    fn name(&self) -> &'static str;

    /// The term the constraints add to the primal loss (a scalar tensor), given their
    /// multipliers, their slacks `g` (a `(k,)` tensor) and their senses. The plain
    /// Lagrangian's `Σ λ_i g_i` by default: one product, however many constraints.
    fn penalty(&self, lambda: &[f64], slack: &Tensor, senses: &[Sense]) -> Result<Tensor> {
        let _ = senses;
        Ok(slack.mul(&multipliers(lambda, slack)?)?.sum_all()?)
    }

    /// Whether the rule can move the multiplier of a constraint of this sense (all rules
    /// take inequalities).
    fn supports(&self, sense: Sense) -> bool {
        let _ = sense;
        true
    }

    /// Moves the multipliers given this step's slacks (`lambda.len() == slack.len()`);
    /// the solver projects them afterwards.
    fn update(&mut self, lambda: &mut [f64], slack: &[f64]);

    /// Whether the rule measures violations in units of ε, and so needs every ε > 0.
    fn in_units_of_epsilon(&self) -> bool {
        false
    }

    /// [`DualRule::update`] given the tolerances `eps` the slacks are measured from (the
    /// solver calls this one); rules that work in units of ε read them, the others
    /// ignore them.
    fn update_with_tolerances(&mut self, lambda: &mut [f64], slack: &[f64], eps: &[f64]) {
        let _ = eps;
        self.update(lambda, slack);
    }

    /// The rule's internal state (for checkpoints); empty when it has none.
    fn state(&self) -> Vec<f64> {
        Vec::new()
    }

    /// Restores what [`DualRule::state`] returned.
    fn set_state(&mut self, _state: &[f64]) -> Result<()> {
        Ok(())
    }

    /// How much each tolerance was relaxed, for rules that relax them.
    fn relaxation(&self) -> Option<Vec<f64>> {
        None
    }
}

/// `λ` as a tensor beside `slack` (its dtype and device).
pub(crate) fn multipliers(lambda: &[f64], slack: &Tensor) -> Result<Tensor> {
    crate::transfer::from_host(lambda, lambda.len(), slack)
}

/// Projected gradient ascent, the paper's Algorithm 1: `λ ← [λ + η g]_+` (no
/// projection for an equality).
#[derive(Clone, Debug)]
pub struct GradientAscent {
    /// Step size `η`.
    pub lr: f64,
}

impl DualRule for GradientAscent {
    fn name(&self) -> &'static str {
        "gradient_ascent"
    }
    fn update(&mut self, lambda: &mut [f64], slack: &[f64]) {
        for (l, g) in lambda.iter_mut().zip(slack) {
            *l += self.lr * g;
        }
    }
}

/// Gradient ascent in units of ε: `λ ← [λ + η · clip(g / ε, −1, 1)]_+`. The step no
/// longer depends on the scale of `h`, and a start far above ε moves `λ` by at most `η`
/// a step, as far as a constraint met with room to spare moves it down; plain ascent
/// instead grows `λ` by `η · h` while `h ≫ ε` and lowers it by at most `η · ε`
/// (`docs/cartpole.md`). Inequalities with ε > 0 only; called without tolerances
/// ([`DualRule::update`]) it takes ε = 1.
///
/// ```
/// use suffice::solver::{DualRule, RelativeAscent};
/// let mut rule = RelativeAscent { lr: 0.1 };
/// let mut lambda = [1.0, 1.0];
/// // Slacks g = h − ε: one constraint 1000 × its ε = 1e-3 above it, one met with room.
/// rule.update_with_tolerances(&mut lambda, &[1.0, -5e-4], &[1e-3, 1e-3]);
/// assert_eq!(lambda, [1.1, 0.95]); // clipped to +η, and −η · 0.5
/// ```
#[derive(Clone, Debug)]
pub struct RelativeAscent {
    /// Step size `η`, in units of λ per step.
    pub lr: f64,
}

impl RelativeAscent {
    fn step(&self, g: f64, eps: f64) -> f64 {
        self.lr * (g / eps).clamp(-1.0, 1.0)
    }
}

impl DualRule for RelativeAscent {
    fn name(&self) -> &'static str {
        "relative"
    }
    fn supports(&self, sense: Sense) -> bool {
        sense == Sense::AtMost
    }
    fn in_units_of_epsilon(&self) -> bool {
        true
    }
    fn update(&mut self, lambda: &mut [f64], slack: &[f64]) {
        for (l, g) in lambda.iter_mut().zip(slack) {
            *l += self.step(*g, 1.0);
        }
    }
    fn update_with_tolerances(&mut self, lambda: &mut [f64], slack: &[f64], eps: &[f64]) {
        for ((l, g), e) in lambda.iter_mut().zip(slack).zip(eps) {
            // ε ≤ 0 is refused at the solver's `init`; 1 keeps a stray one finite.
            let e = if *e > 0.0 { *e } else { 1.0 };
            *l += self.step(*g, e);
        }
    }
}

/// The augmented Lagrangian with penalty `ρ`.
///
/// For an inequality the primal loss gets `ψ(λ, g) = ([λ + ρ g]_+² − λ²) / (2ρ)` instead
/// of `λ g` (equal to `λ g + ρ g²/2` where `λ + ρ g ≥ 0`); for an equality
/// `λ g + ρ g²/2`. Then `λ ← λ + ρ g`, projected for inequalities.
#[derive(Clone, Debug)]
pub struct AugmentedLagrangian {
    /// Penalty and dual step `ρ`.
    pub rho: f64,
}

impl DualRule for AugmentedLagrangian {
    fn name(&self) -> &'static str {
        "augmented_lagrangian"
    }
    fn penalty(&self, lambda: &[f64], slack: &Tensor, senses: &[Sense]) -> Result<Tensor> {
        let r = self.rho;
        let l = multipliers(lambda, slack)?;
        let shifted = (slack.affine(r, 0.0)? + &l)?;
        // Inequalities clip λ + ρg at 0; equalities keep it whole.
        let equal: Vec<f64> = senses
            .iter()
            .map(|s| f64::from(u8::from(*s == Sense::Equal)))
            .collect();
        let keep = multipliers(&equal, slack)?;
        let shifted = (shifted.relu()? + shifted.minimum(0.0)?.mul(&keep)?)?;
        let constant: f64 = lambda.iter().map(|l| 0.5 * l * l / r).sum();
        Ok(shifted.sqr()?.sum_all()?.affine(0.5 / r, -constant)?)
    }
    fn update(&mut self, lambda: &mut [f64], slack: &[f64]) {
        for (l, g) in lambda.iter_mut().zip(slack) {
            *l += self.rho * g;
        }
    }
}

/// nuPI (Sohrabi et al., 2024): a PI controller on the slack with an EMA of the error.
///
/// `ξ_t = ν ξ_{t−1} + (1 − ν) e_t`, `λ ← [λ + η (K_i e_t + K_p (ξ_t − ξ_{t−1}))]_+`, with
/// `ξ_0 = 0`. With `K_p = 0` it is gradient ascent with step `η K_i`.
#[derive(Clone, Debug)]
pub struct NuPi {
    /// Step size `η`.
    pub lr: f64,
    /// Integral gain `K_i`.
    pub ki: f64,
    /// Proportional gain `K_p`.
    pub kp: f64,
    /// EMA coefficient `ν ∈ [0, 1)`.
    pub nu: f64,
    xi: Vec<f64>,
}

impl NuPi {
    /// A nuPI rule with its EMA at zero.
    pub fn new(lr: f64, ki: f64, kp: f64, nu: f64) -> Self {
        NuPi {
            lr,
            ki,
            kp,
            nu,
            xi: Vec::new(),
        }
    }
}

impl DualRule for NuPi {
    fn name(&self) -> &'static str {
        "nu_pi"
    }
    fn update(&mut self, lambda: &mut [f64], slack: &[f64]) {
        self.xi.resize(slack.len(), 0.0);
        for ((l, e), xi) in lambda.iter_mut().zip(slack).zip(self.xi.iter_mut()) {
            let prev = *xi;
            *xi = self.nu * prev + (1.0 - self.nu) * e;
            *l += self.lr * (self.ki * e + self.kp * (*xi - prev));
        }
    }
    fn state(&self) -> Vec<f64> {
        self.xi.clone()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<()> {
        if let Some(v) = state.iter().find(|v| !v.is_finite()) {
            return Err(Error::invalid(
                "rule",
                format!("nuPI state {v} is not finite"),
            ));
        }
        self.xi = state.to_vec();
        Ok(())
    }
}

/// The cost of relaxing a tolerance by `u` in [`Resilient`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum RelaxationCost {
    /// `(α/2) u²`, so `h′(u) = α u`.
    Quadratic {
        /// Price α > 0.
        alpha: f64,
    },
    /// α times the Huber function of `u` with threshold δ: quadratic up to δ, linear beyond,
    /// so large relaxations cost no more than linearly.
    Huber {
        /// Price α > 0.
        alpha: f64,
        /// Threshold δ > 0.
        delta: f64,
    },
}

impl RelaxationCost {
    fn derivative(&self, u: f64) -> f64 {
        match *self {
            RelaxationCost::Quadratic { alpha } => alpha * u,
            RelaxationCost::Huber { alpha, delta } => alpha * u.min(delta),
        }
    }
}

/// Resilient constrained learning (Hounie, Ribeiro, Chamon, 2023): each tolerance gets a
/// slack `u_i ≥ 0` with a cost `h(u_i)`, optimised with `θ` and `λ`:
/// `λ ← [λ + η_λ (g − u)]_+`, `u ← [u − η_u (h′(u) − λ)]_+`, so that at equilibrium
/// `h′(u*) = λ*`. The final `u` says by how much each ε had to give.
#[derive(Clone, Debug)]
pub struct Resilient {
    /// Dual step `η_λ`.
    pub lr: f64,
    /// Slack step `η_u`.
    pub lr_u: f64,
    /// The relaxation's cost.
    pub cost: RelaxationCost,
    u: Vec<f64>,
}

impl Resilient {
    /// A resilient rule with its slacks at zero.
    pub fn new(lr: f64, lr_u: f64, cost: RelaxationCost) -> Self {
        Resilient {
            lr,
            lr_u,
            cost,
            u: Vec::new(),
        }
    }
}

impl DualRule for Resilient {
    fn name(&self) -> &'static str {
        "resilient"
    }
    /// A relaxed equality has no meaning here: the slack `u ≥ 0` loosens `≤ ε` only.
    fn supports(&self, sense: Sense) -> bool {
        sense == Sense::AtMost
    }
    fn update(&mut self, lambda: &mut [f64], slack: &[f64]) {
        self.u.resize(slack.len(), 0.0);
        for ((l, g), u) in lambda.iter_mut().zip(slack).zip(self.u.iter_mut()) {
            let (l0, u0) = (*l, *u);
            *l = l0 + self.lr * (g - u0);
            *u = (u0 - self.lr_u * (self.cost.derivative(u0) - l0)).max(0.0);
        }
    }
    fn state(&self) -> Vec<f64> {
        self.u.clone()
    }
    fn set_state(&mut self, state: &[f64]) -> Result<()> {
        if let Some(v) = state.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            return Err(Error::invalid(
                "rule",
                format!("relaxation {v} is not finite and ≥ 0"),
            ));
        }
        self.u = state.to_vec();
        Ok(())
    }
    fn relaxation(&self) -> Option<Vec<f64>> {
        Some(self.u.clone())
    }
}

/// A dual rule as configuration (the TOML form); [`DualConfig::build`] validates it.
///
/// ```
/// use suffice::solver::DualConfig;
/// let rule = DualConfig::NuPi { lr: 0.1, ki: 1.0, kp: 0.0, nu: 0.0 }.build()?;
/// let mut lambda = vec![0.5, 0.0];
/// let mut rule = rule;
/// rule.update(&mut lambda, &[1.0, -1.0]); // with K_p = 0 it is gradient ascent
/// assert_eq!(lambda, [0.6, -0.1]); // the solver projects the inequalities afterwards
/// assert!(DualConfig::AugmentedLagrangian { rho: -1.0 }.build().is_err());
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DualConfig {
    /// [`GradientAscent`].
    GradientAscent {
        /// Step size.
        lr: f64,
    },
    /// [`RelativeAscent`].
    Relative {
        /// Step size.
        lr: f64,
    },
    /// [`AugmentedLagrangian`].
    AugmentedLagrangian {
        /// Penalty.
        rho: f64,
    },
    /// [`NuPi`].
    NuPi {
        /// Step size.
        lr: f64,
        /// Integral gain.
        #[serde(default = "one")]
        ki: f64,
        /// Proportional gain.
        #[serde(default)]
        kp: f64,
        /// EMA coefficient.
        #[serde(default)]
        nu: f64,
    },
    /// [`Resilient`].
    Resilient {
        /// Dual step.
        lr: f64,
        /// Slack step.
        lr_u: f64,
        /// The relaxation's cost.
        cost: RelaxationCost,
    },
}

fn one() -> f64 {
    1.0
}

fn check(name: &str, v: f64, lo_inclusive: bool) -> Result<()> {
    let ok = v.is_finite() && (v > 0.0 || (lo_inclusive && v == 0.0));
    if ok {
        Ok(())
    } else {
        let want = if lo_inclusive { "≥ 0" } else { "> 0" };
        Err(Error::invalid(
            name,
            format!("must be finite and {want}, got {v}"),
        ))
    }
}

impl DualConfig {
    /// The rule, after checking its parameters. A dual step of 0 is allowed: it keeps `λ`
    /// fixed, which evaluates the dual function at `λ_0`.
    pub fn build(&self) -> Result<Box<dyn DualRule>> {
        Ok(match *self {
            DualConfig::GradientAscent { lr } => {
                check("dual.lr", lr, true)?;
                Box::new(GradientAscent { lr })
            }
            DualConfig::Relative { lr } => {
                check("dual.lr", lr, true)?;
                Box::new(RelativeAscent { lr })
            }
            DualConfig::AugmentedLagrangian { rho } => {
                check("dual.rho", rho, false)?;
                Box::new(AugmentedLagrangian { rho })
            }
            DualConfig::NuPi { lr, ki, kp, nu } => {
                check("dual.lr", lr, true)?;
                check("dual.ki", ki, true)?;
                check("dual.kp", kp, true)?;
                if !(0.0..1.0).contains(&nu) {
                    return Err(Error::invalid(
                        "dual.nu",
                        format!("must be in [0, 1), got {nu}"),
                    ));
                }
                Box::new(NuPi::new(lr, ki, kp, nu))
            }
            DualConfig::Resilient { lr, lr_u, cost } => {
                check("dual.lr", lr, true)?;
                check("dual.lr_u", lr_u, false)?;
                match cost {
                    RelaxationCost::Quadratic { alpha } => check("dual.cost.alpha", alpha, false)?,
                    RelaxationCost::Huber { alpha, delta } => {
                        check("dual.cost.alpha", alpha, false)?;
                        check("dual.cost.delta", delta, false)?;
                    }
                }
                Box::new(Resilient::new(lr, lr_u, cost))
            }
        })
    }
}

impl Default for DualConfig {
    fn default() -> Self {
        DualConfig::GradientAscent { lr: 0.01 }
    }
}
