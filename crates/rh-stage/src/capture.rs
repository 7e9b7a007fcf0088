//! Writing OLAT capture data sets (layout in [`crate::dataset`] and `CAPTURE.md`).
//!
//! Per sequence and frame: the hands are posed and merged into one [`StageGeometry`]; the
//! primary hits of every camera are traced once ([`GBuffer`], shared by all lights); for every
//! light the camera-independent work (shadow rays at the SSS points, irradiance, diffusion) is
//! done once ([`LitScene::prepare`]) and shaded for every camera. The fully lit image is the sum
//! of the OLAT images (exact by linearity). Files are written atomically (temporary name, then
//! rename), so an interrupted capture leaves only complete files; rerunning skips every image
//! that exists and decodes at the right size, and redoes only what is missing.
//!
//! Poses: `rh_hand::sequence(kind, poses·KEY_INTERVAL, seed)` sampled at its keyframes (named and
//! random poses alternate). Held-out poses: frames with index % 4 == 3 (at least the last frame
//! when there are ≥ 2). Cameras: a ring around the origin (where the sequences put the palm),
//! camera `i` at azimuth 360°·i/N from +z (the palm side) and elevation +20° / −20° alternating,
//! at `camera_distance`, looking at the origin with +y up. Lights: the Fibonacci stage rig with
//! its held-out lights ([`rh_light::StageRig`]).

use std::collections::BTreeMap;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use glam::Vec3;
use rh_core::{Camera, RgbImage, io};
use rh_hand::{Frame, HandModel, SequenceKind, Side, sequence};
use rh_light::{Light, StageRig};

use crate::dataset::*;
use crate::geometry::{StageGeometry, StageObject};
use crate::render::{GBuffer, LitScene};
use crate::scene::subject_skin;
use crate::{Result, StageError};

/// What to capture. Presets change sizes only.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureConfig {
    pub preset: String,
    pub subject: String,
    pub width: u32,
    pub height: u32,
    pub lights: usize,
    pub cameras: usize,
    /// Frames per sequence.
    pub poses: usize,
    pub samples_per_pixel: u32,
    pub sequences: Vec<SequenceKind>,
    pub seed: u64,
    /// Metres from the origin.
    pub camera_distance: f32,
    /// Full horizontal field of view.
    pub fov_x_deg: f32,
}

impl CaptureConfig {
    /// The capture sizes of preset `name` (`rh_core::preset`: `tiny` 32², 8 lights, 2 cameras, 3
    /// poses, 2 spp; `cpu` 128², 32 lights, 6 cameras, 8 poses, 4 spp; `paper` 512², 64 lights, 8
    /// cameras, 16 poses, 4 spp); all capture the right-hand sequence of the procedural subject
    /// with seed 0 unless overridden.
    pub fn preset(name: &str) -> Result<CaptureConfig> {
        let c = rh_core::Preset::named(name)?.capture;
        let (size, lights, cameras, poses, spp) = (c.image, c.lights, c.cameras, c.poses, c.samples_per_pixel);
        Ok(CaptureConfig {
            preset: name.into(),
            subject: "procedural".into(),
            width: size,
            height: size,
            lights,
            cameras,
            poses,
            samples_per_pixel: spp,
            sequences: vec![SequenceKind::Right],
            seed: 0,
            camera_distance: 0.6,
            fov_x_deg: 36.0,
        })
    }
}

/// Name of a sequence kind on disk.
pub fn sequence_name(kind: SequenceKind) -> &'static str {
    match kind {
        SequenceKind::Right => "right",
        SequenceKind::Left => "left",
        SequenceKind::Both => "both",
    }
}

/// The capture camera ring (see the module doc).
pub fn camera_rig(count: usize, distance: f32, fov_x_deg: f32, width: u32, height: u32) -> Result<Vec<Camera>> {
    (0..count)
        .map(|i| {
            let az = std::f32::consts::TAU * i as f32 / count as f32;
            let el = if i % 2 == 0 { 20f32 } else { -20.0 }.to_radians();
            let origin = distance * Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos());
            Ok(Camera::look_at(origin, Vec3::ZERO, Vec3::Y, fov_x_deg, width, height)?)
        })
        .collect()
}

/// The poses of a sequence: its keyframes.
pub fn capture_frames(kind: SequenceKind, poses: usize, seed: u64) -> Vec<Frame> {
    let k = rh_hand::sequence::KEY_INTERVAL;
    sequence(kind, poses * k, seed).into_iter().step_by(k).take(poses).collect()
}

/// Held-out frame indices of a sequence of `n` frames.
pub fn held_out_frames(n: usize) -> Vec<usize> {
    let mut t: Vec<usize> = (0..n).filter(|i| i % 4 == 3).collect();
    if t.is_empty() && n >= 2 {
        t.push(n - 1);
    }
    t
}

