//! Where tensors live: a device named in a spec or on the command line.

use crate::error::{Error, Result};
use candle_core::Device;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A device by name: `"cpu"`, `"cuda:N"` (`"cuda"` is `cuda:0`) or `"metal"`.
///
/// CUDA and Metal need the crate's `cuda` or `metal` feature; without it,
/// [`DeviceSpec::open`] says so instead of failing inside candle.
///
/// ```
/// use suffice::device::DeviceSpec;
/// assert_eq!("cuda:1".parse::<DeviceSpec>()?, DeviceSpec::Cuda(1));
/// assert_eq!(DeviceSpec::Cpu.to_string(), "cpu");
/// assert!("tpu".parse::<DeviceSpec>().is_err());
/// assert!(DeviceSpec::Cpu.open()?.is_cpu());
/// # Ok::<(), suffice::Error>(())
/// ```
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub enum DeviceSpec {
    /// The host.
    #[default]
    Cpu,
    /// The CUDA GPU with this ordinal.
    Cuda(usize),
    /// The (first) Metal GPU.
    Metal,
}

impl DeviceSpec {
    /// The candle device, or an error naming what this build lacks.
    pub fn open(self) -> Result<Device> {
        let unavailable = |feature: &str, e: Option<candle_core::Error>| {
            Error::invalid(
                "device",
                match e {
                    Some(e) => format!("{self} is not available: {e}"),
                    None => format!(
                        "{self} needs suffice built with the `{feature}` feature \
                         (cargo build --features {feature})"
                    ),
                },
            )
        };
        match self {
            DeviceSpec::Cpu => Ok(Device::Cpu),
            DeviceSpec::Cuda(n) if cfg!(feature = "cuda") => {
                Device::new_cuda(n).map_err(|e| unavailable("cuda", Some(e)))
            }
            DeviceSpec::Metal if cfg!(feature = "metal") => {
                Device::new_metal(0).map_err(|e| unavailable("metal", Some(e)))
            }
            DeviceSpec::Cuda(_) => Err(unavailable("cuda", None)),
            DeviceSpec::Metal => Err(unavailable("metal", None)),
        }
    }
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceSpec::Cpu => write!(f, "cpu"),
            DeviceSpec::Cuda(n) => write!(f, "cuda:{n}"),
            DeviceSpec::Metal => write!(f, "metal"),
        }
    }
}

impl FromStr for DeviceSpec {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        let bad = || {
            Error::invalid(
                "device",
                format!("expected \"cpu\", \"cuda:N\" or \"metal\", got \"{s}\""),
            )
        };
        match s {
            "cpu" => Ok(DeviceSpec::Cpu),
            "cuda" => Ok(DeviceSpec::Cuda(0)),
            "metal" => Ok(DeviceSpec::Metal),
            _ => match s.strip_prefix("cuda:") {
                Some(n) if !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()) => {
                    n.parse().map(DeviceSpec::Cuda).map_err(|_| bad())
                }
                _ => Err(bad()),
            },
        }
    }
}

impl TryFrom<String> for DeviceSpec {
    type Error = String;
    fn try_from(s: String) -> std::result::Result<Self, String> {
        s.parse().map_err(|e: Error| match e {
            Error::InvalidParameter { reason, .. } => reason,
            other => other.to_string(),
        })
    }
}

impl From<DeviceSpec> for String {
    fn from(d: DeviceSpec) -> String {
        d.to_string()
    }
}
