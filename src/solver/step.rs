//! One iteration of Algorithm 1, in each update order.

use super::primal_dual::{PrimalDual, StepRecord, UpdateOrder};
use super::problem::StochasticProblem;
use crate::error::{Error, Result};
use crate::problem::Evaluation;
use candle_core::Tensor;

use crate::transfer::{from_host, to_host};
use candle_core::backprop::GradStore;

/// The gradients of `loss`, summed over the problem's ranks.
pub(super) fn gradients<P: StochasticProblem + ?Sized>(
    problem: &P,
    loss: &Tensor,
) -> Result<GradStore> {
    let mut grads = loss.backward()?;
    let group = problem.collective();
    if !group.is_single() {
        crate::collective::sum_gradients(group, &problem.params(), &mut grads)?;
    }
    Ok(grads)
}

/// The constraint estimates of `eval` as one `(m,)` tensor (`None` when there are none).
pub(super) fn stacked(eval: &Evaluation, m: usize) -> Result<Option<Tensor>> {
    let t = match &eval.stacked {
        Some(t) => t.flatten_all()?,
        None if eval.constraints.is_empty() => return Ok(None),
        None => Tensor::stack(&eval.constraints, 0)?.flatten_all()?,
    };
    if t.elem_count() != m {
        return Err(Error::Shape {
            context: "StochasticProblem".into(),
            reason: format!(
                "{m} tolerances, {} constraint values: one of each per constraint",
                t.elem_count()
            ),
        });
    }
    Ok(Some(t))
}

/// What one evaluation gives the step: the differentiable penalty input and the numbers.
struct Estimates {
    /// `E[h_i · I_Ki]` as one tensor, differentiable.
    values: Option<Tensor>,
    /// What the dual step and the record see: the numbers, or the exact value where
    /// `values` is a surrogate.
    exact: Vec<f64>,
    /// The objective's value.
    objective: f64,
}

impl PrimalDual {
    fn estimates(
        &self,
        eval: &Evaluation,
        m: usize,
        names: &[String],
        step: u64,
    ) -> Result<Estimates> {
        let values = stacked(eval, m)?;
        let obj = eval.objective.flatten_all()?;
        if obj.elem_count() != 1 {
            return Err(Error::Shape {
                context: "StochasticProblem".into(),
                reason: format!("the objective has {} values, not one", obj.elem_count()),
            });
        }
        // One transfer from the device for the objective and every constraint.
        let mut numbers = match &values {
            Some(t) if t.dtype() == obj.dtype() && t.device().same_device(obj.device()) => {
                to_host(&Tensor::cat(&[&obj, t], 0)?)?
            }
            Some(t) => [to_host(&obj)?, to_host(t)?].concat(),
            None => to_host(&obj)?,
        };
        let objective = numbers.remove(0);
        if !objective.is_finite() {
            return Err(Error::NonFinite {
                step,
                quantity: "objective".into(),
            });
        }
        if numbers.len() != m {
            return Err(Error::Shape {
                context: "StochasticProblem".into(),
                reason: format!("{m} tolerances, {} constraint values", numbers.len()),
            });
        }
        let mut exact = numbers.clone();
        if !eval.exact.is_empty() {
            if eval.exact.len() != m {
                return Err(Error::Shape {
                    context: "StochasticProblem".into(),
                    reason: format!("{} exact values for {m} constraints", eval.exact.len()),
                });
            }
            for (e, x) in exact.iter_mut().zip(&eval.exact) {
                if let Some(x) = x {
                    *e = *x;
                }
            }
        }
        for (i, (v, e)) in numbers.iter().zip(&exact).enumerate() {
            if !(v.is_finite() && e.is_finite()) {
                return Err(Error::NonFinite {
                    step,
                    quantity: format!("constraint '{}'", names.get(i).map_or("?", String::as_str)),
                });
            }
        }
        Ok(Estimates {
            values,
            exact,
            objective,
        })
    }

    /// The objective plus every group's penalty at multipliers `lambda`.
    fn loss(
        &self,
        eval: &Evaluation,
        est: &Estimates,
        eps: &[f64],
        lambda: &[f64],
    ) -> Result<Tensor> {
        let mut loss = eval.objective.clone();
        let Some(values) = &est.values else {
            return Ok(loss);
        };
        let eps_t = super::dual::multipliers(eps, values)?;
        let slack = values.sub(&eps_t)?;
        for g in &self.groups {
            if g.indices.is_empty() {
                continue;
            }
            let (l, s): (Vec<f64>, Vec<_>) = g
                .indices
                .iter()
                .map(|&i| (lambda[i], self.senses[i]))
                .unzip();
            let sl = if g.indices.len() == lambda.len() {
                slack.clone()
            } else {
                let idx: Vec<u32> = g.indices.iter().map(|&i| i as u32).collect();
                slack.index_select(&Tensor::new(idx.as_slice(), slack.device())?, 0)?
            };
            let p = g.rule.penalty(&l, &sl, &s)?;
            loss = (loss + p.to_dtype(eval.objective.dtype())?)?;
        }
        Ok(loss)
    }

