//! The run-time backend choice: `auto | wgpu | cpu` (`--backend`, or `PACHS_BACKEND`).
//!
//! Burn 0.22 carries the backend in its `Device`, so the choice is a value, not a type. `cpu` is
//! Burn's `flex` backend (pure Rust, rayon + SIMD; ndarray is deprecated in 0.22 and Burn's
//! CubeCL `cpu` backend downloads LLVM at build time). `wgpu` needs the crate's `wgpu` feature
//! and an adapter (on CPU-only machines Mesa's lavapipe provides one). `auto` takes wgpu when it
//! is compiled in and an adapter answers, else the CPU, and says which in one log line.

use super::PolicyError;
use burn::tensor::Device;

/// Which backend to run the networks on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// wgpu if available, else the CPU.
    Auto,
    /// Burn's wgpu backend.
    Wgpu,
    /// Burn's flex CPU backend.
    Cpu,
    /// The fused WGSL proposal kernel on raw wgpu (inference only; `shaders/propose.wgsl` on
    /// GPUs, `shaders/propose_tiled.wgsl` on software rasterizers).
    Fused,
    /// Burn's (deprecated) ndarray CPU backend, for comparison benches; needs the crate's
    /// `ndarray` feature.
    Ndarray,
}

impl std::str::FromStr for BackendChoice {
    type Err = PolicyError;
    fn from_str(s: &str) -> Result<Self, PolicyError> {
        match s {
            "auto" => Ok(BackendChoice::Auto),
            "wgpu" => Ok(BackendChoice::Wgpu),
            "cpu" | "flex" => Ok(BackendChoice::Cpu),
            "ndarray" => Ok(BackendChoice::Ndarray),
            "fused" => Ok(BackendChoice::Fused),
            other => Err(PolicyError::Backend(format!(
                "unknown backend `{other}` (auto, fused, wgpu, cpu, ndarray)"
            ))),
        }
    }
}

impl BackendChoice {
    /// `PACHS_BACKEND` if set, else `Auto`.
    pub fn from_env() -> Result<BackendChoice, PolicyError> {
        match std::env::var("PACHS_BACKEND") {
            Ok(v) if !v.is_empty() => v.parse(),
            _ => Ok(BackendChoice::Auto),
        }
    }
}

/// A device and the name of its backend (`"cpu (flex)"`, `"wgpu"`).
#[derive(Clone, Debug)]
pub struct SelectedDevice {
    /// The Burn device.
    pub device: Device,
    /// The backend's name.
    pub name: &'static str,
}

#[cfg(feature = "wgpu")]
fn try_wgpu() -> Result<Device, PolicyError> {
    // Creating the device and running one op panics in Burn when no adapter exists: catch it.
    let r = std::panic::catch_unwind(|| {
        let device = Device::wgpu(burn::tensor::DeviceKind::DefaultDevice);
        let t = burn::tensor::Tensor::<1>::from_floats([1.0f32, 2.0], &device);
        let _ = super::sac::to_vec(t * 2.0);
        device
    });
    r.map_err(|p| {
        PolicyError::Backend(format!(
            "no usable wgpu adapter: {}",
            crate::util::panic_message(p.as_ref())
        ))
    })
}

#[cfg(not(feature = "wgpu"))]
fn try_wgpu() -> Result<Device, PolicyError> {
    Err(PolicyError::Backend(
        "this build has no wgpu backend (build with `--features wgpu`)".into(),
    ))
}

/// Says on stderr that `auto` chose the CPU, and why: the normal outcome on a machine without a
/// GPU, so in the words of a choice, not of a failure (`--backend wgpu` or `fused` report the
/// adapter's own message as the error it then is).
pub(crate) fn auto_fallback(why: &dyn std::fmt::Display) {
    let why = why.to_string();
    let why = why.strip_prefix("backend error: ").unwrap_or(&why);
    // The adapter's own message (a wgpu or Burn panic) is for `--backend wgpu` to show.
    let why = match why.find(": ") {
        Some(i) if why.starts_with("no usable wgpu adapter") => &why[..i],
        _ => why,
    };
    eprintln!("pachs: backend auto -> cpu (flex): {why}");
}

/// Resolves `choice` to a Burn device. `Auto` logs its decision to stderr. `Fused` is not a
/// Burn device (it is an inference kernel: see [`super::network::NetworkProposer::load`]) and is
/// refused here (training, Burn benches).
pub fn select(choice: BackendChoice) -> Result<SelectedDevice, PolicyError> {
    match choice {
        BackendChoice::Fused => Err(PolicyError::Backend(
            "the fused backend runs inference only (proposals and Q values); use cpu or wgpu here"
                .into(),
        )),
        BackendChoice::Cpu => Ok(SelectedDevice {
            device: Device::flex(),
            name: "cpu (flex)",
        }),
        BackendChoice::Wgpu => Ok(SelectedDevice {
            device: try_wgpu()?,
            name: "wgpu",
        }),
        // Deprecated in Burn 0.22 (flex replaces it): kept only to measure the two against each
        // other.
        #[cfg(feature = "ndarray")]
        #[allow(deprecated)]
        BackendChoice::Ndarray => Ok(SelectedDevice {
            device: Device::ndarray(),
            name: "cpu (ndarray)",
        }),
        #[cfg(not(feature = "ndarray"))]
        BackendChoice::Ndarray => Err(PolicyError::Backend(
            "this build has no ndarray backend (build with `--features ndarray`)".into(),
        )),
        BackendChoice::Auto => match try_wgpu() {
            Ok(device) => {
                eprintln!("pachs: backend auto -> wgpu");
                Ok(SelectedDevice {
                    device,
                    name: "wgpu",
                })
            }
            Err(e) => {
                auto_fallback(&e);
                Ok(SelectedDevice {
                    device: Device::flex(),
                    name: "cpu (flex)",
                })
            }
        },
    }
}
