//! CPU `f32` building blocks of the crate's candle operations (`ops/`) and host paths:
//! plain slice loops only, a bounds-checked matrix product on the `gemm` crate (the one
//! candle's CPU matmul uses), vector-unit dispatch, a helper thread, buffer pools.

mod pair;
mod pool;

pub(crate) use pair::pair;
pub(crate) use pool::Pool;

/// A read-only strided matrix view: element `(r, c)` is `data[r * rs + c * cs]`.
#[derive(Clone, Copy)]
pub(crate) struct View<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub rs: usize,
    pub cs: usize,
}

impl<'a> View<'a> {
    /// A contiguous row-major `(rows, cols)` matrix.
    pub fn rows(data: &'a [f32], rows: usize, cols: usize) -> Self {
        View {
            data,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }

    /// The transpose, without copying.
    pub fn t(self) -> Self {
        View {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
        }
    }

    fn fits(&self) -> bool {
        self.rows == 0
            || self.cols == 0
            || (self.rows - 1) * self.rs + (self.cols - 1) * self.cs < self.data.len()
    }
}

/// The thread count candle's matmul would use (`RAYON_NUM_THREADS`, else the physical
/// cores), looked up once: candle 0.11 re-reads the CPU topology from the kernel's files on
/// every lookup, which cost the small problems up to 3× their step time.
pub(crate) fn threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(candle_core::utils::get_num_threads)
}

/// `dst = a · b` (or `dst += a · b` with `accumulate`), `dst` row-major `(a.rows, b.cols)`.
/// Threads as candle's matmul does (`RAYON_NUM_THREADS`).
pub(crate) fn matmul(
    dst: &mut [f32],
    a: View,
    b: View,
    accumulate: bool,
) -> candle_core::Result<()> {
    let threads = threads();
    let parallelism = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    product(dst, a, b, accumulate, parallelism)
}

/// [`matmul`] on the calling thread only: for small products, where handing work to
/// other threads costs more than it saves.
pub(crate) fn matmul_serial(
    dst: &mut [f32],
    a: View,
    b: View,
    accumulate: bool,
) -> candle_core::Result<()> {
    product(dst, a, b, accumulate, gemm::Parallelism::None)
}

/// `a · b` on the calling thread, into a fresh buffer that is never zero-filled: `gemm`
/// writes every element without reading it, so a fill would be one more pass.
pub(crate) fn product_new(a: View, b: View) -> candle_core::Result<Vec<f32>> {
    let len = a.rows * b.cols;
    let mut dst: Vec<f32> = Vec::with_capacity(len);
    product_uninit(&mut dst.spare_capacity_mut()[..len], a, b)?;
    // SAFETY: `product_uninit` returned `Ok`, so it initialised all `len` elements.
    unsafe { dst.set_len(len) };
    Ok(dst)
}

/// `a · b` on the calling thread into `dst` (row-major `(a.rows, b.cols)`), which need
/// not be initialised; on `Ok` all of it is, and is returned as values.
pub(crate) fn product_uninit<'d>(
    dst: &'d mut [std::mem::MaybeUninit<f32>],
    a: View,
    b: View,
) -> candle_core::Result<&'d mut [f32]> {
    let len = dst.len();
    if narrow(a, b) {
        let t = product_new(b.t(), a.t())?;
        if t.len() != len {
            candle_core::bail!("matmul: {} values into {len} elements", t.len());
        }
        let (m, n) = (a.rows, b.cols);
        for (r, row) in dst.chunks_exact_mut(n).enumerate() {
            for (j, d) in row.iter_mut().enumerate() {
                d.write(t[j * m + r]);
            }
        }
    } else {
        // SAFETY: `dst` holds `len` writable elements (`MaybeUninit<f32>` has `f32`'s
        // layout), and with `accumulate` off the product writes each of them before
        // anything reads it.
        unsafe {
            product_raw(
                dst.as_mut_ptr().cast(),
                len,
                a,
                b,
                false,
                gemm::Parallelism::None,
            )?
        };
    }
    // SAFETY: every element was written above (`product_raw` returned `Ok`, or the loop
    // wrote `len / n` rows of `n`, `len` being `m · n` as checked).
    Ok(unsafe { std::slice::from_raw_parts_mut(dst.as_mut_ptr().cast(), len) })
}

