//! The on-disk capture layout (see `CAPTURE.md`) and its validating reader [`Capture::open`].
//!
//! ```text
//! DIR/capture.json       what was captured (preset, subject, image size, spp, seed, sequences)
//! DIR/calibration.json   cameras: name, K (3×3), world_to_camera (3×4, OpenCV), width, height (the
//!                        nominal ring); framed: per sequence, per frame, the cameras as rendered
//! DIR/lights.json        the stage rig: centre, radius, lights (name, position m, intensity W/sr), held_out
//! DIR/frames.json        per sequence, per frame: the hands (side, θ[25] rad, root rotation xyzw + translation m)
//! DIR/splits.json        train/test frame indices per sequence, train/test light indices
//! DIR/noise.json         the measured noise of the ground truth (version 2; written last)
//! DIR/images/<seq>/<frame>/<cam>/<light>.exr   OLAT image, linear RGB float
//! DIR/images/<seq>/<frame>/<cam>/full.exr      every light on (the sum of the OLATs)
//! DIR/masks/<seq>/<frame>/<cam>.png            coverage fraction (8-bit), the same for every light
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use glam::{Quat, Vec3};
use rh_core::{Camera, GrayImage, RgbImage};
use rh_hand::{AtlasKind, HandModel, Pose, RootTransform, SequenceKind, Side};
use rh_light::{PointLight, StageRig};
use serde::{Deserialize, Serialize, de::DeserializeOwned};

use crate::{Result, StageError};

/// Layout version written to `capture.json`: 2 stores the cameras framed on every frame's hands
/// in `calibration.json`; 1 (still read) used the nominal ring for every frame.
pub const CAPTURE_VERSION: u32 = 2;
/// The oldest layout version [`Capture::open`] reads.
pub const OLDEST_CAPTURE_VERSION: u32 = 1;

/// `capture.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaptureInfo {
    pub version: u32,
    pub preset: String,
    pub subject: String,
    pub width: u32,
    pub height: u32,
    /// Samples per pixel of the training images.
    pub samples_per_pixel: u32,
    /// Layout version 2: samples per pixel of the held-out images (held-out frames × held-out
    /// lights, and the masks of held-out frames); version 1 rendered those at `samples_per_pixel`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_samples_per_pixel: Option<u32>,
    pub seed: u64,
    /// Sequence names, in order ("right", "left", "both").
    pub sequences: Vec<String>,
    /// Atlas layout of a procedural subject (`rh_hand::AtlasKind::name`); captures written
    /// before the field used the uniform layout.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub atlas: Option<String>,
}

impl CaptureInfo {
    /// The atlas layout of the capture's procedural hand ([`CaptureInfo::atlas`]).
    pub fn atlas_kind(&self) -> Result<AtlasKind> {
        match &self.atlas {
            None => Ok(AtlasKind::Uniform),
            Some(name) => AtlasKind::parse(name).map_err(|e| StageError::invalid("atlas", e)),
        }
    }

    /// The capture subject's hand model of one side, with the capture's atlas.
    pub fn hand_model(&self, side: Side) -> Result<HandModel> {
        Ok(HandModel::load_with(&self.subject, side, self.atlas_kind()?)?)
    }
}

/// The measured noise of a sequence's ground truth (`noise.json`, see [`NoiseFile`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceNoise {
    /// Images compared (held-out lights × the cameras measured, on the first held-out frame).
    pub images: usize,
    /// Held-out images as stored (`eval_spp`) against the same images at `reference_spp`: the
    /// score a perfect model would get. Mean MSE × 10³ and SSIM, the evaluation's tone map and mask.
    pub eval_mse_e3: f64,
    pub eval_ssim: f64,
    /// The same images at the training spp against `reference_spp`: the noise the networks
    /// are trained through.
    pub training_mse_e3: f64,
    pub training_ssim: f64,
}

