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
        let dims = [&data.state, &data.action, &data.target].map(|t| t.dim());
        let (n, wide) = (indices.len(), dims[0] > 0 && dims[1] > 0);
        let mut values = dims.map(|d| vec![0.0f32; n * d]);
        let mut input = vec![0.0f32; if wide { n * (dims[0] + dims[1]) } else { 0 }];
        // Rows at random places are slow to read: each half of the rows is gathered whole
        // (its input from the rows just read) on one of two threads where there are two
        // (`kernels::pair`, whose helper is awake from the step before).
        {
            let half = n / 2;
            let [s, a, t] = &mut values;
            let ((s0, s1), (a0, a1)) = (
                s.split_at_mut(half * dims[0]),
                a.split_at_mut(half * dims[1]),
            );
            let (t0, t1) = t.split_at_mut(half * dims[2]);
            let (x0, x1) = input.split_at_mut(if wide { half * (dims[0] + dims[1]) } else { 0 });
            let (i0, i1) = indices.split_at(half);
            crate::kernels::pair(
                || data.gather_rows(i0, [s0, a0, t0], x0),
                || data.gather_rows(i1, [s1, a1, t1], x1),
            );
        }
        let input = wide.then_some(input);
        Batch::assemble(values, dims, input, indices.to_vec(), device)
    }

    /// A batch from rows on the host: state, action and target row-major with their
    /// widths; `indices` are the rows' places in their data set.
    pub(crate) fn from_host(
        values: [Vec<f32>; 3],
        dims: [usize; 3],
        indices: Vec<usize>,
        device: &Device,
    ) -> Result<Self> {
        Batch::assemble(values, dims, None, indices, device)
    }

    /// [`Batch::from_host`] with the input's rows given where the caller has them.
    fn assemble(
        values: [Vec<f32>; 3],
        dims: [usize; 3],
        input: Option<Vec<f32>>,
        indices: Vec<usize>,
        device: &Device,
    ) -> Result<Self> {
        let n = indices.len();
        let [s, a, t] = values;
        let state = Tensor::from_vec(s, (n, dims[0]), device)?;
        let action = Tensor::from_vec(a, (n, dims[1]), device)?;
        let target = Tensor::from_vec(t, (n, dims[2]), device)?;
        let input = match (dims[0], dims[1], input) {
            (_, 0, _) => state.clone(),
            (0, _, _) => action.clone(),
            (_, _, Some(x)) => Tensor::from_vec(x, (n, dims[0] + dims[1]), device)?,
            _ => Tensor::cat(&[&state, &action], 1)?,
        };
        Ok(Batch {
            state,
            action,
            target,
            input,
            indices,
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

/// How a [`Sampler`] orders an epoch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Order {
    /// A shuffled permutation held in memory (8 bytes per row, stored in checkpoints).
    #[default]
    Stored,
    /// A permutation computed from a key per epoch (a keyed Feistel network, walked
    /// until it lands in range): no memory per row, nothing per row in a checkpoint.
    /// For data sets larger than memory.
    Keyed,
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
    /// For [`Order::Keyed`], the current epoch's key (then there is no stored order).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub key: Option<u64>,
}

/// Draws shuffled mini-batches, a new permutation each epoch, from a seeded generator.
///
/// The last batch of an epoch holds what is left over, so every sample is seen exactly
/// once per epoch.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Sampler {
    n: usize,
    batch_size: usize,
    /// The permutation ([`Order::Stored`]), or empty.
    order: Vec<usize>,
    /// The epoch's key ([`Order::Keyed`]) and the batch it last gave.
    key: Option<u64>,
    #[serde(skip)]
    keyed_batch: Vec<usize>,
    pos: usize,
    epoch: u64,
    rng: Rng,
}

/// Equal when they will draw the same batches (the last batch given is not compared).
impl PartialEq for Sampler {
    fn eq(&self, other: &Self) -> bool {
        (
            self.n,
            self.batch_size,
            &self.order,
            self.key,
            self.pos,
            self.epoch,
        ) == (
            other.n,
            other.batch_size,
            &other.order,
            other.key,
            other.pos,
            other.epoch,
        ) && self.rng == other.rng
    }
}

/// A bijection of `0..n` chosen by `key`: a 4-round Feistel network on the smallest
/// even number of bits that covers `n`, applied again until the value is below `n`
/// (cycle walking; fewer than 4 rounds of walking on average, as the domain is < 4n).
pub(crate) fn keyed_index(i: u64, n: u64, key: u64) -> u64 {
    if n <= 1 {
        return 0;
    }
    let bits = 64 - (n - 1).leading_zeros();
    let half = bits.div_ceil(2);
    let mask = (1u64 << half) - 1;
    let mut x = i;
    loop {
        let (mut l, mut r) = (x >> half, x & mask);
        for round in 0..4u64 {
            // splitmix64's finaliser of the right half and the round key.
            let mut z = r ^ key.wrapping_add(round.wrapping_mul(0x9e37_79b9_7f4a_7c15));
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            (l, r) = (r, l ^ (z & mask));
        }
        x = (l << half) | r;
        if x < n {
            return x;
        }
    }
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
            key: None,
            keyed_batch: Vec::new(),
            pos: 0,
            epoch: 0,
            rng: Rng::seed_from(seed),
        };
        s.rng.shuffle(&mut s.order);
        Ok(s)
    }

    /// A sampler over `n` samples in the given order: [`Sampler::new`] for
    /// [`Order::Stored`]; for [`Order::Keyed`] each epoch's permutation is computed
    /// from a key the generator draws (still every sample once per epoch).
    pub fn with_order(n: usize, batch_size: usize, seed: u64, order: Order) -> Result<Self> {
        match order {
            Order::Stored => Sampler::new(n, batch_size, seed),
            Order::Keyed => {
                // The checks of `new`, on one sample, without its permutation of n.
                Sampler::new(1, batch_size, seed)?;
                if n == 0 {
                    return Sampler::new(n, batch_size, seed);
                }
                let mut rng = Rng::seed_from(seed);
                Ok(Sampler {
                    n,
                    batch_size: batch_size.min(n),
                    order: Vec::new(),
                    key: Some(rng.next_u64()),
                    keyed_batch: Vec::new(),
                    pos: 0,
                    epoch: 0,
                    rng,
                })
            }
        }
    }

    /// How it orders an epoch.
    pub fn order(&self) -> Order {
        match self.key {
            Some(_) => Order::Keyed,
            None => Order::Stored,
        }
    }

    /// Its state and its current permutation, apart.
    pub fn to_parts(&self) -> (SamplerState, &[usize]) {
        let state = SamplerState {
            n: self.n,
            batch_size: self.batch_size,
            pos: self.pos,
            epoch: self.epoch,
            rng: self.rng.clone(),
            key: self.key,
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
        let stored = if state.key.is_some() { 0 } else { state.n };
        if order.len() != stored {
            return bad(format!(
                "its order holds {} entries for {} samples{}",
                order.len(),
                state.n,
                if state.key.is_some() {
                    " (a keyed order stores none)"
                } else {
                    ""
                }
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
            key: state.key,
            keyed_batch: Vec::new(),
            pos: state.pos,
            epoch: state.epoch,
            rng: state.rng,
        })
    }

    /// The indices of the next batch.
    pub fn next_indices(&mut self) -> &[usize] {
        if self.pos >= self.n {
            match &mut self.key {
                Some(k) => *k = self.rng.next_u64(),
                None => self.rng.shuffle(&mut self.order),
            }
            self.pos = 0;
            self.epoch += 1;
        }
        let start = self.pos;
        self.pos = (start + self.batch_size).min(self.n);
        match self.key {
            Some(key) => {
                let n = self.n as u64;
                self.keyed_batch.clear();
                self.keyed_batch
                    .extend((start..self.pos).map(|i| keyed_index(i as u64, n, key) as usize));
                &self.keyed_batch
            }
            None => &self.order[start..self.pos],
        }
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
    fn a_gathered_batch_holds_the_rows_it_names_in_every_block() {
        // Widths 17 and 1 take `gather_into`'s general and fixed-width paths; odd and
        // even sizes cut the rows into unequal and equal halves.
        let rows = 40;
        let row = |i: usize, w: usize, k: f32| (0..w).map(|j| k * i as f32 + j as f32).collect();
        let block =
            |w: usize, k: f32| -> Vec<Vec<f32>> { (0..rows).map(|i| row(i, w, k)).collect() };
        let (s, a, t) = (block(17, 100.0), block(1, -1.0), block(3, 10.0));
        let data = Dataset::from_rows(&s, &a, &t).unwrap();
        for indices in [
            vec![],
            vec![7],
            vec![3, 3, 39, 0],
            vec![5, 1, 2, 9, 30, 11, 8],
        ] {
            let b = Batch::gather(&data, &indices, &Device::Cpu).unwrap();
            let got = |block| b.block(block).to_vec2::<f32>().unwrap();
            let want = |rows: &[Vec<f32>]| -> Vec<Vec<f32>> {
                indices.iter().map(|&i| rows[i].clone()).collect()
            };
            assert_eq!(got(Block::State), want(&s));
            assert_eq!(got(Block::Action), want(&a));
            assert_eq!(got(Block::Target), want(&t));
            let input: Vec<Vec<f32>> = indices
                .iter()
                .map(|&i| [s[i].clone(), a[i].clone()].concat())
                .collect();
            assert_eq!(got(Block::Input), input, "indices {indices:?}");
        }
    }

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
