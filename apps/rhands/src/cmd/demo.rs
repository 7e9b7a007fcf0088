//! `rhands demo`: the main job, on built-in defaults (no files needed).
//!
//! Today it covers the articulated hand: two built-in subjects (different proportions and skin
//! tones), right and left, posed in every named pose, written as meshes (OBJ, PLY, GLB) and
//! shaded previews, plus a contact sheet of all previews and the resolved settings. Later stages
//! (light-stage capture, training, evaluation, report) extend this command.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use glam::Vec3;
use rh_core::{RgbImage, io};
use rh_hand::preview::{PreviewItem, framing_camera, render_preview};
use rh_hand::{HandModel, Pose, RootTransform, Side, SubjectParams};

/// Run the end-to-end demo on built-in defaults and write everything under --out.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "runs/demo")]
    out: PathBuf,
    /// Preview image side in pixels.
    #[arg(long, default_value_t = 256)]
    preview_size: u32,
    /// Number of built-in subjects (presets 0..N).
    #[arg(long, default_value_t = 2)]
    subjects: usize,
}

/// The settings the demo resolved, saved as `config.toml` in the output folder.
#[derive(serde::Serialize)]
struct DemoConfig {
    /// Subjects posed (built-in presets).
    subjects: Vec<SubjectParams>,
    /// Named poses, in order.
    poses: Vec<String>,
    /// Preview image side in pixels.
    preview_size: u32,
}

pub fn run(args: Args) -> Result<()> {
    let start = Instant::now();
    if args.subjects == 0 || args.preview_size < 16 {
        anyhow::bail!("--subjects must be ≥ 1 and --preview-size ≥ 16");
    }
    let out = &args.out;
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let subjects: Vec<SubjectParams> = (0..args.subjects).map(SubjectParams::preset).collect();
    let poses: Vec<String> = rh_hand::pose_names().iter().map(|s| s.to_string()).collect();
    let config = DemoConfig { subjects: subjects.clone(), poses: poses.clone(), preview_size: args.preview_size };
    let toml = toml::to_string_pretty(&config).context("serialising the demo config")?;
    io::write_atomic(&out.join("config.toml"), toml.as_bytes())?;

    let combos: Vec<(usize, Side)> = (0..subjects.len()).flat_map(|s| [(s, Side::Right), (s, Side::Left)]).collect();
    let bar = super::progress((combos.len() * poses.len()) as u64, "hand");
    let mut rows: Vec<Vec<RgbImage>> = Vec::new();
    let mut vertices = 0;
    for &(s, side) in &combos {
        let model = HandModel::procedural(&subjects[s], side);
        let mut row = Vec::new();
        for name in &poses {
            bar.set_message(format!("{} {} {name}", subjects[s].name, side.name()));
            let pose = Pose::named(name)?;
            let mesh = model.pose(&pose, &RootTransform::IDENTITY);
            vertices = mesh.positions.len();
            let stem = format!("{}_{}_{name}", subjects[s].name, side.name());
            for ext in ["obj", "ply", "glb"] {
                rh_hand::write_mesh(&out.join("meshes").join(format!("{stem}.{ext}")), &mesh)?;
            }
            let cam = framing_camera(&[&mesh], Vec3::NEG_Z, Vec3::Y, args.preview_size, args.preview_size)?;
            let img = render_preview(&[PreviewItem::new(&mesh, Some(model.skin()))], &cam);
            io::write_rgb(&out.join("previews").join(format!("{stem}.png")), &img)?;
            row.push(img);
            bar.inc(1);
        }
        rows.push(row);
    }
    bar.finish_and_clear();
    let sheet = contact_sheet(&rows);
    let sheet_path = out.join("previews").join("contact_sheet.png");
    io::write_rgb(&sheet_path, &sheet)?;
    println!(
        "demo: {} hands × {} poses ({} vertices each) → {} in {:.1} s; look at {}",
        combos.len(),
        poses.len(),
        vertices,
        out.display(),
        start.elapsed().as_secs_f64(),
        display(&sheet_path)
    );
    Ok(())
}

fn display(p: &Path) -> String {
    p.display().to_string()
}

/// Tiles equally sized images row by row.
pub fn contact_sheet(rows: &[Vec<RgbImage>]) -> RgbImage {
    let (tw, th) = rows.first().and_then(|r| r.first()).map(|i| (i.width, i.height)).unwrap_or((1, 1));
    let cols = rows.iter().map(|r| r.len()).max().unwrap_or(1) as u32;
    let mut sheet = RgbImage::new(tw * cols, th * rows.len() as u32);
    for (r, row) in rows.iter().enumerate() {
        for (c, img) in row.iter().enumerate() {
            for y in 0..img.height.min(th) {
                for x in 0..img.width.min(tw) {
                    sheet.set(c as u32 * tw + x, r as u32 * th + y, img.get(x, y));
                }
            }
        }
    }
    sheet
}