/// `noise.json`: how far the capture's images are from converged, measured by rendering a
/// subset again with 4× the held-out samples per pixel and other sample positions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoiseFile {
    pub training_spp: u32,
    pub eval_spp: u32,
    pub reference_spp: u32,
    /// Per sequence name.
    pub sequences: BTreeMap<String, SequenceNoise>,
}

/// One camera of `calibration.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraEntry {
    pub name: String,
    #[serde(rename = "K")]
    pub k: [[f32; 3]; 3],
    pub world_to_camera: [[f32; 4]; 3],
    pub width: u32,
    pub height: u32,
}

impl CameraEntry {
    /// The entry of camera `c` named `name`.
    pub fn of(name: &str, c: &Camera) -> CameraEntry {
        CameraEntry {
            name: name.into(),
            k: c.k(),
            world_to_camera: c.world_to_camera(),
            width: c.width,
            height: c.height,
        }
    }
}

/// `calibration.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// The camera names, in order, with the nominal ring (layout version 1: the cameras of every
    /// frame).
    pub cameras: Vec<CameraEntry>,
    /// Layout version 2: per sequence name, per frame, the cameras as rendered (same names and
    /// order as `cameras`).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub framed: BTreeMap<String, Vec<Vec<CameraEntry>>>,
}

/// One light of `lights.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightEntry {
    pub name: String,
    /// Metres.
    pub position: [f32; 3],
    /// W/sr per RGB channel.
    pub intensity: [f32; 3],
}

/// `lights.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightsFile {
    pub center: [f32; 3],
    pub radius: f32,
    pub lights: Vec<LightEntry>,
    pub held_out: Vec<usize>,
}

/// A hand of a frame in `frames.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandEntry {
    pub side: Side,
    /// θ, 25 joint angles in radians.
    pub theta: Vec<f32>,
    /// Root rotation quaternion (x, y, z, w): canonical hand frame → world.
    pub root_rotation_xyzw: [f32; 4],
    /// Root translation in metres.
    pub root_translation: [f32; 3],
}

impl HandEntry {
    pub fn pose(&self) -> Result<Pose> {
        let v: Vec<f64> = self.theta.iter().map(|&t| t as f64).collect();
        Ok(Pose::from_slice(&v)?)
    }
    pub fn root(&self) -> RootTransform {
        RootTransform {
            rotation: Quat::from_array(self.root_rotation_xyzw).normalize(),
            translation: Vec3::from_array(self.root_translation),
        }
    }
}

/// A frame of `frames.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameEntry {
    pub name: String,
    pub hands: Vec<HandEntry>,
}

impl FrameEntry {
    /// The hands of the frame as the rig poses them.
    pub fn frame(&self) -> Result<rh_hand::Frame> {
        let hands = self
            .hands
            .iter()
            .map(|h| Ok(rh_hand::sequence::HandInstance { side: h.side, pose: h.pose()?, root: h.root() }))
            .collect::<Result<Vec<_>>>()?;
        Ok(rh_hand::Frame { hands })
    }
}

/// A sequence of `frames.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceEntry {
    pub name: String,
    pub kind: SequenceKind,
    pub frames: Vec<FrameEntry>,
}

/// `frames.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesFile {
    pub sequences: Vec<SequenceEntry>,
}

/// `splits.json`: indices into the frames of each sequence and into the lights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Splits {
    pub train_frames: BTreeMap<String, Vec<usize>>,
    pub test_frames: BTreeMap<String, Vec<usize>>,
    pub train_lights: Vec<usize>,
    pub test_lights: Vec<usize>,
}

/// Paths of a capture's files.
#[derive(Clone, Debug)]
pub struct Layout {
    pub dir: PathBuf,
}

