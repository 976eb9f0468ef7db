//! Which backend a native command computes on: `--device cpu|wgpu[:N]|tch` everywhere, and
//! `--devices` for data-parallel training. A device that is not there is an error before any
//! work starts.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    /// burn-flex, pure Rust (the default).
    Cpu,
    /// burn-wgpu: Vulkan, Metal or DX12 (the `wgpu` feature).
    Wgpu,
    /// burn-tch: LibTorch's CPU kernels (the `tch` feature).
    Tch,
}

/// One device: a backend and, for wgpu, the adapter's index in enumeration order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DeviceSpec {
    pub backend: Backend,
    pub index: usize,
}

impl DeviceSpec {
    pub const CPU: DeviceSpec = DeviceSpec {
        backend: Backend::Cpu,
        index: 0,
    };
}

impl fmt::Display for DeviceSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.backend {
            Backend::Cpu => write!(f, "cpu"),
            Backend::Tch => write!(f, "tch"),
            Backend::Wgpu => write!(f, "wgpu:{}", self.index),
        }
    }
}

impl FromStr for DeviceSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let (name, index) = match s.split_once(':') {
            Some((n, i)) => (
                n,
                i.parse::<usize>()
                    .map_err(|_| format!("device '{s}': the index must be a number"))?,
            ),
            None => (s, 0),
        };
        let backend = match name {
            "cpu" => Backend::Cpu,
            "wgpu" => Backend::Wgpu,
            "tch" => Backend::Tch,
            _ => return Err(format!("unknown device '{s}' (cpu, wgpu, wgpu:N or tch)")),
        };
        if backend != Backend::Wgpu && index != 0 {
            return Err(format!(
                "device '{s}': only wgpu has numbered devices (use --devices {name}:K for K replicas)"
            ));
        }
        Ok(DeviceSpec { backend, index })
    }
}

/// Data-parallel devices: `cpu:K` or `tch:K` (K replicas on the CPU, one thread each) or a
/// comma list of devices such as `wgpu:0,wgpu:1`.
pub fn parse_devices(s: &str) -> Result<Vec<DeviceSpec>, String> {
    for (prefix, backend) in [("cpu:", Backend::Cpu), ("tch:", Backend::Tch)] {
        if let Some(k) = s.strip_prefix(prefix) {
            let k: usize = k
                .parse()
                .map_err(|_| format!("--devices {s}: {prefix}K wants a replica count"))?;
            if !(1..=64).contains(&k) {
                return Err(format!("--devices {s}: between 1 and 64 CPU replicas"));
            }
            return Ok(vec![DeviceSpec { backend, index: 0 }; k]);
        }
    }
    let specs = s
        .split(',')
        .map(|p| p.trim().parse::<DeviceSpec>())
        .collect::<Result<Vec<_>, _>>()?;
    if specs.is_empty() {
        return Err("--devices is empty".into());
    }
    if specs.iter().any(|d| d.backend != specs[0].backend) {
        return Err(format!("--devices {s}: all devices must use one backend"));
    }
    for (i, d) in specs.iter().enumerate() {
        if d.backend == Backend::Wgpu && specs[..i].contains(d) {
            return Err(format!("--devices {s}: {d} is listed twice"));
        }
    }
    Ok(specs)
}

/// The devices a training run on `device` with `threads` threads (default: all cores) and
/// batches of `batch` uses:
/// on the CPU backend, one single-threaded replica per thread (at most one per sample), which
/// share BatchNorm statistics and so train as one device would. Two threads inside each of
/// burn-flex's operations gained 1.0-1.15x over one; two replicas gain 1.8x. Other backends
/// keep their one device.
pub fn training_devices(
    device: DeviceSpec,
    threads: Option<usize>,
    batch: usize,
) -> Vec<DeviceSpec> {
    if device.backend == Backend::Cpu {
        let threads =
            threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
        vec![device; threads.clamp(1, batch.max(1))]
    } else {
        vec![device]
    }
}

/// `--devices`, parsed by [`parse_devices`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DeviceList(pub Vec<DeviceSpec>);

impl FromStr for DeviceList {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        parse_devices(s).map(DeviceList)
    }
}

/// Opens a device (without autodiff), checking that it exists.
pub fn open(spec: DeviceSpec) -> Result<Device, String> {
    match spec.backend {
        Backend::Cpu => Ok(Device::flex()),
        Backend::Wgpu => open_wgpu(spec.index),
        Backend::Tch => open_tch(),
    }
}

/// What the device is, for logs: `wgpu:0 (llvmpipe (LLVM 15.0.6, 256 bits), vulkan)`.
pub fn describe(spec: DeviceSpec, device: &Device) -> String {
    #[cfg(feature = "wgpu")]
    if spec.backend == Backend::Wgpu {
        if let Some(id) = device.identity() {
            return format!("{spec} ({}, {})", id.name, id.fingerprint);
        }
    }
    let _ = device;
    spec.to_string()
}

#[cfg(feature = "wgpu")]
fn open_wgpu(index: usize) -> Result<Device, String> {
    use burn::tensor::DeviceType;
    // Adapter discovery can panic inside the driver stack where no Vulkan loader exists.
    let found = std::panic::catch_unwind(|| {
        Device::enumerate(DeviceType::Wgpu)
            .into_iter()
            .collect::<Vec<_>>()
    })
    .unwrap_or_default();
    if found.is_empty() {
        return Err(
            "--device wgpu: no GPU adapter found (install a Vulkan driver, e.g. mesa-vulkan-drivers for lavapipe)".into(),
        );
    }
    found.get(index).cloned().ok_or_else(|| {
        format!(
            "--device wgpu:{index}: there are {} wgpu adapter(s), numbered from 0",
            found.len()
        )
    })
}

#[cfg(not(feature = "wgpu"))]
fn open_wgpu(_index: usize) -> Result<Device, String> {
    Err("this build has no wgpu backend: rebuild with --features wgpu".into())
}

#[cfg(feature = "tch")]
#[allow(deprecated)] // burn-tch is deprecated upstream; it is kept here for PyTorch's CPU kernels
fn open_tch() -> Result<Device, String> {
    Ok(Device::libtorch())
}

#[cfg(not(feature = "tch"))]
fn open_tch() -> Result<Device, String> {
    Err("this build has no LibTorch backend: rebuild with --features tch (see README)".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_parse_and_bad_ones_are_refused() {
        assert_eq!("cpu".parse::<DeviceSpec>(), Ok(DeviceSpec::CPU));
        let w: DeviceSpec = "wgpu:3".parse().unwrap();
        assert_eq!((w.backend, w.index), (Backend::Wgpu, 3));
        for bad in ["gpu", "cpu:1", "wgpu:x", "", "wgpu:-1"] {
            assert!(bad.parse::<DeviceSpec>().is_err(), "{bad}");
        }
        assert_eq!(parse_devices("cpu:2").unwrap(), vec![DeviceSpec::CPU; 2]);
        assert_eq!(parse_devices("wgpu:0,wgpu:1").unwrap().len(), 2);
        assert_eq!(parse_devices("tch:2").unwrap()[1].backend, Backend::Tch);
        for bad in ["cpu:0", "cpu:x", "wgpu:0,wgpu:0", "wgpu:0,cpu", "cpu:65"] {
            assert!(parse_devices(bad).is_err(), "{bad}");
        }
    }
}
