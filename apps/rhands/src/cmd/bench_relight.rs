//! `rhands bench relight` (being written).

use anyhow::Result;

/// Relight benchmark.
#[derive(clap::Args)]
pub struct Args {}

pub fn run(_a: &Args) -> Result<()> {
    anyhow::bail!("rhands bench relight is being written")
}
