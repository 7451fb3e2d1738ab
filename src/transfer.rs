//! Moving numbers between a tensor's device and the host.
//!
//! Reads copy to the host first and cast there, and writes cast on the host and copy once:
//! no `f64` tensor is made on the device (Metal has none), and a read is one transfer.

use crate::error::Result;
use candle_core::{DType, Device, Shape, Tensor};

/// The values of `t`, flattened, as `f64` on the host.
pub(crate) fn to_host(t: &Tensor) -> Result<Vec<f64>> {
    let t = t.flatten_all()?.to_device(&Device::Cpu)?;
    Ok(match t.dtype() {
        DType::F64 => t.to_vec1::<f64>()?,
        DType::F32 => t.to_vec1::<f32>()?.into_iter().map(f64::from).collect(),
        _ => t.to_dtype(DType::F64)?.to_vec1::<f64>()?,
    })
}

/// The one value of `t` (any shape with one element) as `f64` on the host.
pub(crate) fn scalar(t: &Tensor) -> Result<f64> {
    match to_host(t)?.as_slice() {
        [v] => Ok(*v),
        v => Err(crate::error::Error::Shape {
            context: "a scalar".into(),
            reason: format!("{} values", v.len()),
        }),
    }
}

/// `values` as a tensor of `shape` with `like`'s dtype, on `like`'s device.
pub(crate) fn from_host(values: &[f64], shape: impl Into<Shape>, like: &Tensor) -> Result<Tensor> {
    let dev = like.device();
    Ok(match like.dtype() {
        DType::F64 => Tensor::from_slice(values, shape, dev)?,
        DType::F32 => {
            let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
            Tensor::from_vec(v, shape, dev)?
        }
        other => {
            let v: Vec<f32> = values.iter().map(|&x| x as f32).collect();
            Tensor::from_vec(v, shape, dev)?.to_dtype(other)?
        }
    })
}

/// The first non-finite entry of a float tensor, as its flat index.
pub(crate) fn first_non_finite(t: &Tensor) -> Result<Option<usize>> {
    Ok(match t.dtype() {
        DType::F64 => t
            .flatten_all()?
            .to_vec1::<f64>()?
            .iter()
            .position(|v| !v.is_finite()),
        DType::F32 | DType::F16 | DType::BF16 => t
            .flatten_all()?
            .to_dtype(DType::F32)?
            .to_vec1::<f32>()?
            .iter()
            .position(|v| !v.is_finite()),
        _ => None,
    })
}
