//! Regions `K_i` of the state–action–label space, as 0/1 masks over a batch.
//!
//! A region sees the whole sample, label included: the paper's
//! `K = {(s, a) : ‖f(s, a)‖ ≥ δ}` is [`norm_at_least`]`(Block::Target, δ)` and its
//! complement `K^C` is `.not()` of it. Any `Fn(&Batch) -> Result<Tensor>` is a region too.
//!
//! A region is either a **row region**, one indicator per sample (`(rows,)`), or a
//! **component region**, one indicator per sample and output component (`(rows, width)`),
//! such as [`abs_below`]`(Block::Target, δ)` = `{|f_j| < δ}` for each `j`: the paper's
//! proof of Proposition 1 reads `|f|` element-wise. [`components`] picks some, so one
//! constraint per component is `abs_below(..)?.and(components(Block::Target, [j])?)`.

use crate::data::{Batch, Block};
use crate::error::{Error, Result};
use candle_core::Tensor;
use std::sync::Arc;

/// A subset of the sample space.
pub trait Region: Send + Sync {
    /// The indicator `I_K` over the batch, 0.0 and 1.0 in the batch's float type: a
    /// `(rows,)` tensor for a row region, `(rows, width)` for a component region.
    fn mask(&self, batch: &Batch) -> Result<Tensor>;

    /// A short human-readable description, for reports.
    fn describe(&self) -> String {
        "custom region".into()
    }

    /// Whether every row is inside, whatever the batch: terms then skip the mask and the
    /// read-back of which rows are inside (a device-to-host transfer off the CPU).
    fn is_everywhere(&self) -> bool {
        false
    }

    /// The address that names this region (see [`SampleFn::identity`]: an override
    /// must name the membership, not only the type); every region that
    /// [`is_everywhere`](Self::is_everywhere) holds the same rows whatever its identity.
    ///
    /// [`SampleFn::identity`]: crate::function::SampleFn::identity
    fn identity(&self) -> *const () {
        (self as *const Self).cast()
    }
}

impl<F> Region for F
where
    F: Fn(&Batch) -> Result<Tensor> + Send + Sync,
{
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        self(batch)
    }
}

impl<R: Region + ?Sized> Region for Arc<R> {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        (**self).mask(batch)
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn is_everywhere(&self) -> bool {
        (**self).is_everywhere()
    }
    fn identity(&self) -> *const () {
        (**self).identity()
    }
}

/// A shared, type-erased region.
pub type SharedRegion = Arc<dyn Region>;

/// Combinators available on every region.
pub trait RegionExt: Region + Sized + 'static {
    /// `K ∩ other`.
    fn and(self, other: impl Region + 'static) -> And {
        And(vec![Arc::new(self), Arc::new(other)])
    }
    /// `K ∪ other`.
    fn or(self, other: impl Region + 'static) -> Or {
        Or(vec![Arc::new(self), Arc::new(other)])
    }
    /// The complement `K^C`.
    fn not(self) -> Not {
        Not(Arc::new(self))
    }
    /// The region behind an `Arc`, to share between terms.
    fn shared(self) -> SharedRegion {
        Arc::new(self)
    }
    /// The same region, described as `description` in reports and scores (a closure is
    /// otherwise "custom region").
    ///
    /// ```
    /// use suffice::prelude::*;
    /// use suffice::data::Block;
    /// let slow = (|b: &suffice::data::Batch| -> suffice::Result<candle_core::Tensor> {
    ///     Ok(b.block(Block::State).narrow(1, 0, 1)?.squeeze(1)?.abs()?.lt(0.5)?.to_dtype(b.target().dtype())?)
    /// })
    /// .named("|speed| < 0.5");
    /// assert_eq!(slow.describe(), "|speed| < 0.5");
    /// ```
    fn named(self, description: impl Into<String>) -> Named<Self> {
        Named {
            region: self,
            description: description.into(),
        }
    }
}

impl<R: Region + Sized + 'static> RegionExt for R {}

/// A region with a description of its own ([`RegionExt::named`]).
#[derive(Clone, Debug)]
pub struct Named<R> {
    region: R,
    description: String,
}