    /// The dual step of every group from `lambda` with `slacks` (measured from `eps`),
    /// then the projection.
    fn dual_step(&mut self, lambda: &mut [f64], slacks: &[f64], eps: &[f64]) {
        for g in &mut self.groups {
            let mut l: Vec<f64> = g.indices.iter().map(|&i| lambda[i]).collect();
            let s: Vec<f64> = g.indices.iter().map(|&i| slacks[i]).collect();
            let e: Vec<f64> = g.indices.iter().map(|&i| eps[i]).collect();
            g.rule.update_with_tolerances(&mut l, &s, &e);
            for (&i, l) in g.indices.iter().zip(l) {
                lambda[i] = self.senses[i].project(l);
            }
        }
    }

    /// One iteration of Algorithm 1.
    pub fn step<P: StochasticProblem + ?Sized>(&mut self, problem: &mut P) -> Result<StepRecord> {
        self.init(problem)?;
        let step = self.step + 1;
        let eps = problem.tolerances();
        let m = eps.len();
        if m != self.lambda.len() {
            return Err(Error::invalid(
                "lambda",
                format!("{} multipliers for {m} constraints", self.lambda.len()),
            ));
        }
        // The rate's schedule follows the solver's steps, not the optimiser's (which
        // extragradient advances twice a step).
        if let Some(opt) = self.optimizer.as_mut() {
            opt.schedule_at(step);
        }
        problem.draw()?;
        let eval = problem.evaluate()?;
        // The names are the ones `init` read: building them every step (a string per
        // constraint) would cost more than the step itself at 500 constraints.
        self.check_names(&self.names, m, &eval)?;
        let est = self.estimates(&eval, m, &self.names, step)?;
        let objective = est.objective;
        let lagrangian = objective
            + self
                .lambda
                .iter()
                .zip(&est.exact)
                .zip(&eps)
                .map(|((l, v), e)| l * (v - e))
                .sum::<f64>();
        let mut loss = self.loss(&eval, &est, &eps, &self.lambda)?;
        let pointwise_slacks = self.pointwise_terms(problem, &eval, &mut loss, step)?;
        let slack_at = |est: &Estimates| -> Vec<f64> {
            est.exact.iter().zip(&eps).map(|(v, e)| v - e).collect()
        };
        let slacks = match self.order {
            UpdateOrder::Simultaneous => {
                self.primal_step(&*problem, &loss)?;
                slack_at(&est)
            }
            UpdateOrder::Alternating => {
                self.primal_step(&*problem, &loss)?;
                let after = problem.evaluate()?;
                slack_at(&self.estimates(&after, m, &self.names, step)?)
            }
            UpdateOrder::Extragradient => {
                let est2 = self.extragradient(problem, &loss, &est, &eps, step)?;
                slack_at(&est2)
            }
        };
        let mut lambda = std::mem::take(&mut self.lambda);
        self.dual_step(&mut lambda, &slacks, &eps);
        self.lambda = lambda;
        if let Some(i) = self.lambda.iter().position(|l| !l.is_finite()) {
            return Err(Error::NonFinite {
                step,
                quantity: format!("lambda '{}'", self.names.get(i).map_or("?", String::as_str)),
            });
        }
        for (mu, slacks) in self.mu.iter_mut().zip(&pointwise_slacks) {
            for &(j, g) in slacks {
                if let Some(m) = mu.get_mut(j) {
                    *m = (*m + self.pointwise_lr * g).max(0.0);
                }
            }
        }
        self.step = step;
        Ok(StepRecord {
            step,
            objective,
            lagrangian,
            constraints: est.exact,
            lambda: self.lambda.clone(),
        })
    }

