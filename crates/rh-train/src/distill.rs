//! Distillation samples for the student and DRAM (issue 6, DESIGN §2–§3): (frame, camera,
//! environment draw) of the capture's training frames, with the **teacher's** render under the
//! draw's map as the target.
//!
//! - **Keys**: training frames of every sequence × the run's `draws` training-map draws
//!   ([`crate::envset`]) × `cameras_per_draw` of the capture's cameras per (frame, draw),
//!   cycling through the cameras (`SampleKey::light` holds the draw index).
//! - **Targets**: the teacher under the map = Σ over the map's `rows × cols` directional lights of
//!   its OLAT outputs ([`crate::infer::olat_sum`], chunked; deep shadows at the env config's
//!   resolution), rendered through the frame's plan, divided by the map's `Ē / π` (the
//!   normalisation of [`crate::envset`]): linear radiance of the hand under the map scaled to
//!   unit mean irradiance. Written once, atomically, as EXR under
//!   `TEACHER/distill/<set>/<seq>/<frame>_<cam>_draw<NNN>.exr` ([`distill_dir`]: the set is
//!   shared by the student and DRAM runs of a teacher with the same settings) with
//!   `distill.json` naming the teacher run, its checkpoint step and the draws; a rerun (or
//!   `--resume`) reuses every file whose manifest matches and regenerates the set when the teacher
//!   or the draws changed.
//! - **Inputs**: the student's UV features (visibility per (frame, draw), features per camera) or
//!   DRAM's hand-local map, cached in memory; plans and masks come from the [`SampleSource`].
//! - The sample's light factor is 1 (the prediction and the target are both normalised), so the
//!   losses are the teacher's, on the same 0–255 scale.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::rc::Rc;

use glam::{Quat, Vec3};
use rh_core::{RgbImage, io};
use rh_light::{DirectionalLight, Light};
use rh_stage::Capture;
use rh_volume::uvfeatures::Visibility;
use tch::{Kind, Tensor};

use crate::config::{EnvConfig, Method};
use crate::envset::{self, EnvDraw, EnvSet, EnvSplit};
use crate::error::{Result, TrainError};
use crate::eval::load_run;
use crate::infer::{self, HandsFrame, InferTimes, StudentInputs};
use crate::model::render_slab;
use crate::sample::{Sample, SampleKey, SampleSource, image_tensor};

/// `RUN/distill/distill.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    pub teacher: PathBuf,
    pub teacher_step: u64,
    pub rows: u32,
    pub cols: u32,
    pub shadow_resolution: usize,
    pub draws: Vec<EnvDraw>,
}

/// The hands of a capture frame as the networks see them (meshes, θ, roots, grid) at the
/// sizes of `cfg`.
pub fn capture_frame(
    source: &mut SampleSource,
    seq: usize,
    frame: usize,
    cfg: &crate::TrainConfig,
) -> Result<HandsFrame> {
    let meshes = source.meshes(seq, frame)?;
    let entry = &source.capture.frames.sequences[seq].frames[frame];
    let thetas: Vec<Vec<f32>> = entry.hands.iter().map(|h| h.theta.clone()).collect();
    let roots: Vec<_> =
        entry.hands.iter().map(|h| (h.side, Quat::from_array(h.root_rotation_xyzw).normalize())).collect();
    let sides: Vec<_> = roots.iter().map(|r| r.0).collect();
    HandsFrame::new(meshes, &thetas, roots, &source.templates(&sides)?, cfg, source.device())
}

/// Where the distillation set of `cfg` lives: `TEACHER/distill/<rows>x<cols>_s<shadow>_d<draws>_c<cameras>_seed<seed>`,
/// shared by every student and DRAM run of the teacher with the same settings.
pub fn distill_dir(cfg: &EnvConfig, seed: u64) -> PathBuf {
    cfg.teacher.join("distill").join(format!(
        "{}x{}_s{}_d{}_c{}_seed{seed}",
        cfg.rows, cfg.cols, cfg.shadow_resolution, cfg.draws, cfg.cameras_per_draw
    ))
}

/// Distillation samples of one student or DRAM run.
pub struct EnvSource {
    pub cfg: EnvConfig,
    pub method: Method,
    pub envs: EnvSet,
    pub draws: Vec<EnvDraw>,
    pub dir: PathBuf,
    lights: Vec<Vec<DirectionalLight>>,
    frames: HashMap<(usize, usize), Rc<HandsFrame>>,
    student: HashMap<(usize, usize), Rc<StudentInputs>>,
    vis: HashMap<(usize, usize, usize), Rc<Visibility>>,
    inputs: HashMap<SampleKey, Tensor>,
    targets: HashMap<SampleKey, Tensor>,
    prepared: bool,
    /// Where the teacher renders' time went.
    pub prepare_times: InferTimes,
}