impl<R: Region> Region for Named<R> {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        self.region.mask(batch)
    }
    fn describe(&self) -> String {
        self.description.clone()
    }
    fn is_everywhere(&self) -> bool {
        self.region.is_everywhere()
    }
    fn identity(&self) -> *const () {
        self.region.identity()
    }
}

fn float(mask_u8: Tensor, batch: &Batch) -> Result<Tensor> {
    Ok(mask_u8.to_dtype(batch.target().dtype())?)
}

fn row_norm(x: &Tensor) -> Result<Tensor> {
    Ok(x.sqr()?.sum(1)?.sqrt()?)
}

fn check_delta(name: &str, delta: f64) -> Result<()> {
    if delta.is_finite() && delta > 0.0 {
        Ok(())
    } else {
        Err(Error::invalid(
            name,
            format!("δ must be finite and positive, got {delta}"),
        ))
    }
}

/// The whole space: `I_K = 1` everywhere.
#[derive(Clone, Copy, Debug, Default)]
pub struct Everywhere;

/// The whole space.
pub fn everywhere() -> Everywhere {
    Everywhere
}

impl Region for Everywhere {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        Ok(Tensor::ones(
            batch.len(),
            batch.target().dtype(),
            batch.device(),
        )?)
    }
    fn describe(&self) -> String {
        "everywhere".into()
    }
    fn is_everywhere(&self) -> bool {
        true
    }
}

/// `{‖x_block‖ ≥ δ}` (or `< δ` when `below`).
#[derive(Clone, Copy, Debug)]
pub struct Norm {
    block: Block,
    delta: f64,
    below: bool,
}

/// `{‖x_block‖ ≥ δ}`; `δ` must be finite and positive.
///
/// ```
/// use suffice::prelude::*;
/// let batch = Dataset::from_rows(&[[0.0f32]; 3], &[[0.0f32]; 3], &[[0.05f32], [0.1], [2.0]])?
///     .batch(&[0, 1, 2], &candle_core::Device::Cpu)?;
/// let k = norm_at_least(Block::Target, 0.1)?;
/// assert_eq!(k.mask(&batch)?.to_vec1::<f32>()?, [0.0, 1.0, 1.0]);
/// assert_eq!(k.not().mask(&batch)?.to_vec1::<f32>()?, [1.0, 0.0, 0.0]);
/// # Ok::<(), suffice::Error>(())
/// ```
pub fn norm_at_least(block: Block, delta: f64) -> Result<Norm> {
    check_delta("delta", delta)?;
    Ok(Norm {
        block,
        delta,
        below: false,
    })
}

/// `{‖x_block‖ < δ}`, the complement of [`norm_at_least`].
pub fn norm_below(block: Block, delta: f64) -> Result<Norm> {
    check_delta("delta", delta)?;
    Ok(Norm {
        block,
        delta,
        below: true,
    })
}

/// `{x ≥ δ}` or `{x < δ}` elementwise, as a float mask.
fn threshold(x: &Tensor, delta: f64, below: bool, batch: &Batch) -> Result<Tensor> {
    let m = if below { x.lt(delta)? } else { x.ge(delta)? };
    float(m, batch)
}

fn op(below: bool) -> &'static str {
    if below { "<" } else { "≥" }
}

impl Region for Norm {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        threshold(
            &row_norm(batch.block(self.block))?,
            self.delta,
            self.below,
            batch,
        )
    }
    fn describe(&self) -> String {
        format!("‖{}‖ {} {}", self.block.name(), op(self.below), self.delta)
    }
}