impl Layout {
    pub fn info(&self) -> PathBuf {
        self.dir.join("capture.json")
    }
    pub fn calibration(&self) -> PathBuf {
        self.dir.join("calibration.json")
    }
    pub fn lights(&self) -> PathBuf {
        self.dir.join("lights.json")
    }
    pub fn frames(&self) -> PathBuf {
        self.dir.join("frames.json")
    }
    pub fn splits(&self) -> PathBuf {
        self.dir.join("splits.json")
    }
    pub fn noise(&self) -> PathBuf {
        self.dir.join("noise.json")
    }
    pub fn olat(&self, seq: &str, frame: &str, cam: &str, light: &str) -> PathBuf {
        self.dir.join("images").join(seq).join(frame).join(cam).join(format!("{light}.exr"))
    }
    pub fn full(&self, seq: &str, frame: &str, cam: &str) -> PathBuf {
        self.dir.join("images").join(seq).join(frame).join(cam).join("full.exr")
    }
    pub fn mask(&self, seq: &str, frame: &str, cam: &str) -> PathBuf {
        self.dir.join("masks").join(seq).join(frame).join(format!("{cam}.png"))
    }
}

/// Reads and parses a JSON file with an error naming it.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| StageError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| StageError::file(path, e.to_string()))
}

/// Writes a JSON file atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(value).map_err(|e| StageError::file(path, e.to_string()))?;
    Ok(rh_core::io::write_atomic(path, text.as_bytes())?)
}

/// An opened, validated capture.
#[derive(Clone, Debug)]
pub struct Capture {
    pub layout: Layout,
    pub info: CaptureInfo,
    pub calibration: Calibration,
    /// Cameras built from the calibration, per sequence, per frame, per camera (see
    /// [`Capture::camera`]).
    cameras: Vec<Vec<Vec<Camera>>>,
    pub lights: LightsFile,
    /// The rig built from `lights.json`.
    pub rig: StageRig,
    pub frames: FramesFile,
    pub splits: Splits,
    /// `noise.json` where the capture has one (layout version 2, once complete).
    pub noise: Option<NoiseFile>,
}

impl Capture {
    /// Only `DIR/capture.json` (what was captured: preset, subject, sizes), checked for its
    /// version, without reading or validating the rest of the capture.
    pub fn read_info(dir: &Path) -> Result<CaptureInfo> {
        let layout = Layout { dir: dir.to_path_buf() };
        let info: CaptureInfo = read_json(&layout.info())?;
        if !(OLDEST_CAPTURE_VERSION..=CAPTURE_VERSION).contains(&info.version) {
            return Err(StageError::file(
                layout.info(),
                format!("version {} (expected {OLDEST_CAPTURE_VERSION} to {CAPTURE_VERSION})", info.version),
            ));
        }
        if let Err(e) = info.atlas_kind() {
            return Err(StageError::file(layout.info(), e.to_string()));
        }
        Ok(info)
    }