    /// Extragradient's two half steps on one batch: a trial step of both players from
    /// `(θ_t, λ_t)` to `(θ', λ')`, then the real primal step from `θ_t` with the gradients
    /// at `(θ', λ')`. Returns the estimates at `θ'` (the dual step's slacks).
    fn extragradient<P: StochasticProblem + ?Sized>(
        &mut self,
        problem: &mut P,
        loss: &Tensor,
        est: &Estimates,
        eps: &[f64],
        step: u64,
    ) -> Result<Estimates> {
        let m = eps.len();
        let params = problem.params();
        let saved = params
            .iter()
            .map(|v| Ok(v.as_tensor().copy()?))
            .collect::<Result<Vec<_>>>()?;
        self.primal_step(&*problem, loss)?;
        let rules: Vec<Vec<f64>> = self.groups.iter().map(|g| g.rule.state()).collect();
        let mut trial = self.lambda.clone();
        let slacks: Vec<f64> = est.exact.iter().zip(eps).map(|(v, e)| v - e).collect();
        self.dual_step(&mut trial, &slacks, eps);
        for (g, r) in self.groups.iter_mut().zip(&rules) {
            g.rule.set_state(r)?;
        }
        let eval2 = problem.evaluate()?;
        let est2 = self.estimates(&eval2, m, &self.names, step)?;
        let loss2 = self.loss(&eval2, &est2, eps, &trial)?;
        let grads = gradients(&*problem, &loss2)?;
        for (v, t) in params.iter().zip(&saved) {
            v.set(t)?;
        }
        self.optimizer
            .as_mut()
            .ok_or_else(|| Error::invalid("solver", "not initialised"))?
            .step(&grads)?;
        Ok(est2)
    }

    fn check_names(&self, names: &[String], m: usize, eval: &Evaluation) -> Result<()> {
        if names.len() == m {
            return Ok(());
        }
        Err(Error::Shape {
            context: "StochasticProblem".into(),
            reason: format!(
                "{m} tolerances, {} constraint names and {} constraint values: one of each per constraint",
                names.len(),
                eval.stacked
                    .as_ref()
                    .map_or(eval.constraints.len(), Tensor::elem_count)
            ),
        })
    }

    fn primal_step<P: StochasticProblem + ?Sized>(
        &mut self,
        problem: &P,
        loss: &Tensor,
    ) -> Result<()> {
        let grads = gradients(problem, loss)?;
        self.optimizer
            .as_mut()
            .ok_or_else(|| Error::invalid("solver", "not initialised"))?
            .step(&grads)
    }

    /// Adds the pointwise constraints' terms to `loss`; returns their slacks per sample,
    /// keyed by data-set index (over ranks, every rank's samples).
    fn pointwise_terms<P: StochasticProblem + ?Sized>(
        &self,
        problem: &P,
        eval: &Evaluation,
        loss: &mut Tensor,
        step: u64,
    ) -> Result<Vec<Vec<(usize, f64)>>> {
        let pw = problem.pointwise();
        if pw.len() != eval.pointwise.len() || pw.len() != self.mu.len() {
            return Err(Error::invalid(
                "pointwise",
                "the problem's pointwise constraints changed",
            ));
        }
        let mut out = Vec::with_capacity(pw.len());
        for (k, (p, (_, eps_k, _))) in eval.pointwise.iter().zip(&pw).enumerate() {
            let slack = p.values.affine(1.0, -eps_k)?;
            if !p.indices.is_empty() {
                let mu = self.mu[k].as_slice();
                let weights: Vec<f64> = p
                    .indices
                    .iter()
                    .map(|&j| mu.get(j).copied().unwrap_or(0.0))
                    .collect();
                let w = from_host(&weights, p.indices.len(), &p.values)?;
                *loss = (&*loss
                    + slack
                        .mul(&w)?
                        .sum_all()?
                        .affine(1.0 / p.rows.max(1) as f64, 0.0)?)?;
            }
            // Over ranks the update covers every rank's rows, so the multipliers agree.
            let s: Vec<(usize, f64)> = match &p.all_ranks {
                Some(all) => {
                    // `h − ε` rounded as the tensor above rounds it (in f32 for an f32
                    // model), so that one process and many ranks take the same steps.
                    let narrow = p.values.dtype() == candle_core::DType::F32;
                    all.iter()
                        .map(|&(j, h)| match narrow {
                            true => (j, f64::from(h as f32 + (-eps_k) as f32)),
                            false => (j, h - eps_k),
                        })
                        .collect()
                }
                None if p.indices.is_empty() => Vec::new(),
                None => p.indices.iter().copied().zip(to_host(&slack)?).collect(),
            };
            if s.iter().any(|(_, v)| !v.is_finite()) {
                return Err(Error::NonFinite {
                    step,
                    quantity: format!("pointwise constraint '{}'", pw[k].0),
                });
            }
            out.push(s);
        }
        Ok(out)
    }
}
