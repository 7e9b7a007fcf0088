//! `rhands metrics A B [--mask M]`: MSE, PSNR and SSIM of two images on display values.

use std::path::PathBuf;

use anyhow::{Context, Result};
use rh_core::{io, metrics};

/// Compare two images. PNG values are taken as stored divided by 255 (65535 for 16-bit), with no
/// linearisation; EXR and HDR images go through the rhands tone map first
/// (sRGB curve of the linear value clamped to [0, 1], exposure 1). SSIM is Wang et al. 2004:
/// 11×11 Gaussian window, σ = 1.5, K1 = 0.01, K2 = 0.03, data range 1, mean over valid windows
/// and channels.
#[derive(clap::Args)]
pub struct Args {
    /// First image (.png, .exr or .hdr).
    a: PathBuf,
    /// Second image, same size.
    b: PathBuf,
    /// Optional mask PNG (same size; pixels > 0.5 count). MSE is over masked pixels and SSIM over
    /// window centres inside the mask.
    #[arg(long)]
    mask: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    let a = io::read_display(&args.a)?;
    let b = io::read_display(&args.b)?;
    let mask = args.mask.as_deref().map(io::read_gray).transpose()?;
    let m = metrics::compare(&a, &b, mask.as_ref())
        .with_context(|| format!("comparing {} and {}", args.a.display(), args.b.display()))?;
    println!("{}", serde_json::to_string(&m)?);
    Ok(())
}
