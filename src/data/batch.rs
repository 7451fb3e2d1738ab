//! Mini-batches on a device, and the seeded sampler that draws them.

use super::{Block, Dataset};
use crate::error::{Error, Result};
use crate::rng::Rng;
use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

/// Rows of a [`Dataset`] as `(rows, dim)` tensors.
#[derive(Clone, Debug)]
pub struct Batch {
    state: Tensor,
    action: Tensor,
    target: Tensor,
    input: Tensor,
    indices: Vec<usize>,
}

impl Batch {
    pub(crate) fn gather(data: &Dataset, indices: &[usize], device: &Device) -> Result<Self> {
        if let Some(&bad) = indices.iter().find(|&&i| i >= data.len()) {
            return Err(Error::invalid(
                "indices",
                format!("index {bad} is out of range for {} samples", data.len()),
            ));
        }
        let n = indices.len();
        let tensor = |t: &super::Table| Tensor::from_vec(t.gather(indices), (n, t.dim()), device);
        let state = tensor(&data.state)?;
        let action = tensor(&data.action)?;
        let target = tensor(&data.target)?;
        let input = match (data.state.dim(), data.action.dim()) {
            (_, 0) => state.clone(),
            (0, _) => action.clone(),
            _ => Tensor::cat(&[&state, &action], 1)?,
        };
        Ok(Batch {
            state,
            action,
            target,
            input,
            indices: indices.to_vec(),
        })
    }

    /// A batch from tensors made elsewhere (each `(rows, dim)`; `indices` name the rows).
    pub fn from_tensors(state: Tensor, action: Tensor, target: Tensor) -> Result<Self> {
        let n = target.dim(0)?;
        for (name, t) in [("state", &state), ("action", &action)] {
            if t.rank() != 2 || t.dim(0)? != n {
                return Err(Error::Shape {
                    context: "batch".into(),
                    reason: format!("{name} is {:?}, target has {n} rows", t.shape()),
                });
            }
        }
        let input = Tensor::cat(&[&state, &action], 1)?;
        Ok(Batch {
            state,
            action,
            target,
            input,
            indices: (0..n).collect(),
        })
    }

    /// The rows at positions `rows` (a `u32` tensor) of this batch, as a new batch.
    pub fn select(&self, rows: &Tensor) -> Result<Self> {
        self.select_known(&rows.to_vec1::<u32>()?, rows)
    }

    /// [`select`](Self::select) when the positions are already on the host: `rows` holds
    /// `pos` on the batch's device, and nothing is read back.
    pub(crate) fn select_known(&self, pos: &[u32], rows: &Tensor) -> Result<Self> {
        let indices = pos
            .iter()
            .map(|&p| {
                self.indices.get(p as usize).copied().ok_or_else(|| {
                    Error::invalid(
                        "rows",
                        format!("row {p} is out of range for a batch of {}", self.len()),
                    )
                })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Batch {
            state: self.state.index_select(rows, 0)?,
            action: self.action.index_select(rows, 0)?,
            target: self.target.index_select(rows, 0)?,
            input: self.input.index_select(rows, 0)?,
            indices,
        })
    }

    /// One block of the batch.
    pub fn block(&self, block: Block) -> &Tensor {
        match block {
            Block::State => &self.state,
            Block::Action => &self.action,
            Block::Target => &self.target,
            Block::Input => &self.input,
        }
    }

    /// The model input: state and action side by side.
    pub fn input(&self) -> &Tensor {
        &self.input
    }

    /// The labels `f(s, a)`.
    pub fn target(&self) -> &Tensor {
        &self.target
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.indices.len()
    }

    /// Whether the batch has no rows.
    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// Which rows of the data set the batch holds.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// The device the tensors live on.
    pub fn device(&self) -> &Device {
        self.target.device()
    }
}

/// A [`Sampler`] without its permutation (a checkpoint stores that as a tensor).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SamplerState {
    /// Samples it draws from.
    pub n: usize,
    /// Rows per batch.
    pub batch_size: usize,
    /// Position in the current permutation.
    pub pos: usize,
    /// Completed epochs.
    pub epoch: u64,
    /// The generator that draws the next permutation.
    pub rng: Rng,
}

