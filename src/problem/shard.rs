//! The estimates of one rank's share of a global batch, summed over the ranks.
//!
//! Every estimate is a ratio `Σ h·I_K / d`, with `d` the global batch's rows (joint) or
//! its rows in `K` (conditional): numerators and denominators are summed over the ranks
//! separately, in one reduction, and divided after. The tensors handed on hold that
//! global value, with the gradient of this rank's share `Σ_r h·I_K / d`: summing the
//! ranks' gradients then gives the gradient of the global estimate, for any penalty of
//! it (docs/scaling.md).

use super::estimate::{Evaluation, PointwiseValues};
use super::{ConstrainedProblem, Estimator};
use crate::collective::Shard;
use crate::data::Batch;
use crate::error::{Error, Result};
use crate::transfer::to_host;
use candle_core::{DType, Tensor};

/// `value` with the gradient of this rank's share `s / d`: `(s − s.detach()) / d + value`,
/// whose value is exactly `value` (rounded to the tensor's type) on every rank.
fn carrying((s, d): (&Tensor, f64), value: f64) -> Result<Tensor> {
    Ok(s.sub(&s.detach())?.affine(1.0 / d, value)?)
}

/// The scalars of `tensors` in one transfer, as `f32` (`f64` for an `f64` model).
fn read(tensors: &[&Tensor], dtype: DType) -> Result<Vec<f64>> {
    if tensors.is_empty() {
        return Ok(Vec::new());
    }
    let dtype = match dtype {
        DType::F64 => DType::F64,
        _ => DType::F32,
    };
    let flat = tensors
        .iter()
        .map(|t| Ok(t.flatten_all()?.to_dtype(dtype)?))
        .collect::<Result<Vec<_>>>()?;
    to_host(&Tensor::cat(&flat, 0)?)
}

impl ConstrainedProblem {
    /// The estimates of the global batch from this rank's share of it (`batch`, the
    /// rows `shard` names): values summed over the ranks, gradients this rank's share.
    /// In one process, [`evaluate`](Self::evaluate).
    pub fn evaluate_shard(
        &self,
        prediction: &Tensor,
        batch: &Batch,
        shard: &Shard<'_>,
    ) -> Result<Evaluation> {
        let group = shard.collective;
        if group.is_single() {
            return self.evaluate(prediction, batch);
        }
        let sums = self.sums(prediction, batch)?;
        let hows: Vec<Estimator> = std::iter::once(self.estimator)
            .chain(sums.constraints.iter().map(|t| t.0))
            .chain(sums.exact.iter().map(|t| t.0))
            .collect();
        let terms: Vec<(&Tensor, &Tensor)> =
            std::iter::once((&sums.objective.0, &sums.objective.1))
                .chain(sums.constraints.iter().map(|(_, s, c)| (s, c)))
                .chain(sums.exact.iter().map(|(_, s, c)| (s, c)))
                .collect();
        // One sum over ranks: the batch's rows, each region's count and each numerator.
        let k = terms.len();
        let mut totals = vec![batch.len() as f64];
        totals.extend(read(
            &terms
                .iter()
                .map(|t| t.1)
                .chain(terms.iter().map(|t| t.0))
                .collect::<Vec<_>>(),
            prediction.dtype(),
        )?);
        group.sum_f64(&mut totals)?;
        if totals[0] as usize != shard.rows {
            return Err(Error::Collective {
                operation: "the sum of the batch's rows".into(),
                reason: format!(
                    "the ranks hold {} rows of a {}-row batch: their samplers differ",
                    totals[0], shard.rows
                ),
            });
        }
        let (counts, numerators) = totals[1..].split_at(k);
        // As `estimate_as`: an empty region gives 0, not 0/0.
        let denominator = |how: Estimator, c: f64| match how {
            Estimator::Joint => shard.rows.max(1) as f64,
            Estimator::Conditional => c.max(1.0),
        };
        let mut values = Vec::with_capacity(k);
        let mut shares = Vec::with_capacity(k);
        for ((((s, _), &how), &c), &total) in terms.iter().zip(&hows).zip(counts).zip(numerators) {
            let d = denominator(how, c);
            values.push(total / d);
            shares.push((*s, d));
        }
        let m = sums.constraints.len();
        let objective = carrying(shares[0], values[0])?;
        let constraints = (1..=m)
            .map(|i| carrying(shares[i], values[i]))
            .collect::<Result<Vec<_>>>()?;
        let mut exact_values = values[1 + m..].iter();
        let exact = if sums.exact.is_empty() {
            Vec::new()
        } else {
            self.constraints
                .iter()
                .map(|k| k.exact.as_ref().and_then(|_| exact_values.next().copied()))
                .collect()
        };
        let pointwise = sums
            .pointwise
            .into_iter()
            .map(|p| gathered(p, shard))
            .collect::<Result<Vec<_>>>()?;
        Ok(Evaluation {
            objective,
            constraints,
            stacked: None,
            exact,
            pointwise,
        })
    }
}

/// A pointwise constraint's values on this rank's rows, with every rank's `(index, h)`
/// gathered by one sum: each rank fills its rows' places in the global batch.
fn gathered(mut p: PointwiseValues, shard: &Shard<'_>) -> Result<PointwiseValues> {
    let n = shard.rows;
    let mut buf = vec![0.0; 2 * n];
    let h = to_host(&p.values)?;
    for (&pos, v) in p.positions.iter().zip(h) {
        let at = shard.offset + pos as usize;
        if at >= n {
            return Err(Error::invalid("shard", "a row beyond the global batch"));
        }
        buf[at] = 1.0;
        buf[n + at] = v;
    }
    shard.collective.sum_f64(&mut buf)?;
    let (flags, values) = buf.split_at(n);
    p.all_ranks = Some(
        flags
            .iter()
            .zip(values)
            .zip(shard.indices)
            .filter(|((f, _), _)| **f != 0.0)
            .map(|((_, &v), &i)| (i, v))
            .collect(),
    );
    p.rows = n;
    Ok(p)
}