/// Below this many columns a row-major product's rows are shorter than one AVX-512
/// register (16 `f32` lanes): `gemm` vectorises along them, so a 3-wide output layer or
/// the weight gradient of an 8-wide input used a fifth to a half of each vector.
const NARROW: usize = 16;

/// Whether `a · b` is computed as `(bᵀ · aᵀ)ᵀ`: its rows are narrow, it has enough of
/// them to fill a vector, and `a` is column-major (a weight gradient's `gᵀ`), so `gemm`
/// reads it as it is. A row-major `a` (an output layer's input) it would copy into
/// panels first, which cost as much as the lanes saved (measured). Each element is the
/// same sum over `k` in the same order (`gemm`'s depth blocks depend on `k` and the
/// cache only), so the bits do not change (`kernels::tests`).
fn narrow(a: View, b: View) -> bool {
    (1..NARROW).contains(&b.cols) && a.rows >= NARROW && a.rs == 1
}

/// The transpose of row-major `(rows, cols)` `m`, row-major.
fn transposed(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = Vec::with_capacity(m.len());
    for c in 0..cols {
        t.extend(m.iter().skip(c).step_by(cols.max(1)).take(rows));
    }
    t
}

fn product(
    dst: &mut [f32],
    a: View,
    b: View,
    accumulate: bool,
    parallelism: gemm::Parallelism,
) -> candle_core::Result<()> {
    if narrow(a, b) && dst.len() == a.rows * b.cols {
        let (m, n) = (a.rows, b.cols);
        let t = if accumulate {
            let mut t = transposed(dst, m, n);
            product(&mut t, b.t(), a.t(), true, parallelism)?;
            t
        } else {
            product_new(b.t(), a.t())?
        };
        for (j, col) in t.chunks_exact(m).enumerate() {
            dst.iter_mut()
                .skip(j)
                .step_by(n)
                .zip(col)
                .for_each(|(d, &v)| *d = v);
        }
        return Ok(());
    }
    // SAFETY: `dst` is an initialised, exclusively borrowed buffer of `dst.len()` values.
    unsafe { product_raw(dst.as_mut_ptr(), dst.len(), a, b, accumulate, parallelism) }
}

/// `dst = a · b` (or `+=`), `dst` row-major `(a.rows, b.cols)`; on `Ok` every element of
/// `dst` has been written.
///
/// # Safety
/// `dst` must be valid for writes of `len` `f32`s and not alias `a` or `b`; with
/// `accumulate` it must also be initialised (the product reads it).
unsafe fn product_raw(
    dst: *mut f32,
    len: usize,
    a: View,
    b: View,
    accumulate: bool,
    parallelism: gemm::Parallelism,
) -> candle_core::Result<()> {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    if b.rows != k || len != m * n || !a.fits() || !b.fits() {
        candle_core::bail!(
            "matmul: shapes ({m}, {k}) · ({}, {n}) into {len} elements do not fit",
            b.rows,
        );
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            // SAFETY: the caller gives `len` writable elements.
            unsafe { std::ptr::write_bytes(dst, 0, len) };
        }
        return Ok(());
    }
    // SAFETY: every index the product reads or writes was checked above: `a` and `b`
    // cover their last element (`fits`) and `dst` holds exactly m × n row-major values
    // (the caller's promise), distinct from the operands. Without `accumulate` gemm
    // does not read `dst` and writes all of it.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst,
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            if accumulate { 1.0 } else { 0.0 },
            1.0,
            false,
            false,
            false,
            parallelism,
        );
    }
    Ok(())
}

