//! A term `h · I_K`: a per-sample function on a region, and its sums on one batch.

use crate::data::Batch;
use crate::error::{Error, Result};
use crate::function::{SampleFn, SharedFn};
use crate::region::{Region, SharedRegion};
use candle_core::Tensor;
use std::sync::Arc;

impl Membership {
    /// Whether any row is inside.
    pub(crate) fn holds_any(&self) -> bool {
        !self.rows.is_empty()
    }
}

/// `h` on the rows of a batch inside a region, and those rows' positions in the batch.
pub type Inside = (Tensor, Vec<u32>);

/// A term's region on one batch: its mask (`None` when it holds every row) and the
/// positions of the rows inside.
pub(crate) struct Membership {
    mask: Option<Tensor>,
    rows: Vec<u32>,
}

impl Membership {
    /// How many rows of the batch lie in the region.
    pub(crate) fn len(&self) -> usize {
        self.rows.len()
    }
}

/// A per-sample function restricted to a region: `l · I_K0` or `h_i · I_Ki`.
#[derive(Clone)]
pub struct Term {
    /// The per-sample function.
    pub function: SharedFn,
    /// The region it counts on.
    pub region: SharedRegion,
}

impl Term {
    /// Whether `self` and `other` have the same sums on every batch: the same function
    /// (by [`SampleFn::identity`]) on the same region (by identity, or both everywhere).
    pub(crate) fn same_as(&self, other: &Term) -> bool {
        self.function.identity() == other.function.identity()
            && (self.region.identity() == other.region.identity()
                || (self.region.is_everywhere() && other.region.is_everywhere()))
    }

    /// A term from a function and a region.
    pub fn new(function: impl SampleFn + 'static, region: impl Region + 'static) -> Self {
        Term {
            function: Arc::new(function),
            region: Arc::new(region),
        }
    }

    /// `h` on the rows of the batch inside `K`, with their positions in the batch and the
    /// number of values that count; `None` for the values when no row is inside.
    ///
    /// `h` is evaluated only on the rows in `K`, so a function that is undefined outside
    /// its region (a division by a zero label, say) harms neither value nor gradient. For
    /// a component region (a `(rows, width)` mask) a row is inside when any of its
    /// components is; the components outside are set to 0 and do not count. A component
    /// function on a row region counts every component of the rows inside. The values are
    /// then `(k,)` for a row function on a row region and `(k, width)` otherwise.
    pub fn inside(&self, prediction: &Tensor, batch: &Batch) -> Result<(Option<Inside>, Tensor)> {
        let member = Self::memberships(&[("term", self)], batch)?.pop();
        self.inside_with(prediction, batch, member)
    }

    /// Which rows of `batch` lie in each term's region, the masks of all of them read
    /// back in one transfer (`None` for a region holding every row: nothing to read).
    /// Each mask is checked: `(rows,)` or `(rows, target width)`, and 0 or 1 everywhere
    /// (a soft or NaN mask would weight rows silently); errors name the term.
    pub(crate) fn memberships(terms: &[(&str, &Term)], batch: &Batch) -> Result<Vec<Membership>> {
        let n = batch.len();
        let width = batch.target().dims().get(1).copied().unwrap_or(1);
        let mut masks = Vec::with_capacity(terms.len());
        let mut flags = Vec::new();
        for &(name, term) in terms {
            if term.region.is_everywhere() && n > 0 {
                masks.push(None);
                continue;
            }
            let mask = term.region.mask(batch)?;
            let rows = match mask.dims() {
                [r] if *r == n => mask.clone(),
                [r, w] if *r == n && *w == width => mask.max(1)?,
                got => return Err(term.mask_error(name, n, width, &format!("has shape {got:?}"))),
            };
            flags.push(rows.ne(0.0)?);
            // One more flag per mask: whether any entry is neither 0 nor 1.
            let soft = mask.ne(0.0)?.mul(&mask.ne(1.0)?)?.flatten_all()?;
            flags.push(match soft.dim(0)? {
                0 => Tensor::zeros(1, candle_core::DType::U8, mask.device())?,
                _ => soft.max_keepdim(0)?,
            });
            masks.push(Some((name, mask)));
        }
        let read = match flags.len() {
            0 => Vec::new(),
            _ => Tensor::cat(&flags, 0)?.to_vec1::<u8>()?,
        };
        let mut rest = read.as_slice();
        let mut out = Vec::with_capacity(masks.len());
        for (mask, &(_, term)) in masks.into_iter().zip(terms) {
            let rows = match &mask {
                None => (0..n as u32).collect(),
                Some((name, _)) => {
                    let (flags, tail) = rest.split_at(n.min(rest.len()));
                    let (soft, tail) = tail.split_at(1.min(tail.len()));
                    rest = tail;
                    if soft.first() == Some(&1) {
                        return Err(term.mask_error(
                            name,
                            n,
                            width,
                            "holds values other than 0 and 1 (a soft or NaN mask)",
                        ));
                    }
                    flags
                        .iter()
                        .enumerate()
                        .filter(|&(_, &m)| m != 0)
                        .map(|(i, _)| i as u32)
                        .collect()
                }
            };
            out.push(Membership {
                mask: mask.map(|(_, m)| m),
                rows,
            });
        }
        Ok(out)
    }

