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
//! when there are ≥ 2). Cameras: a ring of directions, camera `i` at azimuth 360°·i/N from +z (the
//! palm side) and elevation +20° / −20° alternating, +y up; per frame each camera is **framed on
//! the posed hands** ([`rh_core::Framing::fit`]): it sits `camera_distance` from the centre of the
//! hands' bounds along its direction, aims at the centre of their angular extent and takes the
//! narrowest field of view that holds every vertex with `framing_margin` to spare, so one hand
//! covers about 28 % of the image on average (cpu preset) whatever its pose. The framed cameras
//! of every frame are stored in `calibration.json` (version 2). Lights: the Fibonacci stage rig
//! with its held-out lights ([`rh_light::StageRig`]).
//!
//! Held-out images (held-out frames × held-out lights) and held-out frames' masks use primary
//! hits at `eval_samples_per_pixel`; the rest at `samples_per_pixel`. Last, `noise.json`
//! measures both against renders at 4× the held-out spp (see `CAPTURE.md`).

use std::collections::BTreeMap;
use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use glam::Vec3;
use rh_core::{Camera, Framing, GrayImage, RgbImage, io, metrics, tonemap};
use rh_hand::{AtlasKind, Frame, HandModel, SequenceKind, Side, sequence};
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
    /// Atlas layout of a procedural subject (the default for new captures; recorded in
    /// `capture.json`).
    pub atlas: AtlasKind,
    pub width: u32,
    pub height: u32,
    pub lights: usize,
    pub cameras: usize,
    /// Frames per sequence.
    pub poses: usize,
    /// Samples per pixel of the training images.
    pub samples_per_pixel: u32,
    /// Samples per pixel of the held-out images (held-out frames × held-out lights).
    pub eval_samples_per_pixel: u32,
    pub sequences: Vec<SequenceKind>,
    pub seed: u64,
    /// Metres from the centre of the posed hands' bounds.
    pub camera_distance: f32,
    /// Free border of the framed cameras, as a fraction of the hands' half-extent on the tighter
    /// image axis.
    pub framing_margin: f32,
}