/// The axis-aligned box `{lower ≤ x_block ≤ upper}`, bounds inclusive.
#[derive(Clone, Debug)]
pub struct InBox {
    block: Block,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

/// The box `{lower ≤ x_block ≤ upper}`; bounds may be infinite, `lower ≤ upper` is checked.
pub fn in_box(block: Block, lower: Vec<f64>, upper: Vec<f64>) -> Result<InBox> {
    if lower.len() != upper.len() || lower.is_empty() {
        return Err(Error::invalid(
            "upper",
            format!(
                "lower has {} bounds, upper {}; both need the block's width",
                lower.len(),
                upper.len()
            ),
        ));
    }
    for (j, (l, u)) in lower.iter().zip(&upper).enumerate() {
        if l.is_nan() || u.is_nan() || l > u {
            return Err(Error::invalid(
                format!("lower[{j}]"),
                format!("need lower ≤ upper, got {l} and {u}"),
            ));
        }
    }
    Ok(InBox {
        block,
        lower,
        upper,
    })
}

fn row_tensor(values: &[f64], like: &Tensor, what: &str) -> Result<Tensor> {
    let d = like.dim(1)?;
    if values.len() != d {
        return Err(Error::Shape {
            context: what.into(),
            reason: format!("{} coefficients for a block of width {d}", values.len()),
        });
    }
    crate::transfer::from_host(values, (1, d), like)
}

impl Region for InBox {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        let x = batch.block(self.block);
        let clamp = |v: &[f64]| v.iter().map(|b| b.clamp(-1e30, 1e30)).collect::<Vec<_>>();
        let lo = row_tensor(&clamp(&self.lower), x, "box region")?;
        let hi = row_tensor(&clamp(&self.upper), x, "box region")?;
        let inside = x.broadcast_ge(&lo)?.mul(&x.broadcast_le(&hi)?)?.min(1)?;
        float(inside, batch)
    }
    fn describe(&self) -> String {
        format!(
            "{:?} ≤ {} ≤ {:?}",
            self.lower,
            self.block.name(),
            self.upper
        )
    }
}

/// The half-space `{w · x_block ≤ b}`.
#[derive(Clone, Debug)]
pub struct HalfSpace {
    block: Block,
    normal: Vec<f64>,
    offset: f64,
}

/// The half-space `{normal · x_block ≤ offset}`; coefficients must be finite.
pub fn half_space(block: Block, normal: Vec<f64>, offset: f64) -> Result<HalfSpace> {
    if normal.is_empty() || normal.iter().any(|w| !w.is_finite()) {
        return Err(Error::invalid(
            "normal",
            "needs finite coefficients, one per column",
        ));
    }
    if !offset.is_finite() {
        return Err(Error::invalid(
            "offset",
            format!("must be finite, got {offset}"),
        ));
    }
    Ok(HalfSpace {
        block,
        normal,
        offset,
    })
}

impl Region for HalfSpace {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        let x = batch.block(self.block);
        let w = row_tensor(&self.normal, x, "half-space region")?;
        let dot = x.broadcast_mul(&w)?.sum(1)?;
        float(dot.le(self.offset)?, batch)
    }
    fn describe(&self) -> String {
        format!(
            "{:?} · {} ≤ {}",
            self.normal,
            self.block.name(),
            self.offset
        )
    }
}

/// `{|x_j| ≥ δ}` (or `< δ` when `below`) for each component `j` of a block: a component
/// region.
#[derive(Clone, Copy, Debug)]
pub struct Abs {
    block: Block,
    delta: f64,
    below: bool,
}

/// `{|x_j| ≥ δ}` for each component of `block`, a `(rows, width)` mask; `δ` finite and
/// positive.
///
/// ```
/// use suffice::prelude::*;
/// let batch = Dataset::from_rows(&[[0.0f32]; 2], &[[0.0f32]; 2], &[[0.05f32, 2.0], [-0.3, 0.0]])?
///     .batch(&[0, 1], &candle_core::Device::Cpu)?;
/// let k = abs_at_least(Block::Target, 0.1)?;
/// assert_eq!(k.mask(&batch)?.to_vec2::<f32>()?, [[0.0, 1.0], [1.0, 0.0]]);
/// // One component only: the region of small x components.
/// let small_x = abs_below(Block::Target, 0.1)?.and(components(Block::Target, [0])?);
/// assert_eq!(small_x.mask(&batch)?.to_vec2::<f32>()?, [[1.0, 0.0], [0.0, 0.0]]);
/// # Ok::<(), suffice::Error>(())
/// ```
pub fn abs_at_least(block: Block, delta: f64) -> Result<Abs> {
    check_delta("delta", delta)?;
    Ok(Abs {
        block,
        delta,
        below: false,
    })
}

/// `{|x_j| < δ}` for each component of `block`, the complement of [`abs_at_least`].
pub fn abs_below(block: Block, delta: f64) -> Result<Abs> {
    check_delta("delta", delta)?;
    Ok(Abs {
        block,
        delta,
        below: true,
    })
}

