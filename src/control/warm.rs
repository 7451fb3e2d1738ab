//! The receding-horizon warm start both horizon solvers share: the last plan and
//! multipliers moved one step on, or a caller's guess, or the middle of the bounds.

use crate::error::{Error, Result};

/// The last decision of a receding-horizon policy, for the next one's start.
#[derive(Clone, Debug)]
pub(super) struct Warm {
    pub(super) horizon: usize,
    pub(super) width: usize,
    last: Option<(Vec<f64>, Vec<f64>)>,
}

impl Warm {
    pub(super) fn new(horizon: usize, width: usize) -> Self {
        Warm {
            horizon,
            width,
            last: None,
        }
    }

    pub(super) fn reset(&mut self) {
        self.last = None;
    }

    pub(super) fn keep(&mut self, plan: &[f64], lambda: &[f64]) {
        self.last = Some((plan.to_vec(), lambda.to_vec()));
    }

    /// The last solution moved one step on, its last step repeated (the final
    /// multipliers kept). `None` before the first decision.
    pub(super) fn shifted(&self, stage_constraints: usize) -> Option<(Vec<f64>, Vec<f64>)> {
        let (plan, lambda) = self.last.as_ref()?;
        let (d, m) = (self.width, stage_constraints);
        let shift = |v: &[f64], w: usize, tail: usize| -> Vec<f64> {
            let steps = &v[..self.horizon * w];
            let mut out = steps[w.min(steps.len())..].to_vec();
            out.extend_from_slice(&steps[steps.len().saturating_sub(w)..]);
            out.extend_from_slice(&v[self.horizon * w..self.horizon * w + tail]);
            out
        };
        let finals = lambda.len().checked_sub(self.horizon * m)?;
        Some((shift(plan, d, 0), shift(lambda, m, finals)))
    }

    /// The plan a decision starts from and its multipliers, if any: `guess` (checked for
    /// its length) with the shifted multipliers, else the shifted plan, else the middle
    /// of the per-step bounds `(lower, upper)` (0 where one is infinite).
    pub(super) fn start(
        &self,
        guess: Option<&[f64]>,
        (m_s, m_f): (usize, usize),
        (lower, upper): (&[f64], &[f64]),
    ) -> Result<(Vec<f64>, Option<Vec<f64>>)> {
        let n = self.horizon * self.width;
        let warm = self
            .shifted(m_s)
            .filter(|(p, l)| p.len() == n && l.len() == self.horizon * m_s + m_f);
        match (guess, warm) {
            (Some(g), _) if g.len() != n => Err(Error::Shape {
                context: "horizon plan".into(),
                reason: format!(
                    "{} values for {} steps of {} actions",
                    g.len(),
                    self.horizon,
                    self.width
                ),
            }),
            (Some(g), w) => Ok((g.to_vec(), w.map(|(_, l)| l))),
            (None, Some((p, l))) => Ok((p, Some(l))),
            (None, None) => {
                let mid = |(l, u): (&f64, &f64)| match (l.is_finite(), u.is_finite()) {
                    (true, true) => 0.5 * (l + u),
                    _ => 0.0f64.clamp(*l, *u),
                };
                let step: Vec<f64> = lower.iter().zip(upper).map(mid).collect();
                Ok((step.repeat(n / step.len().max(1)), None))
            }
        }
    }
}

/// The state a horizon decision starts from: `n` finite values.
pub(super) fn check_state(state: &[f64], n: usize) -> Result<()> {
    if state.len() != n {
        return Err(Error::Shape {
            context: "horizon state".into(),
            reason: format!("{} values for a state of width {n}", state.len()),
        });
    }
    if let Some(i) = state.iter().position(|v| !v.is_finite()) {
        return Err(Error::invalid(
            format!("state[{i}]"),
            format!("the state to decide from must be finite, got {}", state[i]),
        ));
    }
    Ok(())
}