impl EnvSource {
    /// The source of a run with `cfg` (draws seeded by `seed`).
    pub fn new(cfg: &EnvConfig, method: Method, seed: u64) -> Result<EnvSource> {
        let envs = EnvSet::open(&cfg.envmaps)?;
        let draws = envs.draws(EnvSplit::Train, cfg.draws, seed)?;
        let lights =
            draws.iter().map(|d| envset::lights(&envs.map(d)?, cfg.rows, cfg.cols)).collect::<Result<Vec<_>>>()?;
        Ok(EnvSource {
            cfg: cfg.clone(),
            method,
            envs,
            draws,
            dir: distill_dir(cfg, seed),
            lights,
            frames: HashMap::new(),
            student: HashMap::new(),
            vis: HashMap::new(),
            inputs: HashMap::new(),
            targets: HashMap::new(),
            prepared: false,
            prepare_times: InferTimes::default(),
        })
    }

    /// Training keys: train frames × draws × `cameras_per_draw` cameras (see the module doc).
    pub fn keys(&self, capture: &Capture) -> Vec<SampleKey> {
        let cams = capture.cameras.len();
        let per = self.cfg.cameras_per_draw.min(cams);
        let mut keys = Vec::new();
        let mut next = 0usize;
        for (si, seq) in capture.frames.sequences.iter().enumerate() {
            for &frame in capture.splits.train_frames.get(&seq.name).map(|v| v.as_slice()).unwrap_or(&[]) {
                for d in 0..self.draws.len() {
                    for j in 0..per {
                        keys.push(SampleKey { seq: si, frame, cam: (next + j) % cams, light: d });
                    }
                    next += per;
                }
            }
        }
        keys
    }

    /// The target file of a key.
    pub fn target_path(&self, capture: &Capture, key: SampleKey) -> PathBuf {
        let seq = &capture.frames.sequences[key.seq];
        self.dir.join(&seq.name).join(format!(
            "{}_{}_draw{:03}.exr",
            seq.frames[key.frame].name, capture.calibration.cameras[key.cam].name, key.light
        ))
    }

    fn manifest_path(&self) -> PathBuf {
        self.dir.join("distill.json")
    }

    /// Renders the teacher targets of `keys` that are not on disk yet (see the module doc),
    /// calling `progress(n)` per finished image.
    pub fn prepare(&mut self, source: &mut SampleSource, keys: &[SampleKey], progress: &dyn Fn(u64)) -> Result<()> {
        if self.prepared {
            return Ok(());
        }
        let teacher = load_run(&self.cfg.teacher)?;
        if teacher.cfg.method != Method::Teacher {
            return Err(TrainError::config(
                teacher.dir.join("config.toml"),
                format!("method is {:?}: the student and DRAM distil a teacher run", teacher.cfg.method.name()),
            ));
        }
        let manifest = Manifest {
            teacher: self.cfg.teacher.clone(),
            teacher_step: teacher.step,
            rows: self.cfg.rows,
            cols: self.cfg.cols,
            shadow_resolution: self.cfg.shadow_resolution,
            draws: self.draws.clone(),
        };
        let mpath = self.manifest_path();
        let same = std::fs::read_to_string(&mpath)
            .ok()
            .and_then(|t| serde_json::from_str::<Manifest>(&t).ok())
            .is_some_and(|m| m == manifest);
        if !same && self.dir.exists() {
            std::fs::remove_dir_all(&self.dir).map_err(|source| TrainError::Io { path: self.dir.clone(), source })?;
        }
        std::fs::create_dir_all(&self.dir).map_err(|source| TrainError::Io { path: self.dir.clone(), source })?;
        let json =
            serde_json::to_string_pretty(&manifest).map_err(|e| TrainError::invalid("distill.json", e.to_string()))?;
        io::write_atomic(&mpath, json.as_bytes())?;
        // Group the missing targets by (seq, frame, draw): shadows and light features are shared
        // by the cameras of a group.
        let mut groups: BTreeMap<(usize, usize, usize), Vec<usize>> = BTreeMap::new();
        for k in keys {
            if self.target_path(&source.capture, *k).exists() {
                progress(1);
            } else {
                groups.entry((k.seq, k.frame, k.light)).or_default().push(k.cam);
            }
        }
        let renderer_rt = teacher.rt;
        let mut times = InferTimes::default();
        for ((seq, frame, draw), cams) in groups {
            let hands = capture_frame(source, seq, frame, &teacher.cfg)?;
            let lights = &self.lights[draw];
            let olat: Vec<Light> =
                lights.iter().filter(|l| l.irradiance.max_element() > 0.0).map(|l| Light::Directional(*l)).collect();
            let mut views = Vec::new();
            let mut plans = Vec::new();
            for &cam in &cams {
                let (plan, v, _) = source.view_parts(seq, frame, cam)?;
                views.push(v);
                plans.push(plan);
            }
            let slabs = infer::olat_sum(
                &teacher.model,
                &renderer_rt,
                &hands,
                &views,
                &olat,
                self.cfg.shadow_resolution,
                self.cfg.light_chunk,
                &mut times,
            )?;
            let unit = envset::mean_irradiance(lights) / crate::sample::REFERENCE_IRRADIANCE;
            let inv = Vec3::select(unit.cmpgt(Vec3::ZERO), unit.recip(), Vec3::ZERO);
            for ((slab, plan), &cam) in slabs.iter().zip(&plans).zip(&cams) {
                let img = tch::no_grad(|| render_slab(slab, plan));
                let mut img = infer::tensor_image(&img)?;
                for p in &mut img.data {
                    *p *= inv;
                }
                let path = self.target_path(&source.capture, SampleKey { seq, frame, cam, light: draw });
                if let Some(parent) = path.parent() {
                    std::fs::create_dir_all(parent)
                        .map_err(|source| TrainError::Io { path: parent.to_path_buf(), source })?;
                }
                io::write_rgb(&path, &img)?;
                progress(1);
            }
        }
        self.prepare_times = times;
        self.prepared = true;
        Ok(())
    }