/// Draws shuffled mini-batches, a new permutation each epoch, from a seeded generator.
///
/// The last batch of an epoch holds what is left over, so every sample is seen exactly
/// once per epoch.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sampler {
    n: usize,
    batch_size: usize,
    order: Vec<usize>,
    pos: usize,
    epoch: u64,
    rng: Rng,
}

impl Sampler {
    /// A sampler over `n` samples.
    pub fn new(n: usize, batch_size: usize, seed: u64) -> Result<Self> {
        if n == 0 {
            return Err(Error::invalid(
                "data",
                "cannot draw batches from an empty data set",
            ));
        }
        if batch_size == 0 {
            return Err(Error::invalid("batch_size", "must be at least 1"));
        }
        let mut s = Sampler {
            n,
            batch_size: batch_size.min(n),
            order: (0..n).collect(),
            pos: 0,
            epoch: 0,
            rng: Rng::seed_from(seed),
        };
        s.rng.shuffle(&mut s.order);
        Ok(s)
    }

    /// Its state and its current permutation, apart.
    pub fn to_parts(&self) -> (SamplerState, &[usize]) {
        let state = SamplerState {
            n: self.n,
            batch_size: self.batch_size,
            pos: self.pos,
            epoch: self.epoch,
            rng: self.rng.clone(),
        };
        (state, &self.order)
    }

    /// A sampler from what [`Sampler::to_parts`] gave, every field checked: a damaged
    /// checkpoint is an error here, never a panic or empty batches later.
    pub fn from_parts(state: SamplerState, order: Vec<usize>) -> Result<Self> {
        let bad = |reason: String| Err(Error::invalid("sampler", reason));
        if state.n == 0 {
            return bad("it draws from no samples".into());
        }
        if state.batch_size == 0 || state.batch_size > state.n {
            return bad(format!(
                "batch size {} for {} samples",
                state.batch_size, state.n
            ));
        }
        if order.len() != state.n {
            return bad(format!(
                "its order holds {} entries for {} samples",
                order.len(),
                state.n
            ));
        }
        if state.pos > state.n {
            return bad(format!("position {} past {} samples", state.pos, state.n));
        }
        if state.rng.is_degenerate() {
            return bad("its generator's state is all zeros".into());
        }
        let mut seen = vec![false; state.n];
        for (k, &i) in order.iter().enumerate() {
            match seen.get_mut(i) {
                Some(s) if !*s => *s = true,
                _ => return bad(format!("its order is not a permutation (entry {k} is {i})")),
            }
        }
        Ok(Sampler {
            n: state.n,
            batch_size: state.batch_size,
            order,
            pos: state.pos,
            epoch: state.epoch,
            rng: state.rng,
        })
    }

    /// The indices of the next batch.
    pub fn next_indices(&mut self) -> &[usize] {
        if self.pos >= self.n {
            self.rng.shuffle(&mut self.order);
            self.pos = 0;
            self.epoch += 1;
        }
        let start = self.pos;
        self.pos = (start + self.batch_size).min(self.n);
        &self.order[start..self.pos]
    }

    /// Samples it draws from.
    pub fn len(&self) -> usize {
        self.n
    }

    /// Whether it draws from nothing (never true: `new` refuses that).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Completed epochs.
    pub fn epoch(&self) -> u64 {
        self.epoch
    }

    /// Batches per epoch.
    pub fn batches_per_epoch(&self) -> usize {
        self.n.div_ceil(self.batch_size)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_epoch_is_a_permutation() {
        let mut s = Sampler::new(10, 4, 9).unwrap();
        assert_eq!(s.batches_per_epoch(), 3);
        for _ in 0..3 {
            let mut seen: Vec<usize> = Vec::new();
            for _ in 0..3 {
                seen.extend_from_slice(s.next_indices());
            }
            seen.sort();
            assert_eq!(seen, (0..10).collect::<Vec<_>>());
        }
        assert_eq!(s.epoch(), 2);
    }
}
