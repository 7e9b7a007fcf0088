//! `rhands eval`: evaluates trained runs on a capture's held-out poses and lights (teacher, GGX:
//! `EVAL/metrics.json`, `EVAL/table.md` like the paper's Table 1, every tone-mapped prediction,
//! ground truth and mask as PNG, and the OLAT grids; see `rh_train::eval`) and, with
//! `--envmaps`, under held-out environment maps against the light stage's true ground truth
//! (every method: `EVAL/env/...`, see `rh_train::eval_env`).

use std::path::PathBuf;

use anyhow::{Context, Result};
use rh_eval::env_eval::EnvEvalOptions;

/// Evaluate trained runs on held-out poses and lights (MSE ×10⁻³ and SSIM on tone-mapped images
/// within the mask), and under held-out environment maps with --envmaps.
#[derive(clap::Args)]
pub struct Args {
    /// A run folder from `rhands train` (repeat for several methods).
    #[arg(long = "run", required = true)]
    runs: Vec<PathBuf>,
    /// Capture folder (from `rhands stage capture`).
    #[arg(long)]
    capture: PathBuf,
    /// Output folder: metrics.json, table.md, images/<seq>/<frame>_<cam>_<light>_{pred_<method>,gt,mask}.png,
    /// grids/; with --envmaps also env/.
    #[arg(long)]
    out: PathBuf,
    /// Folder of environment maps: also evaluate every run under its held-out maps (map i held out
    /// when i % 3 == 2, sorted by name) against the light stage's ground truth.
    #[arg(long)]
    envmaps: Option<PathBuf>,
    /// With --envmaps: every map of the folder is held out, not only every third (for a folder of
    /// maps that trained none of the runs, e.g. assets/envmaps-unseen or maps of your own).
    #[arg(long, requires = "envmaps")]
    env_all_maps: bool,
    /// Held-out map draws (map, rotation) for --envmaps.
    #[arg(long, default_value_t = 3)]
    env_draws: usize,
    /// Cameras per (frame, draw) for --envmaps.
    #[arg(long, default_value_t = 2)]
    env_cameras: usize,
    /// Ground-truth lights per environment map.
    #[arg(long, default_value_t = 1024)]
    gt_lights: usize,
}

pub fn run(a: Args) -> Result<()> {
    let _lock = super::lock_out(&a.out)?;
    let capture = rh_stage::Capture::open(&a.capture).with_context(|| format!("opening {}", a.capture.display()))?;
    let olat: Vec<PathBuf> = a
        .runs
        .iter()
        .filter(|r| rh_train::RunDir::new(r).load_config().map(|c| !c.method.is_env()).unwrap_or(true))
        .cloned()
        .collect();
    if !olat.is_empty() {
        let keys = rh_train::SampleSource::keys(&capture, rh_train::Split::Test);
        let bar = super::progress((keys.len() * olat.len()) as u64, "eval");
        let report = rh_eval::olat_eval::evaluate(&olat, &a.capture, &a.out, &|n| bar.inc(n))
            .with_context(|| format!("evaluating into {}", a.out.display()))?;
        bar.finish_and_clear();
        print!("{}", rh_eval::olat_eval::table(&report));
        println!("wrote {} and {}", a.out.join("metrics.json").display(), a.out.join("table.md").display());
    }
    if let Some(envmaps) = &a.envmaps {
        let opts = EnvEvalOptions {
            draws: a.env_draws,
            cameras_per_draw: a.env_cameras,
            gt_lights: a.gt_lights,
            all_maps: a.env_all_maps,
            ..EnvEvalOptions::default()
        };
        let frames: usize = capture.splits.test_frames.values().map(|v| v.len()).sum();
        let total = frames * opts.draws * opts.cameras_per_draw.min(capture.camera_count()) * a.runs.len();
        let bar = super::progress(total as u64, "eval env");
        let report = rh_eval::env_eval::evaluate_env(&a.runs, &a.capture, envmaps, &a.out, &opts, &|n| bar.inc(n))
            .with_context(|| {
                format!("evaluating under the environment maps of {} into {}", envmaps.display(), a.out.display())
            })?;
        bar.finish_and_clear();
        print!("{}", rh_eval::olat_eval::table(&report));
        println!("wrote {}", a.out.join("env").join("metrics.json").display());
    } else if olat.is_empty() {
        anyhow::bail!("student and DRAM runs are evaluated under environment maps: pass --envmaps DIR");
    }
    Ok(())
}
