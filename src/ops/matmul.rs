//! A matrix product for user models, with the thread count looked up once.
//!
//! candle 0.11's CPU matmul asks the kernel for the CPU topology (it reads
//! `/proc/cpuinfo`) on every product unless `RAYON_NUM_THREADS` is set: about 40 µs per
//! call on the development machine, several times the product itself for small models.
//! [`matmul`] is the same `gemm` product with the count cached; its backward is two more
//! of them. Other devices and types, and batched products, go to candle's `matmul`.

use super::{fusable, matrix, values};
use crate::kernels::{View, matmul as gemm_product};
use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};

/// `op(a) · op(b)`, `op` the transpose where the flag says so.
struct Product {
    ta: bool,
    tb: bool,
}

impl Product {
    fn view<'a>(data: &'a [f32], l: &Layout, t: bool) -> candle_core::Result<View<'a>> {
        let (r, c) = matrix(l, "suffice-matmul")?;
        let v = View::rows(data, r, c);
        Ok(if t { v.t() } else { v })
    }
}

impl CustomOp2 for Product {
    fn name(&self) -> &'static str {
        "suffice-matmul"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let op = self.name();
        let a = Self::view(values(s1, l1, op)?, l1, self.ta)?;
        let b = Self::view(values(s2, l2, op)?, l2, self.tb)?;
        let mut out = vec![0.0f32; a.rows * b.cols];
        gemm_product(&mut out, a, b, false)?;
        Ok((CpuStorage::F32(out), Shape::from((a.rows, b.cols))))
    }
    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        g: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let g = g.contiguous()?;
        // Written for the plain product (the only one with a backward): ∂a = g bᵀ, ∂b = aᵀ g.
        let ga = a
            .track_op()
            .then(|| {
                g.apply_op2_no_bwd(
                    b,
                    &Product {
                        ta: false,
                        tb: true,
                    },
                )
            })
            .transpose()?;
        let gb = b
            .track_op()
            .then(|| {
                a.apply_op2_no_bwd(
                    &g,
                    &Product {
                        ta: true,
                        tb: false,
                    },
                )
            })
            .transpose()?;
        Ok((ga, gb))
    }
}

/// `a · b` for matrices `a` `(m, k)` and `b` `(k, n)`: what `a.matmul(b)` gives, with the
/// thread count looked up once instead of at every call (see the module docs). Use it in
/// a hand-written candle model; [`Mlp`](crate::model::Mlp) and [`linear_forward`](super::linear_forward)
/// already avoid the lookup.
///
/// ```
/// use candle_core::{Device, Tensor};
/// let a = Tensor::new(&[[1f32, 2.], [3., 4.]], &Device::Cpu)?;
/// let b = Tensor::new(&[[5f32], [6.]], &Device::Cpu)?;
/// assert_eq!(suffice::ops::matmul(&a, &b)?.to_vec2::<f32>()?, [[17.], [39.]]);
/// # Ok::<(), candle_core::Error>(())
/// ```
pub fn matmul(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    if fusable(&[a, b]) && a.rank() == 2 && b.rank() == 2 {
        if a.dim(1)? != b.dim(0)? {
            // candle's own message for the mismatch.
            return a.matmul(b);
        }
        a.contiguous()?.apply_op2(
            &b.contiguous()?,
            Product {
                ta: false,
                tb: false,
            },
        )
    } else {
        a.matmul(b)
    }
}