    fn mask_error(&self, name: &str, rows: usize, width: usize, what: &str) -> Error {
        Error::Shape {
            context: format!("the region mask of `{name}` (`{}`)", self.region.describe()),
            reason: format!(
                "{what}; a region's mask is ({rows},) for a row region or ({rows}, {width}) for a \
                 component region, with entries 0 or 1"
            ),
        }
    }

    /// [`inside`](Self::inside) with the membership already read.
    pub(crate) fn inside_with(
        &self,
        prediction: &Tensor,
        batch: &Batch,
        member: Option<Membership>,
    ) -> Result<(Option<Inside>, Tensor)> {
        let n = batch.len();
        let Some(Membership { mask, rows: inside }) = member else {
            return Err(Error::invalid("region", "no membership for this term"));
        };
        let Some(mask) = mask else {
            return self.everywhere(prediction, batch);
        };
        let component = mask.rank() == 2;
        if inside.is_empty() {
            return Ok((None, mask.sum_all()?));
        }
        let (h, mask) = if inside.len() == n {
            (self.function.eval(prediction, batch)?, mask)
        } else {
            let idx = Tensor::from_vec(inside.clone(), inside.len(), prediction.device())?;
            let sub = batch.select_known(&inside, &idx)?;
            // A model's output (or a region's mask) may be a strided view: index_select
            // needs contiguous rows.
            let rows = prediction.contiguous()?.index_select(&idx, 0)?;
            let h = self.function.eval(&rows, &sub)?;
            (h, mask.contiguous()?.index_select(&idx, 0)?)
        };
        let k = inside.len();
        let (values, count) = match (h.dims(), component) {
            ([r], false) if *r == k => (h, mask.sum_all()?),
            ([r, _], false) if *r == k => {
                let count = mask.sum_all()?.affine(h.dim(1)? as f64, 0.0)?;
                (h, count)
            }
            ([r, w], true) if *r == k && [*r, *w] == mask.dims() => {
                // `where_cond`, not a product: a value outside its region may be ±∞.
                let zeros = h.zeros_like()?;
                (mask.ne(0.0)?.where_cond(&h, &zeros)?, mask.sum_all()?)
            }
            ([r], true) if *r == k => {
                return Err(Error::Shape {
                    context: format!(
                        "`{}` on the component region `{}`",
                        self.function.describe(),
                        self.region.describe()
                    ),
                    reason: "a row function (one value per row) on a component region: use a \
                             component function such as AbsError or a row region"
                        .into(),
                });
            }
            (got, _) => {
                return Err(self.shape_error("function", k, got));
            }
        };
        Ok((Some((values, inside)), count))
    }

    /// [`inside`](Self::inside) for a region holding every row: no mask to read back.
    fn everywhere(&self, prediction: &Tensor, batch: &Batch) -> Result<(Option<Inside>, Tensor)> {
        let n = batch.len();
        let h = self.function.eval(prediction, batch)?;
        let count = match h.dims() {
            [r] if *r == n => n,
            [r, w] if *r == n => n * w,
            got => return Err(self.shape_error("function", n, got)),
        };
        let count = crate::transfer::from_host(&[count as f64], (), &h)?;
        Ok((Some((h, (0..n as u32).collect())), count))
    }

    /// `(Σ h·I_K, number of values counted)` over the batch, as scalar tensors (the first
    /// differentiable). For row terms the count is `Σ I_K`; for component terms it counts
    /// (row, component) pairs.
    pub fn sums(&self, prediction: &Tensor, batch: &Batch) -> Result<(Tensor, Tensor)> {
        let member = Self::memberships(&[("term", self)], batch)?.pop();
        self.sums_with(prediction, batch, member)
    }

    /// [`sums`](Self::sums) with the membership already read.
    pub(super) fn sums_with(
        &self,
        prediction: &Tensor,
        batch: &Batch,
        member: Option<Membership>,
    ) -> Result<(Tensor, Tensor)> {
        match self.inside_with(prediction, batch, member)? {
            (Some((h, _)), count) => Ok((h.sum_all()?, count)),
            (None, count) => Ok((
                Tensor::zeros((), prediction.dtype(), prediction.device())?,
                count,
            )),
        }
    }

    fn shape_error(&self, what: &str, rows: usize, got: &[usize]) -> Error {
        Error::Shape {
            context: format!(
                "{what} of `{}` on `{}`",
                self.function.describe(),
                self.region.describe()
            ),
            reason: format!(
                "expected one value per row ({rows}) or per row and component, got {got:?}"
            ),
        }
    }
}