impl Region for Abs {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        threshold(
            &batch.block(self.block).abs()?,
            self.delta,
            self.below,
            batch,
        )
    }
    fn describe(&self) -> String {
        format!(
            "|{}_j| {} {}",
            self.block.name(),
            op(self.below),
            self.delta
        )
    }
}

/// Chosen components of a block, in every row: a `(rows, width)` mask with ones in the
/// chosen columns.
#[derive(Clone, Debug)]
pub struct Components {
    block: Block,
    columns: Vec<usize>,
}

/// The components `columns` of `block` (0-based); at least one, no repeats. A column past
/// the block's width is a shape error when the mask is made.
pub fn components(block: Block, columns: impl Into<Vec<usize>>) -> Result<Components> {
    let columns = columns.into();
    if columns.is_empty() {
        return Err(Error::invalid("columns", "name at least one component"));
    }
    for (i, c) in columns.iter().enumerate() {
        if columns[..i].contains(c) {
            return Err(Error::invalid(
                format!("columns[{i}]"),
                format!("column {c} is named twice"),
            ));
        }
    }
    Ok(Components { block, columns })
}

impl Region for Components {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        let x = batch.block(self.block);
        let width = x.dim(1)?;
        let mut row = vec![0f32; width];
        for &c in &self.columns {
            *row.get_mut(c).ok_or_else(|| Error::Shape {
                context: "components region".into(),
                reason: format!(
                    "column {c} of {} which has {width} columns",
                    self.block.name()
                ),
            })? = 1.0;
        }
        let row = Tensor::from_vec(row, (1, width), batch.device())?;
        let m = row.broadcast_as((batch.len(), width))?.contiguous()?;
        Ok(m.to_dtype(batch.target().dtype())?)
    }
    fn describe(&self) -> String {
        format!("{} columns {:?}", self.block.name(), self.columns)
    }
}

/// The intersection of regions.
#[derive(Clone)]
pub struct And(pub Vec<SharedRegion>);

/// The union of regions.
#[derive(Clone)]
pub struct Or(pub Vec<SharedRegion>);

/// The complement of a region.
#[derive(Clone)]
pub struct Not(pub SharedRegion);

/// A row mask `(rows,)` as a column `(rows, 1)`, so that it broadcasts over components.
fn as_column(m: &Tensor) -> Result<Tensor> {
    Ok(if m.rank() == 1 {
        m.unsqueeze(1)?
    } else {
        m.clone()
    })
}

fn fold(parts: &[SharedRegion], batch: &Batch, union: bool) -> Result<Tensor> {
    let mut acc: Option<Tensor> = None;
    for r in parts {
        let m = r.mask(batch)?;
        acc = Some(match acc {
            None => m,
            // Row and component regions combine component by component.
            Some(a) if a.rank() != m.rank() => {
                let (a, m) = (as_column(&a)?, as_column(&m)?);
                if union {
                    a.broadcast_maximum(&m)?
                } else {
                    a.broadcast_mul(&m)?
                }
            }
            Some(a) if union => a.maximum(&m)?,
            Some(a) => a.mul(&m)?,
        });
    }
    match acc {
        Some(a) => Ok(a),
        // The empty intersection is everything, the empty union nothing.
        None if union => Ok(Tensor::zeros(
            batch.len(),
            batch.target().dtype(),
            batch.device(),
        )?),
        None => Everywhere.mask(batch),
    }
}

fn join(parts: &[SharedRegion], sep: &str) -> String {
    let s: Vec<String> = parts
        .iter()
        .map(|r| format!("({})", r.describe()))
        .collect();
    s.join(sep)
}

impl Region for And {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        fold(&self.0, batch, false)
    }
    fn describe(&self) -> String {
        join(&self.0, " and ")
    }
}

impl Region for Or {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        fold(&self.0, batch, true)
    }
    fn describe(&self) -> String {
        join(&self.0, " or ")
    }
}

impl Region for Not {
    fn mask(&self, batch: &Batch) -> Result<Tensor> {
        Ok(self.0.mask(batch)?.affine(-1.0, 1.0)?)
    }
    fn describe(&self) -> String {
        format!("not ({})", self.0.describe())
    }
}
