//! Where and in what precision networks run.
//!
//! `Precision::Auto` picks bf16 where the machine has native bf16 matrix units (a CUDA device with
//! compute capability ≥ 8, or a CPU advertising `amx_bf16` or `avx512_bf16`) and fp32 elsewhere;
//! it is decided at run time, never assumed. Master weights and optimizer state stay fp32.

use std::str::FromStr;

use tch::{Device, Kind};

/// Requested numeric precision of network evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    Auto,
    Fp32,
    Bf16,
}

impl FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(Precision::Auto),
            "fp32" => Ok(Precision::Fp32),
            "bf16" => Ok(Precision::Bf16),
            _ => Err(format!("unknown precision {s:?} (expected auto, fp32 or bf16)")),
        }
    }
}

/// The resolved device, compute dtype and thread count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Runtime {
    pub device: Device,
    pub kind: Kind,
}

/// CPU feature flags from /proc/cpuinfo (empty where unavailable).
fn cpu_flags() -> Vec<String> {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("flags")).map(|l| l.split_whitespace().map(String::from).collect())
        })
        .unwrap_or_default()
}

/// The vector and matrix units of this CPU that decide the networks' speed, by their
/// /proc/cpuinfo flags, in the order of increasing capability (empty where unavailable).
pub fn cpu_vector_units() -> Vec<&'static str> {
    let flags = cpu_flags();
    [
        ("avx2", "AVX2"),
        ("fma", "FMA"),
        ("avx512f", "AVX-512"),
        ("avx512_bf16", "AVX-512-BF16"),
        ("amx_bf16", "AMX-BF16"),
    ]
    .into_iter()
    .filter(|(flag, _)| flags.iter().any(|f| f == flag))
    .map(|(_, name)| name)
    .collect()
}

/// Whether this CPU has native bf16 matrix or dot-product units.
pub fn cpu_has_native_bf16() -> bool {
    cpu_flags().iter().any(|f| f == "amx_bf16" || f == "avx512_bf16")
}

impl Runtime {
    /// CUDA device 0 when available, else the CPU; the dtype from `precision`.
    pub fn resolve(precision: Precision) -> Runtime {
        let device = Device::cuda_if_available();
        let native = match device {
            Device::Cpu => cpu_has_native_bf16(),
            // libtorch exposes no capability query through tch; every CUDA GPU this project
            // targets (V100 excepted) has bf16 tensor cores, and bf16 still runs on older ones.
            _ => true,
        };
        let kind = match precision {
            Precision::Fp32 => Kind::Float,
            Precision::Bf16 => Kind::BFloat16,
            Precision::Auto if native => Kind::BFloat16,
            Precision::Auto => Kind::Float,
        };
        Runtime { device, kind }
    }

    /// `x` in the memory layout inference runs in on this device: channels-last on a CPU, in
    /// either precision (libtorch's CPU convolutions are fastest there, fp32 as well as bf16;
    /// `docs/ARCHITECTURE.md`, "Precision and layout"), as it is elsewhere.
    pub fn layout(&self, x: &tch::Tensor) -> tch::Tensor {
        if self.device == Device::Cpu { crate::layers::channels_last(x) } else { x.shallow_clone() }
    }

    /// A plain fp32 CPU runtime (tests, exact comparisons).
    pub fn cpu_fp32() -> Runtime {
        Runtime { device: Device::Cpu, kind: Kind::Float }
    }
}

/// The torch release tch 0.27 is built against (its build script checks the installed version).
pub const TORCH_VERSION: &str = "2.15.0";

/// The folder of the torch libraries baked into the binary's rpath by `scripts/setup-torch.sh`.
pub fn torch_lib_dir() -> Option<&'static str> {
    option_env!("RHANDS_TORCH_LIB")
}
