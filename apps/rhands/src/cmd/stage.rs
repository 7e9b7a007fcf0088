//! `rhands stage render|capture`: the synthetic light stage (rh-stage).
//!
//! `render` renders any scene file (format: `rh_stage::scene`, documented in its module doc and
//! crates/rh-stage/CAPTURE.md) to a linear float EXR (pixel (0, 0) top left) and optionally a
//! coverage mask PNG. `capture` writes an OLAT data set (layout in crates/rh-stage/CAPTURE.md),
//! resuming an interrupted one in the same folder.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rh_core::io;
use rh_hand::SequenceKind;
use rh_stage::capture::image_count;
use rh_stage::{CaptureConfig, Scene, capture, render_unlit_albedo};

/// Render scenes and capture OLAT data sets in the synthetic light stage.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    what: What,
}

#[derive(clap::Subcommand)]
enum What {
    /// Render a scene file (JSON) to a linear EXR image (and a mask PNG).
    Render(RenderArgs),
    /// Capture an OLAT data set: posed hands × cameras × stage lights, masks, fully lit images.
    Capture(CaptureArgs),
}

#[derive(clap::Args)]
struct RenderArgs {
    /// Scene file (JSON; paths inside are relative to it).
    #[arg(long)]
    scene: PathBuf,
    /// Output image: .exr (linear float), .hdr, or .png (tone-mapped sRGB preview).
    #[arg(long)]
    out: PathBuf,
    /// Also write the coverage mask (fraction of samples that hit an object) as PNG.
    #[arg(long)]
    mask: Option<PathBuf>,
    /// Override the scene's samples_per_pixel.
    #[arg(long)]
    spp: Option<u32>,
    /// Render the unlit albedo of the first hit instead of the lit image.
    #[arg(long)]
    albedo: bool,
}

#[derive(clap::Args)]
struct CaptureArgs {
    /// Output folder (created; an existing capture with the same settings is resumed).
    #[arg(long)]
    out: PathBuf,
    /// Size preset: tiny (32², 8 lights, 2 cameras, 3 poses), cpu (128², 32 lights, 6 cameras,
    /// 8 poses) or paper (512², 64 lights, 8 cameras, 16 poses).
    #[arg(long, default_value = "cpu")]
    preset: String,
    /// Subject: procedural, procedural:N or a .glb/.gltf hand.
    #[arg(long, default_value = "procedural")]
    subject: String,
    /// Sequences to capture, comma separated: right, left, both.
    #[arg(long, value_delimiter = ',', default_value = "right")]
    sequences: Vec<String>,
    /// Poses (frames) per sequence (overrides the preset).
    #[arg(long)]
    poses: Option<usize>,
    /// Stage lights (overrides the preset).
    #[arg(long)]
    lights: Option<usize>,
    /// Cameras (overrides the preset).
    #[arg(long)]
    cameras: Option<usize>,
    /// Seed of the poses and of the pixel jitter.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// UV atlas layout of a procedural subject: aligned (tiles aligned with the primitives' texel
    /// grids) or uniform (the layout of captures made before the choice existed).
    #[arg(long, default_value = "aligned")]
    atlas: String,
}

pub fn run(args: Args) -> Result<()> {
    match args.what {
        What::Render(a) => run_render(a),
        What::Capture(a) => run_capture(a),
    }
}

fn run_render(a: RenderArgs) -> Result<()> {
    let t = Instant::now();
    let mut scene = Scene::load(&a.scene)?;
    if let Some(spp) = a.spp {
        if spp == 0 {
            bail!("--spp must be at least 1");
        }
        scene.samples_per_pixel = spp;
    }
    let (image, mask) = if a.albedo {
        render_unlit_albedo(&scene, &scene.camera, scene.samples_per_pixel)?
    } else {
        let r = scene.render()?;
        (r.image, r.mask)
    };
    io::write_rgb(&a.out, &image).with_context(|| format!("writing {}", a.out.display()))?;
    if let Some(m) = &a.mask {
        io::write_gray_png(m, &mask).with_context(|| format!("writing {}", m.display()))?;
    }
    tracing::info!(
        "rendered {} ({}×{}, {} spp) to {} in {:.2} s",
        a.scene.display(),
        image.width,
        image.height,
        scene.samples_per_pixel,
        a.out.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}

fn run_capture(a: CaptureArgs) -> Result<()> {
    let mut cfg = CaptureConfig::preset(&a.preset)?;
    cfg.subject = a.subject;
    cfg.seed = a.seed;
    cfg.atlas = rh_hand::AtlasKind::parse(&a.atlas).map_err(|e| anyhow::anyhow!("--atlas: {e}"))?;
    cfg.sequences = a
        .sequences
        .iter()
        .map(|s| match s.trim() {
            "right" => Ok(SequenceKind::Right),
            "left" => Ok(SequenceKind::Left),
            "both" => Ok(SequenceKind::Both),
            other => bail!("--sequences: unknown sequence {other:?} (expected right, left, both)"),
        })
        .collect::<Result<_>>()?;
    if let Some(n) = a.poses {
        cfg.poses = n;
    }
    if let Some(n) = a.lights {
        cfg.lights = n;
    }
    if let Some(n) = a.cameras {
        cfg.cameras = n;
    }
    let _lock = crate::cmd::lock_out(&a.out)?;
    let t = Instant::now();
    let bar = crate::cmd::progress(image_count(&cfg), "capture");
    let summary =
        capture(&a.out, &cfg, &|n| bar.inc(n)).with_context(|| format!("capturing into {}", a.out.display()))?;
    bar.finish_and_clear();
    println!(
        "captured {} ({} preset): {} files written, {} already present, in {:.1} s",
        a.out.display(),
        cfg.preset,
        summary.images_written,
        summary.images_skipped,
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
