//! Qualitative OLAT grids like the paper's Figures 1–5: the light stage's ground truth, the
//! teacher and GGX side by side, for one held-out frame of every sequence (its first camera),
//!
//! - `olat_directional.png`: two directional lights not in the stage rig (a key light from the
//!   camera's upper left, a rim light from behind the hand); per row: [GT, teacher, GGX] × 2;
//! - `olat_nearfield.png`: a near-field point light 3 cm from the fingertip farthest from the
//!   wrist, toward the camera (intensity 1.1·10⁻² W/sr: 4π W/m² at 3 cm, four times the stage
//!   lights' irradiance, so the falloff over the hand stays visible); per row: GT, teacher, GGX, with the light's projected position marked by a dot.
//!
//! Tone map: `rh_core::tonemap` at exposure 1 (the evaluation's). `README.md` beside them says
//! what the rows and columns are.

use std::path::Path;

use glam::Vec3;
use rh_core::{RgbImage, io, tonemap};
use rh_light::{DirectionalLight, Light, PointLight};
use rh_stage::{Capture, LitScene};

use rh_infer::renderer::tensor_image;
use rh_infer::{InferTimes, Lighting, LoadedRun, Renderer};
use rh_train::sample::SampleSource;
use rh_train::{Result, TrainError};

use crate::figure;

/// Near-field light intensity (W/sr) and distance from the fingertip (m).
pub const NEAR_INTENSITY: f32 = 4.0 * std::f32::consts::PI * 9e-4;
pub const NEAR_DISTANCE: f32 = 0.03;

/// Writes the two grids into `dir` for the OLAT runs of `runs` (teacher, GGX; others skipped).
pub fn olat_figures(runs: &[LoadedRun], capture: &Capture, dir: &Path) -> Result<()> {
    let runs: Vec<&LoadedRun> = runs.iter().filter(|r| r.model.is_olat()).collect();
    if runs.is_empty() {
        return Ok(());
    }
    std::fs::create_dir_all(dir).map_err(|source| TrainError::Io { path: dir.into(), source })?;
    let spp = capture.info.samples_per_pixel;
    let (mut directional, mut near) = (Vec::new(), Vec::new());
    let mut sources: Vec<SampleSource> = runs
        .iter()
        .map(|r| SampleSource::for_config(capture.clone(), &r.cfg, 1, 0, r.rt.device))
        .collect::<Result<_>>()?;
    let mut names = Vec::new();
    for (si, seq) in capture.frames.sequences.iter().enumerate() {
        let Some(&frame) = capture.splits.test_frames.get(&seq.name).and_then(|v| v.first()) else { continue };
        names.push(format!("{} {}", seq.name, seq.frames[frame].name));
        let camera = *capture.camera(si, frame, 0);
        let geom = capture.frame_geometry(si, frame)?;
        let to_cam = (camera.origin() - geom.mesh.bounds().center()).normalize();
        let right = Vec3::Y.cross(to_cam).normalize_or(Vec3::X);
        let key = (to_cam + 0.8 * Vec3::Y - 0.8 * right).normalize();
        let rim = (-to_cam + 0.5 * Vec3::Y + 0.3 * right).normalize();
        let dl = |d: Vec3| {
            Light::Directional(DirectionalLight { direction: d, irradiance: Vec3::splat(std::f32::consts::PI) })
        };
        // The fingertip: the vertex of the first hand farthest from its wrist (root).
        let hand = &seq.frames[frame].hands[0];
        let root = Vec3::from_array(hand.root_translation);
        let mesh = &geom.objects[0].mesh;
        let tip = mesh.positions.iter().copied().max_by(|a, b| (*a - root).length().total_cmp(&(*b - root).length()));
        let tip = tip.ok_or_else(|| TrainError::invalid("hand mesh", "no vertices"))?;
        let pos = tip + NEAR_DISTANCE * (camera.origin() - tip).normalize();
        let point = Light::Point(PointLight { position: pos, intensity: Vec3::splat(NEAR_INTENSITY) });
        let mut row_d = Vec::new();
        let mut row_n = Vec::new();
        // Each run's primitives of the frame, built once for the three lights.
        let frames = runs
            .iter()
            .zip(sources.iter_mut())
            .map(|(run, source)| source.hands_frame(si, frame, &run.cfg))
            .collect::<Result<Vec<_>>>()?;
        for (light, row) in [(dl(key), 0), (dl(rim), 0), (point, 1)] {
            let gt = LitScene::prepare(&geom, &[light]).render(&camera, spp, 0).image;
            let mut tiles = vec![tonemap::tonemap(&gt, 1.0)];
            for (run, f) in runs.iter().zip(&frames) {
                let r = Renderer { model: &run.model, rt: &run.rt, cfg: &run.cfg };
                let (img, _) = r.render(f, &camera, &Lighting::Lights(&[light]), &mut InferTimes::default())?;
                tiles.push(tonemap::tonemap(&tensor_image(&img)?, 1.0));
            }
            if row == 1 {
                if let Some(p) = camera.project(pos) {
                    for t in &mut tiles {
                        figure::dot(t, p, 2.5);
                    }
                }
                row_n.extend(tiles);
            } else {
                row_d.extend(tiles);
            }
        }
        directional.push(row_d);
        near.push(row_n);
    }
    let methods: Vec<&str> = runs.iter().map(|r| r.cfg.method.name()).collect();
    let shown = |m: &&str| if *m == "ggx" { "GGX".to_string() } else { m.to_string() };
    let columns = |light: &str| -> Vec<String> {
        std::iter::once(format!("{light}GT")).chain(methods.iter().map(|m| format!("{light}{}", shown(m)))).collect()
    };
    let write = |file: &str, columns: Vec<String>, rows: &[Vec<RgbImage>]| {
        let rows: Vec<(String, Vec<RgbImage>)> = names.iter().cloned().zip(rows.iter().cloned()).collect();
        io::write_png_display(&dir.join(file), &figure::labelled(&columns, &rows, 2), 8)
    };
    write("olat_directional.png", [columns("key: "), columns("rim: ")].concat(), &directional)?;
    write("olat_nearfield.png", columns("near: "), &near)?;
    let cols = format!("ground truth, {}", methods.join(", "));
    let readme = format!(
        "# OLAT grids\n\nRows: {}.\n\n- `olat_directional.png`: key light (from the camera's upper left), then rim light \
         (from behind); for each: {cols}.\n- `olat_nearfield.png`: a point light {} cm from the fingertip (yellow dot: \
         its projected position), {cols}.\n- `side_by_side.png` (written by the evaluation): for each sequence one held-out \
         image (camera 0 of the first held-out frame, its best-lit held-out light): ground truth, {}, and each method's \
         absolute error ×4 as a heat map (black 0, red, yellow, white ≥ 0.25), enlarged by pixel replication to at \
         least 256 pixels a side.\n\nColumn and row names are drawn in the images. Tone map: srgb(clamp(radiance, 0, \
         1)) (exposure 1).\n",
        names.join("; "),
        NEAR_DISTANCE * 100.0,
        methods.join(", ")
    );
    io::write_atomic(&dir.join("README.md"), readme.as_bytes())?;
    Ok(())
}