impl CaptureConfig {
    /// The capture sizes of preset `name` (`rh_core::preset`: `tiny` 32², 8 lights, 2 cameras, 3
    /// poses, 2 spp (held-out images 8); `cpu` 128², 32 lights, 6 cameras, 8 poses, 4 spp (32);
    /// `paper` 512², 64 lights, 8 cameras, 16 poses, 4 spp (32)); all capture the right-hand
    /// sequence of the procedural subject with seed 0 unless overridden.
    pub fn preset(name: &str) -> Result<CaptureConfig> {
        let c = rh_core::Preset::named(name)?.capture;
        let (size, lights, cameras, poses, spp) = (c.image, c.lights, c.cameras, c.poses, c.samples_per_pixel);
        Ok(CaptureConfig {
            preset: name.into(),
            subject: "procedural".into(),
            atlas: AtlasKind::default(),
            width: size,
            height: size,
            lights,
            cameras,
            poses,
            samples_per_pixel: spp,
            eval_samples_per_pixel: c.eval_samples_per_pixel,
            sequences: vec![SequenceKind::Right],
            seed: 0,
            camera_distance: 0.6,
            framing_margin: FRAMING_MARGIN,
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

/// The default free border of framed cameras ([`CaptureConfig::framing_margin`]).
pub const FRAMING_MARGIN: f32 = 0.05;
/// Field of view of the nominal ring ([`nominal_rig`]), degrees.
pub const NOMINAL_FOV_X_DEG: f32 = 36.0;

/// Unit directions of the camera ring, from the subject toward each camera (see the module doc).
pub fn rig_directions(count: usize) -> Vec<Vec3> {
    (0..count)
        .map(|i| {
            let az = std::f32::consts::TAU * i as f32 / count as f32;
            let el = if i % 2 == 0 { 20f32 } else { -20.0 }.to_radians();
            Vec3::new(el.cos() * az.sin(), el.sin(), el.cos() * az.cos())
        })
        .collect()
}

/// The ring looking at the origin with a fixed field of view: what captures of layout version 1
/// used for every frame, and the nominal cameras `calibration.json` lists by name.
pub fn nominal_rig(count: usize, distance: f32, width: u32, height: u32) -> Result<Vec<Camera>> {
    rig_directions(count)
        .into_iter()
        .map(|d| Ok(Camera::look_at(distance * d, Vec3::ZERO, Vec3::Y, NOMINAL_FOV_X_DEG, width, height)?))
        .collect()
}

/// The ring's placements framed on `points` (the posed hands' vertices; see the module doc).
pub fn framed_rig(count: usize, distance: f32, margin: f32, points: &[Vec3], aspect: f32) -> Result<Vec<Framing>> {
    rig_directions(count).into_iter().map(|d| Ok(Framing::fit(d, distance, Vec3::Y, points, margin, aspect)?)).collect()
}

/// The ring's cameras framed on a stage geometry's vertices at `width` × `height`.
pub fn framed_cameras(
    count: usize,
    distance: f32,
    margin: f32,
    geom: &StageGeometry,
    width: u32,
    height: u32,
) -> Result<Vec<Camera>> {
    framed_rig(count, distance, margin, &geom.mesh.positions, width as f32 / height as f32)?
        .iter()
        .map(|f| Ok(f.camera(width, height)?))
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

/// The posed vertices of a frame's hands (what the framed cameras fit).
pub fn frame_points(models: &HashMap<Side, Arc<HandModel>>, frame: &Frame) -> Result<Vec<Vec3>> {
    let mut points = Vec::new();
    for h in &frame.hands {
        let model = models.get(&h.side).ok_or_else(|| StageError::invalid("hand", "no model for this side"))?;
        points.extend(model.pose(&h.pose, &h.root).positions);
    }
    Ok(points)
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
                e.insert(Arc::new(self.info.hand_model(h.side)?));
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
    for (what, n) in
        [("samples_per_pixel", cfg.samples_per_pixel), ("eval_samples_per_pixel", cfg.eval_samples_per_pixel)]
    {
        if !(1..=1024).contains(&n) {
            return Err(StageError::invalid(what, format!("{n} is not in 1..=1024")));
        }
    }
    let layout = Layout { dir: dir.to_path_buf() };
    let info = CaptureInfo {
        version: CAPTURE_VERSION,
        preset: cfg.preset.clone(),
        subject: cfg.subject.clone(),
        width: cfg.width,
        height: cfg.height,
        samples_per_pixel: cfg.samples_per_pixel,
        eval_samples_per_pixel: Some(cfg.eval_samples_per_pixel),
        seed: cfg.seed,
        sequences: cfg.sequences.iter().map(|k| sequence_name(*k).to_string()).collect(),
        atlas: Some(cfg.atlas.name().to_string()),
    };
    if layout.info().exists() {
        let old: CaptureInfo = read_json(&layout.info())?;
        if old != info {
            return Err(StageError::file(
                layout.info(),
                "holds a different capture (layout version, preset, size, subject, atlas, seed or sequences differ); use another --out",
            ));
        }
    }
    let nominal = nominal_rig(cfg.cameras, cfg.camera_distance, cfg.width, cfg.height)?;
    let cam_names: Vec<String> = (0..nominal.len()).map(|i| format!("cam{i:02}")).collect();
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
            e.insert(Arc::new(HandModel::load_with(&cfg.subject, side, cfg.atlas)?));
        }
    }
    let sequences: Vec<(SequenceKind, Vec<Frame>)> =
        cfg.sequences.iter().map(|&k| (k, capture_frames(k, cfg.poses, cfg.seed))).collect();
    // Per sequence, per frame: the ring framed on the posed hands.
    let framed: Vec<Vec<Vec<Camera>>> = sequences
        .iter()
        .map(|(_, frames)| {
            frames
                .iter()
                .map(|f| {
                    let points = frame_points(&models, f)?;
                    framed_rig(
                        cfg.cameras,
                        cfg.camera_distance,
                        cfg.framing_margin,
                        &points,
                        cfg.width as f32 / cfg.height as f32,
                    )?
                    .iter()
                    .map(|p| Ok(p.camera(cfg.width, cfg.height)?))
                    .collect::<Result<Vec<_>>>()
                })
                .collect::<Result<Vec<_>>>()
        })
        .collect::<Result<Vec<_>>>()?;
    let entries = |cams: &[Camera]| -> Vec<CameraEntry> {
        cams.iter().zip(&cam_names).map(|(c, n)| CameraEntry::of(n, c)).collect()
    };
    // Metadata first (atomic writes), so a reader sees a consistent description at any time.
    let calibration = Calibration {
        cameras: entries(&nominal),
        framed: sequences
            .iter()
            .zip(&framed)
            .map(|((k, _), per_frame)| (sequence_name(*k).to_string(), per_frame.iter().map(|c| entries(c)).collect()))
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
    for ((kind, frames), framed) in sequences.iter().zip(&framed) {
        let seq = sequence_name(*kind);
        for (fi, frame) in frames.iter().enumerate() {
            let fname = format!("frame{fi:03}");
            let cameras = &framed[fi];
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
            // Held-out frames: the held-out lights' images (what the evaluation scores) and the
            // mask come from primary hits at the evaluation's samples per pixel.
            let held_out_frame = splits.test_frames[seq].contains(&fi);
            let eval_gbuffers: Vec<GBuffer> = if held_out_frame {
                cameras.iter().map(|c| GBuffer::trace(&geom, c, cfg.eval_samples_per_pixel, seed)).collect()
            } else {
                vec![]
            };
            let gbuffer = |ci: usize, li: usize| {
                if held_out_frame && rig.held_out.contains(&li) { &eval_gbuffers[ci] } else { &gbuffers[ci] }
            };
            let mask_gbuffers = if held_out_frame { &eval_gbuffers } else { &gbuffers };
            for (ci, g) in mask_gbuffers.iter().enumerate() {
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
                            let img = lit.shade(gbuffer(ci, li));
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
    let noise = NoiseFile {
        training_spp: cfg.samples_per_pixel,
        eval_spp: cfg.eval_samples_per_pixel,
        reference_spp: 4 * cfg.eval_samples_per_pixel,
        sequences: BTreeMap::new(),
    };
    let done = read_json::<NoiseFile>(&layout.noise()).ok();
    if done.as_ref().is_none_or(|d| {
        (d.training_spp, d.eval_spp, d.reference_spp) != (noise.training_spp, noise.eval_spp, noise.reference_spp)
    }) {
        let mut noise = noise;
        for ((kind, frames), framed) in sequences.iter().zip(&framed) {
            let seq = sequence_name(*kind);
            let Some(&fi) = splits.test_frames[seq].first() else { continue };
            let geom = frame_geometry(&models, &frames[fi])?;
            let seed = cfg.seed ^ (fi as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ NOISE_SEED;
            // Two cameras half the ring apart (palm and back) where there are two.
            let ring = framed[fi].len();
            let cams: Vec<usize> = if ring > 1 { vec![0, ring / 2] } else { vec![0] };
            let fname = format!("frame{fi:03}");
            let (mut sums, mut n) = ([0.0f64; 4], 0usize);
            for &li in &rig.held_out {
                let lit = LitScene::prepare(&geom, &[Light::Point(rig.lights[li])]);
                for &ci in &cams {
                    let cam = &framed[fi][ci];
                    let stored_path = layout.olat(seq, &fname, &cam_names[ci], &light_names[li]);
                    let stored = io::read_rgb(&stored_path)?;
                    let coverage = io::read_gray(&layout.mask(seq, &fname, &cam_names[ci]))?;
                    let mask = GrayImage::from_data(
                        coverage.width,
                        coverage.height,
                        coverage.data.iter().map(|&m| if m > 0.5 { 1.0 } else { 0.0 }).collect(),
                    )?;
                    let reference = lit.shade(&GBuffer::trace(&geom, cam, noise.reference_spp, seed));
                    let training = lit.shade(&GBuffer::trace(&geom, cam, cfg.samples_per_pixel, seed ^ 1));
                    let tm = |i: &RgbImage| tonemap::tonemap(i, 1.0);
                    let r = tm(&reference);
                    let (e, t) = (tm(&stored), tm(&training));
                    sums[0] += metrics::mse(&e, &r, Some(&mask))?;
                    sums[1] += metrics::ssim(&e, &r, Some(&mask))?;
                    sums[2] += metrics::mse(&t, &r, Some(&mask))?;
                    sums[3] += metrics::ssim(&t, &r, Some(&mask))?;
                    n += 1;
                }
            }
            if n > 0 {
                let m = |i: usize| sums[i] / n as f64;
                noise.sequences.insert(
                    seq.to_string(),
                    SequenceNoise {
                        images: n,
                        eval_mse_e3: m(0) * 1e3,
                        eval_ssim: m(1),
                        training_mse_e3: m(2) * 1e3,
                        training_ssim: m(3),
                    },
                );
            }
        }
        write_json(&layout.noise(), &noise)?;
    }
    Ok(summary)
}

/// Seed offset of the noise measurement's renders (other sample positions than the stored ones).
const NOISE_SEED: u64 = 0x4E01_5E00_F100_0001;
