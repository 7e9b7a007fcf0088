//! `rhands eval`: evaluates trained runs (teacher, GGX) on a capture's held-out poses and lights
//! and writes `EVAL/metrics.json`, `EVAL/table.md` (like the paper's Table 1) and every
//! tone-mapped prediction, ground truth and mask as PNG (see `rh_train::eval`).

use std::path::PathBuf;

use anyhow::{Context, Result};

/// Evaluate trained runs on held-out poses and lights (MSE ×10⁻³ and SSIM on tone-mapped images
/// within the mask).
#[derive(clap::Args)]
pub struct Args {
    /// A run folder from `rhands train` (repeat for several methods).
    #[arg(long = "run", required = true)]
    runs: Vec<PathBuf>,
    /// Capture folder (from `rhands stage capture`).
    #[arg(long)]
    capture: PathBuf,
    /// Output folder: metrics.json, table.md, images/<seq>/<frame>_<cam>_<light>_{pred_<method>,gt,mask}.png.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(a: Args) -> Result<()> {
    let capture = rh_stage::Capture::open(&a.capture).with_context(|| format!("opening {}", a.capture.display()))?;
    let keys = rh_train::SampleSource::keys(&capture, rh_train::Split::Test);
    let bar = super::progress((keys.len() * a.runs.len()) as u64, "eval");
    let report = rh_train::eval::evaluate(&a.runs, &a.capture, &a.out, &|n| bar.inc(n))
        .with_context(|| format!("evaluating into {}", a.out.display()))?;
    bar.finish_and_clear();
    print!("{}", rh_train::eval::table(&report));
    println!("wrote {} and {}", a.out.join("metrics.json").display(), a.out.join("table.md").display());
    Ok(())
}