/// A loop body to compile for the widest vector unit the CPU has. The crate builds for
/// baseline x86-64 (SSE2); `dispatch` re-compiles `run` with AVX-512 or AVX2 enabled and
/// picks at run time. Elementwise work only: every lane does the same IEEE operations,
/// so the results are the same bits on every path.
pub(crate) trait Kernel {
    /// The loop; implementations mark it `#[inline(always)]` so it inlines into the
    /// feature-enabled callers below.
    fn run(self);
}

/// Runs `k` on the widest available vector unit.
pub(crate) fn dispatch<K: Kernel>(k: K) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked on the line above).
            return unsafe { run_avx512(k) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked on the line above).
            return unsafe { run_avx2(k) };
        }
    }
    k.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn run_avx512<K: Kernel>(k: K) {
    k.run()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn run_avx2<K: Kernel>(k: K) {
    k.run()
}

/// `out += Σ_r coeffs[r] · rows[r]` for `rows` row-major `(coeffs.len(), out.len())`,
/// in row order: a matrix–vector product, vectorised across `out` so that each entry
/// adds its terms in the same order as a scalar loop over the rows would.
pub(crate) struct Axpys<'a> {
    pub rows: &'a [f32],
    pub coeffs: &'a [f32],
    pub out: &'a mut [f32],
}

impl Kernel for Axpys<'_> {
    #[inline(always)]
    fn run(self) {
        let w = self.out.len();
        if w == 0 {
            return;
        }
        for (row, &c) in self.rows.chunks_exact(w).zip(self.coeffs) {
            for (o, &v) in self.out.iter_mut().zip(row) {
                *o += c * v;
            }
        }
    }
}

/// `out += Σ_rows m` for a row-major matrix `m` of width `out.len()`; each column summed
/// in row order.
pub(crate) struct ColumnSums<'a> {
    pub m: &'a [f32],
    pub out: &'a mut [f32],
}

impl Kernel for ColumnSums<'_> {
    #[inline(always)]
    fn run(self) {
        let w = self.out.len().max(1);
        for row in self.m.chunks_exact(w) {
            for (s, &v) in self.out.iter_mut().zip(row) {
                *s += v;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn values(len: usize, seed: u64) -> Vec<f32> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5
            })
            .collect()
    }

    /// The product as `gemm` computes it for the row-major output directly.
    fn direct(a: View, b: View, start: &[f32], accumulate: bool) -> Vec<f32> {
        let mut d = start.to_vec();
        // SAFETY: `d` is an initialised buffer of `a.rows × b.cols` values.
        unsafe {
            product_raw(
                d.as_mut_ptr(),
                d.len(),
                a,
                b,
                accumulate,
                gemm::Parallelism::None,
            )
            .unwrap()
        };
        d
    }

    #[test]
    fn narrow_products_computed_transposed_give_the_bits_of_the_direct_product() {
        // The weight gradient of an 8-wide input, gᵀ · x, over as many rows as a batch
        // or a shard has (depths past 512 take more than one of gemm's depth blocks).
        for (m, k, n) in [(128, 256, 8), (128, 1024, 8), (128, 2047, 8), (64, 300, 15)] {
            let a_data = values(m * k, 1);
            let b_data = values(k * n, 2);
            let a = View::rows(&a_data, k, m).t();
            let b = View::rows(&b_data, k, n);
            assert!(narrow(a, b) && !narrow(View::rows(&a_data, m, k), b));
            let start = values(m * n, 3);
            for accumulate in [false, true] {
                let expect = direct(a, b, &start, accumulate);
                let mut got = start.clone();
                product(&mut got, a, b, accumulate, gemm::Parallelism::None).unwrap();
                let same = got
                    .iter()
                    .zip(&expect)
                    .all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "({m}, {k}, {n}), accumulate {accumulate}");
            }
            let fresh = product_new(a, b).unwrap();
            let expect = direct(a, b, &start, false);
            assert!(
                fresh
                    .iter()
                    .zip(&expect)
                    .all(|(x, y)| x.to_bits() == y.to_bits())
            );
        }
    }
}
