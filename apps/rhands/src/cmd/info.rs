//! `rhands info`: the machine, the tensor engine and the precision `auto` resolves to.

use anyhow::Result;
use rh_nets::device::{self, Precision, Runtime};

/// Print the machine, tensor engine, devices and the resolved precision as JSON.
#[derive(clap::Args)]
pub struct Args {}

/// The CPU model name with its vector units (e.g. "AMD EPYC (AVX2, FMA)") and the logical core
/// count, as every benchmark table names the machine (Linux /proc/cpuinfo; "unknown" elsewhere).
pub fn machine() -> (String, usize) {
    let (model, cores) = cpu_model();
    let units = device::cpu_vector_units();
    let units = if units.is_empty() { "no AVX2".to_string() } else { units.join(", ") };
    (format!("{model} ({units})"), cores)
}

/// The CPU model name and logical core count.
fn cpu_model() -> (String, usize) {
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|m| m.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    (model, std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1))
}

pub fn run(_args: Args) -> Result<()> {
    let (cpu, cores) = cpu_model();
    let auto = Runtime::resolve(Precision::Auto);
    let info = serde_json::json!({
        "rhands": env!("CARGO_PKG_VERSION"),
        "cpu": cpu,
        "cores": cores,
        "cpu_vector_units": device::cpu_vector_units(),
        "cpu_native_bf16": device::cpu_has_native_bf16(),
        "torch": device::TORCH_VERSION,
        "torch_lib": device::torch_lib_dir(),
        "torch_threads": tch::get_num_threads(),
        "openmp_wait": rh_core::openmp::wait_settings(),
        "cuda_available": tch::Cuda::is_available(),
        "cuda_devices": tch::Cuda::device_count(),
        "auto_device": format!("{:?}", auto.device),
        "auto_precision": format!("{:?}", auto.kind),
        "default_student_decoder": rh_nets::student::Decoder::machine_default().name(),
    });
    println!("{}", serde_json::to_string_pretty(&info)?);
    Ok(())
}
