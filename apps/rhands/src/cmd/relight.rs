//! `rhands relight` (being written).

use anyhow::Result;

/// Relight a scene with a trained run.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_a: Args) -> Result<()> {
    anyhow::bail!("rhands relight is being written")
}