/// Posed skin-wearing hands of a frame, merged into stage geometry.
pub fn frame_geometry(models: &HashMap<Side, Arc<HandModel>>, frame: &Frame) -> Result<StageGeometry> {
    let objects = frame
        .hands
        .iter()
        .map(|h| {
            let model = models.get(&h.side).ok_or_else(|| StageError::invalid("hand", "no model for this side"))?;
            Ok(StageObject {
                name: format!("{} hand", h.side.name()),
                mesh: model.pose(&h.pose, &h.root),
                material: subject_skin(model)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    StageGeometry::new(objects)
}

impl Capture {
    /// The stage geometry of frame `frame` of sequence `seq`: the capture subject's hands, posed,
    /// with its skin ([`frame_geometry`]), as the capture rendered them.
    pub fn frame_geometry(&self, seq: usize, frame: usize) -> Result<StageGeometry> {
        let entry = self
            .frames
            .sequences
            .get(seq)
            .and_then(|s| s.frames.get(frame))
            .ok_or_else(|| StageError::invalid("frame", format!("no frame {frame} in sequence {seq}")))?;
        let mut models = HashMap::new();
        for h in &entry.hands {
            if let std::collections::hash_map::Entry::Vacant(e) = models.entry(h.side) {
                e.insert(Arc::new(HandModel::load(&self.info.subject, h.side)?));
            }
        }
        frame_geometry(&models, &entry.frame()?)
    }
}

/// Counts of what a capture run did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CaptureSummary {
    pub images_written: usize,
    pub images_skipped: usize,
}

/// Total images (OLAT + full + mask files) a capture writes; for progress bars.
pub fn image_count(cfg: &CaptureConfig) -> u64 {
    (cfg.sequences.len() * cfg.poses * cfg.cameras * (cfg.lights + 2)) as u64
}

fn valid_rgb(path: &Path, w: u32, h: u32) -> Option<RgbImage> {
    io::read_rgb(path).ok().filter(|i| (i.width, i.height) == (w, h))
}

fn valid_mask(path: &Path, w: u32, h: u32) -> bool {
    io::read_gray(path).ok().is_some_and(|m| (m.width, m.height) == (w, h))
}

/// Writes (or completes) a capture in `dir`; `progress(n)` is called as files are done.
pub fn capture(dir: &Path, cfg: &CaptureConfig, progress: &(dyn Fn(u64) + Sync)) -> Result<CaptureSummary> {
    if cfg.lights == 0 || cfg.cameras == 0 || cfg.poses == 0 || cfg.sequences.is_empty() {
        return Err(StageError::invalid("capture", "lights, cameras, poses and sequences must be non-empty"));
    }
    let layout = Layout { dir: dir.to_path_buf() };
    let info = CaptureInfo {
        version: CAPTURE_VERSION,
        preset: cfg.preset.clone(),
        subject: cfg.subject.clone(),
        width: cfg.width,
        height: cfg.height,
        samples_per_pixel: cfg.samples_per_pixel,
        seed: cfg.seed,
        sequences: cfg.sequences.iter().map(|k| sequence_name(*k).to_string()).collect(),
    };
    if layout.info().exists() {
        let old: CaptureInfo = read_json(&layout.info())?;
        if old != info {
            return Err(StageError::file(
                layout.info(),
                "holds a different capture (preset, size, subject, seed or sequences differ); use another --out",
            ));
        }
    }
    let cameras = camera_rig(cfg.cameras, cfg.camera_distance, cfg.fov_x_deg, cfg.width, cfg.height)?;
    let cam_names: Vec<String> = (0..cameras.len()).map(|i| format!("cam{i:02}")).collect();
    let rig = StageRig::fibonacci(cfg.lights, StageRig::DEFAULT_RADIUS, Vec3::ZERO, Vec3::splat(std::f32::consts::PI))?;
    let light_names: Vec<String> = (0..rig.len()).map(|i| format!("light{i:03}")).collect();
    let mut models = HashMap::new();
    let sides: Vec<Side> = cfg
        .sequences
        .iter()
        .flat_map(|k| match k {
            SequenceKind::Right => vec![Side::Right],
            SequenceKind::Left => vec![Side::Left],
            SequenceKind::Both => vec![Side::Right, Side::Left],
        })
        .collect();
    for side in sides {
        if let std::collections::hash_map::Entry::Vacant(e) = models.entry(side) {
            e.insert(Arc::new(HandModel::load(&cfg.subject, side)?));
        }
    }
    let sequences: Vec<(SequenceKind, Vec<Frame>)> =
        cfg.sequences.iter().map(|&k| (k, capture_frames(k, cfg.poses, cfg.seed))).collect();
    // Metadata first (atomic writes), so a reader sees a consistent description at any time.
    let calibration = Calibration {
        cameras: cameras
            .iter()
            .zip(&cam_names)
            .map(|(c, n)| CameraEntry {
                name: n.clone(),
                k: c.k(),
                world_to_camera: c.world_to_camera(),
                width: c.width,
                height: c.height,
            })
            .collect(),
    };
    let lights_file = LightsFile {
        center: rig.center.to_array(),
        radius: rig.radius,
        lights: rig
            .lights
            .iter()
            .zip(&light_names)
            .map(|(l, n)| LightEntry {
                name: n.clone(),
                position: l.position.to_array(),
                intensity: l.intensity.to_array(),
            })
            .collect(),
        held_out: rig.held_out.clone(),
    };
    let frames_file = FramesFile {
        sequences: sequences
            .iter()
            .map(|(k, frames)| SequenceEntry {
                name: sequence_name(*k).into(),
                kind: *k,
                frames: frames
                    .iter()
                    .enumerate()
                    .map(|(i, f)| FrameEntry {
                        name: format!("frame{i:03}"),
                        hands: f
                            .hands
                            .iter()
                            .map(|h| HandEntry {
                                side: h.side,
                                theta: h.pose.theta.to_vec(),
                                root_rotation_xyzw: h.root.rotation.to_array(),
                                root_translation: h.root.translation.to_array(),
                            })
                            .collect(),
                    })
                    .collect(),
            })
            .collect(),
    };
    let mut train_frames = BTreeMap::new();
    let mut test_frames = BTreeMap::new();
    for (k, frames) in &sequences {
        let test = held_out_frames(frames.len());
        train_frames.insert(sequence_name(*k).to_string(), (0..frames.len()).filter(|i| !test.contains(i)).collect());
        test_frames.insert(sequence_name(*k).to_string(), test);
    }
    let splits =
        Splits { train_frames, test_frames, train_lights: rig.training_indices(), test_lights: rig.held_out.clone() };
    write_json(&layout.calibration(), &calibration)?;
    write_json(&layout.lights(), &lights_file)?;
    write_json(&layout.frames(), &frames_file)?;
    write_json(&layout.splits(), &splits)?;
    write_json(&layout.info(), &info)?;

    let (w, h) = (cfg.width, cfg.height);
    let mut summary = CaptureSummary::default();
    for (kind, frames) in &sequences {
        let seq = sequence_name(*kind);
        for (fi, frame) in frames.iter().enumerate() {
            let fname = format!("frame{fi:03}");
            // Which (camera, light) images still need rendering.
            let existing: Vec<Vec<Option<RgbImage>>> = cam_names
                .iter()
                .map(|c| light_names.iter().map(|l| valid_rgb(&layout.olat(seq, &fname, c, l), w, h)).collect())
                .collect();
            let full_ok: Vec<bool> =
                cam_names.iter().map(|c| valid_rgb(&layout.full(seq, &fname, c), w, h).is_some()).collect();
            let mask_ok: Vec<bool> = cam_names.iter().map(|c| valid_mask(&layout.mask(seq, &fname, c), w, h)).collect();
            let complete = existing.iter().flatten().all(|i| i.is_some())
                && full_ok.iter().all(|b| *b)
                && mask_ok.iter().all(|b| *b);
            if complete {
                let n = cameras.len() * (rig.len() + 2);
                summary.images_skipped += n;
                progress(n as u64);
                continue;
            }
            let geom = frame_geometry(&models, frame)?;
            let seed = cfg.seed ^ (fi as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
            let gbuffers: Vec<GBuffer> =
                cameras.iter().map(|c| GBuffer::trace(&geom, c, cfg.samples_per_pixel, seed)).collect();
            for (ci, g) in gbuffers.iter().enumerate() {
                if mask_ok[ci] {
                    summary.images_skipped += 1;
                } else {
                    io::write_gray_png(&layout.mask(seq, &fname, &cam_names[ci]), &g.mask())?;
                    summary.images_written += 1;
                }
                progress(1);
            }
            let mut full: Vec<RgbImage> = (0..cameras.len()).map(|_| RgbImage::new(w, h)).collect();
            for (li, light) in rig.lights.iter().enumerate() {
                let missing: Vec<usize> = (0..cameras.len()).filter(|&ci| existing[ci][li].is_none()).collect();
                let lit = (!missing.is_empty()).then(|| LitScene::prepare(&geom, &[Light::Point(*light)]));
                for ci in 0..cameras.len() {
                    let img = match (&existing[ci][li], &lit) {
                        (Some(img), _) => {
                            summary.images_skipped += 1;
                            img.clone()
                        }
                        (None, Some(lit)) => {
                            let img = lit.shade(&gbuffers[ci]);
                            io::write_exr(
                                &layout.olat(seq, &fname, &cam_names[ci], &light_names[li]),
                                &img,
                                io::ExrPrecision::F32,
                            )?;
                            summary.images_written += 1;
                            img
                        }
                        (None, None) => unreachable!("a light is prepared whenever one of its images is missing"),
                    };
                    for (a, b) in full[ci].data.iter_mut().zip(&img.data) {
                        *a += *b;
                    }
                    progress(1);
                }
            }
            for (ci, img) in full.iter().enumerate() {
                if full_ok[ci] && existing[ci].iter().all(|i| i.is_some()) {
                    summary.images_skipped += 1;
                } else {
                    io::write_exr(&layout.full(seq, &fname, &cam_names[ci]), img, io::ExrPrecision::F32)?;
                    summary.images_written += 1;
                }
                progress(1);
            }
        }
    }
    Ok(summary)
}