    /// Opens `dir`: parses every JSON file, checks them against each other and checks that every
    /// image and mask exists (the first missing or malformed file is named in the error).
    pub fn open(dir: &Path) -> Result<Capture> {
        let layout = Layout { dir: dir.to_path_buf() };
        let info = Capture::read_info(dir)?;
        match (info.version, info.eval_samples_per_pixel) {
            (1, None) => {}
            (1, Some(_)) => {
                return Err(StageError::file(layout.info(), "eval_samples_per_pixel: not part of version 1"));
            }
            (_, Some(n)) if (1..=4096).contains(&n) => {}
            (_, n) => {
                return Err(StageError::file(
                    layout.info(),
                    format!("eval_samples_per_pixel: {n:?} is not in 1..=4096"),
                ));
            }
        }
        if !(1..=4096).contains(&info.samples_per_pixel) {
            return Err(StageError::file(layout.info(), "samples_per_pixel: not in 1..=4096"));
        }
        let calibration: Calibration = read_json(&layout.calibration())?;
        let cal_path = layout.calibration();
        if calibration.cameras.is_empty() {
            return Err(StageError::file(&cal_path, "cameras: empty"));
        }
        let build = |what: &str, list: &[CameraEntry]| -> Result<Vec<Camera>> {
            list.iter()
                .enumerate()
                .map(|(i, c)| {
                    if (c.width, c.height) != (info.width, info.height) {
                        return Err(StageError::file(
                            &cal_path,
                            format!(
                                "{what}[{i}]: {}×{} differs from the images' {}×{}",
                                c.width, c.height, info.width, info.height
                            ),
                        ));
                    }
                    Camera::from_k_rt(c.k, &c.world_to_camera, c.width, c.height)
                        .map_err(|e| StageError::file(&cal_path, format!("{what}[{i}]: {e}")))
                })
                .collect()
        };
        let nominal = build("cameras", &calibration.cameras)?;
        let lights: LightsFile = read_json(&layout.lights())?;
        let lp = layout.lights();
        let pl = lights
            .lights
            .iter()
            .enumerate()
            .map(|(i, l)| {
                PointLight::new(Vec3::from_array(l.position), Vec3::from_array(l.intensity))
                    .map_err(|e| StageError::file(&lp, format!("lights[{i}]: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        if pl.is_empty() || lights.held_out.iter().any(|&i| i >= pl.len()) {
            return Err(StageError::file(&lp, "lights empty or held_out index out of range"));
        }
        let rig = StageRig {
            lights: pl,
            center: Vec3::from_array(lights.center),
            radius: lights.radius,
            held_out: lights.held_out.clone(),
        };
        let frames: FramesFile = read_json(&layout.frames())?;
        let fp = layout.frames();
        let names: Vec<&str> = frames.sequences.iter().map(|s| s.name.as_str()).collect();
        if names != info.sequences.iter().map(|s| s.as_str()).collect::<Vec<_>>() {
            return Err(StageError::file(
                &fp,
                format!("sequences {names:?} differ from capture.json's {:?}", info.sequences),
            ));
        }
        for s in &frames.sequences {
            for (fi, f) in s.frames.iter().enumerate() {
                for (hi, h) in f.hands.iter().enumerate() {
                    h.pose().map_err(|e| StageError::file(&fp, format!("{}.frames[{fi}].hands[{hi}]: {e}", s.name)))?;
                }
            }
        }
        let splits: Splits = read_json(&layout.splits())?;
        let sp = layout.splits();
        for s in &frames.sequences {
            for (what, m) in [("train_frames", &splits.train_frames), ("test_frames", &splits.test_frames)] {
                let list =
                    m.get(&s.name).ok_or_else(|| StageError::file(&sp, format!("{what}: no entry for {}", s.name)))?;
                if list.iter().any(|&i| i >= s.frames.len()) {
                    return Err(StageError::file(&sp, format!("{what}.{}: frame index out of range", s.name)));
                }
            }
        }
        if splits.train_lights.iter().chain(&splits.test_lights).any(|&i| i >= rig.len()) {
            return Err(StageError::file(&sp, "light index out of range"));
        }
        // Per sequence, per frame, per camera.
        let cameras: Vec<Vec<Vec<Camera>>> = if info.version >= 2 {
            let names: Vec<&str> = calibration.cameras.iter().map(|c| c.name.as_str()).collect();
            if calibration.framed.len() != frames.sequences.len() {
                return Err(StageError::file(&cal_path, "framed: one entry per sequence expected"));
            }
            frames
                .sequences
                .iter()
                .map(|s| {
                    let per_frame = calibration
                        .framed
                        .get(&s.name)
                        .ok_or_else(|| StageError::file(&cal_path, format!("framed: no entry for {}", s.name)))?;
                    if per_frame.len() != s.frames.len() {
                        return Err(StageError::file(
                            &cal_path,
                            format!(
                                "framed.{}: {} frames, frames.json has {}",
                                s.name,
                                per_frame.len(),
                                s.frames.len()
                            ),
                        ));
                    }
                    per_frame
                        .iter()
                        .enumerate()
                        .map(|(fi, list)| {
                            let what = format!("framed.{}[{fi}]", s.name);
                            if list.iter().map(|c| c.name.as_str()).ne(names.iter().copied()) {
                                return Err(StageError::file(
                                    &cal_path,
                                    format!("{what}: camera names differ from `cameras`"),
                                ));
                            }
                            build(&what, list)
                        })
                        .collect::<Result<Vec<_>>>()
                })
                .collect::<Result<Vec<_>>>()?
        } else {
            if !calibration.framed.is_empty() {
                return Err(StageError::file(&cal_path, "framed: not part of layout version 1"));
            }
            frames.sequences.iter().map(|s| vec![nominal.clone(); s.frames.len()]).collect()
        };
        let noise = if layout.noise().exists() { Some(read_json::<NoiseFile>(&layout.noise())?) } else { None };
        let capture = Capture { layout, info, calibration, cameras, lights, rig, frames, splits, noise };
        for s in &capture.frames.sequences {
            for f in &s.frames {
                for c in &capture.calibration.cameras {
                    let mut files = vec![
                        capture.layout.mask(&s.name, &f.name, &c.name),
                        capture.layout.full(&s.name, &f.name, &c.name),
                    ];
                    files.extend(
                        capture.lights.lights.iter().map(|l| capture.layout.olat(&s.name, &f.name, &c.name, &l.name)),
                    );
                    if let Some(missing) = files.iter().find(|p| !p.is_file()) {
                        return Err(StageError::file(missing, "missing from the capture"));
                    }
                }
            }
        }
        Ok(capture)
    }

    /// Number of cameras (the same for every frame).
    pub fn camera_count(&self) -> usize {
        self.calibration.cameras.len()
    }

    /// The camera `cam` as it rendered frame `frame` of sequence `seq` (framed on that frame's
    /// hands; the nominal ring for layout version 1). Panics on indices out of range, like slice
    /// indexing: sample keys come from [`Capture::open`]'s validated counts.
    pub fn camera(&self, seq: usize, frame: usize, cam: usize) -> &Camera {
        &self.cameras[seq][frame][cam]
    }

    fn names(&self, seq: usize, frame: usize, cam: usize) -> Result<(&str, &str, &str)> {
        let s = self
            .frames
            .sequences
            .get(seq)
            .ok_or_else(|| StageError::invalid("sequence", format!("{seq} out of range")))?;
        let f = s.frames.get(frame).ok_or_else(|| StageError::invalid("frame", format!("{frame} out of range")))?;
        let c = self
            .calibration
            .cameras
            .get(cam)
            .ok_or_else(|| StageError::invalid("camera", format!("{cam} out of range")))?;
        Ok((&s.name, &f.name, &c.name))
    }

    fn checked(&self, img: RgbImage, path: &Path) -> Result<RgbImage> {
        if (img.width, img.height) != (self.info.width, self.info.height) {
            return Err(StageError::file(
                path,
                format!("{}×{} (expected {}×{})", img.width, img.height, self.info.width, self.info.height),
            ));
        }
        Ok(img)
    }

    /// The OLAT image of (sequence, frame, camera, light) by index.
    pub fn read_olat(&self, seq: usize, frame: usize, cam: usize, light: usize) -> Result<RgbImage> {
        let (s, f, c) = self.names(seq, frame, cam)?;
        let l = self
            .lights
            .lights
            .get(light)
            .ok_or_else(|| StageError::invalid("light", format!("{light} out of range")))?;
        let p = self.layout.olat(s, f, c, &l.name);
        self.checked(rh_core::io::read_rgb(&p)?, &p)
    }

    /// The fully lit image of (sequence, frame, camera).
    pub fn read_full(&self, seq: usize, frame: usize, cam: usize) -> Result<RgbImage> {
        let (s, f, c) = self.names(seq, frame, cam)?;
        let p = self.layout.full(s, f, c);
        self.checked(rh_core::io::read_rgb(&p)?, &p)
    }

    /// The coverage mask of (sequence, frame, camera).
    pub fn read_mask(&self, seq: usize, frame: usize, cam: usize) -> Result<GrayImage> {
        let (s, f, c) = self.names(seq, frame, cam)?;
        let p = self.layout.mask(s, f, c);
        let m = rh_core::io::read_gray(&p)?;
        if (m.width, m.height) != (self.info.width, self.info.height) {
            return Err(StageError::file(&p, "mask size differs from the images"));
        }
        Ok(m)
    }
}