    fn frame(
        &mut self,
        source: &mut SampleSource,
        seq: usize,
        frame: usize,
        cfg: &crate::TrainConfig,
    ) -> Result<Rc<HandsFrame>> {
        if let Some(f) = self.frames.get(&(seq, frame)) {
            return Ok(f.clone());
        }
        let f = Rc::new(capture_frame(source, seq, frame, cfg)?);
        self.frames.insert((seq, frame), f.clone());
        Ok(f)
    }

    fn input(&mut self, source: &mut SampleSource, key: SampleKey, cfg: &crate::TrainConfig) -> Result<Tensor> {
        if let Some(t) = self.inputs.get(&key) {
            return Ok(t.shallow_clone());
        }
        let device = source.device();
        let draw = key.light;
        let lights = self.lights.get(draw).ok_or_else(|| TrainError::invalid("env draw", "out of range"))?.clone();
        let t = if self.method == Method::Student {
            let f = self.frame(source, key.seq, key.frame, cfg)?;
            let inputs = match self.student.get(&(key.seq, key.frame)) {
                Some(s) => s.clone(),
                None => {
                    let s = Rc::new(StudentInputs::new(&f, self.cfg.uv)?);
                    self.student.insert((key.seq, key.frame), s.clone());
                    s
                }
            };
            let vis = match self.vis.get(&(key.seq, key.frame, draw)) {
                Some(v) => v.clone(),
                None => {
                    let v = Rc::new(inputs.visibility(&lights));
                    self.vis.insert((key.seq, key.frame, draw), v.clone());
                    v
                }
            };
            let origin = source.capture.cameras[key.cam].origin();
            inputs.features(origin, &lights, &vis, device)?
        } else {
            let f = self.frame(source, key.seq, key.frame, cfg)?;
            let map = self.envs.map(&self.draws[draw])?;
            infer::dram_input(&map, &f, self.cfg.rows, self.cfg.cols, device)?
        };
        self.inputs.insert(key, t.shallow_clone());
        Ok(t)
    }

    fn target(&mut self, capture: &Capture, key: SampleKey, device: tch::Device) -> Result<Tensor> {
        if let Some(t) = self.targets.get(&key) {
            return Ok(t.shallow_clone());
        }
        let path = self.target_path(capture, key);
        let img: RgbImage = io::read_rgb(&path)?;
        if img.first_non_finite().is_some() {
            return Err(TrainError::config(path, "contains NaN or infinite values"));
        }
        let t = image_tensor(&img, 255.0, device);
        self.targets.insert(key, t.shallow_clone());
        Ok(t)
    }

    /// The sample of `key` (the targets must have been prepared).
    pub fn get(&mut self, source: &mut SampleSource, key: SampleKey, cfg: &crate::TrainConfig) -> Result<Sample> {
        let device = source.device();
        let (plan, _, mask) = source.view_parts(key.seq, key.frame, key.cam)?;
        let theta = source.theta(key.seq, key.frame)?;
        let features = self.input(source, key, cfg)?;
        let target = self.target(&source.capture, key, device)?;
        if target.size()[2..] != mask.size()[2..] {
            return Err(TrainError::config(
                self.target_path(&source.capture, key),
                "image size differs from the capture's (stale distillation set? delete RUN/distill)",
            ));
        }
        Ok(Sample {
            key,
            features,
            transmittance: Tensor::zeros([1], (Kind::Float, device)),
            light_factor: Tensor::ones([1, 1, 1, 1], (Kind::Float, device)),
            theta,
            plan,
            target,
            mask,
        })
    }
}
