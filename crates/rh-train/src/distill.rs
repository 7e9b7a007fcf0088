//! Distillation samples for the student and DRAM (`docs/ARCHITECTURE.md`, "Distillation basis"): (frame, camera,
//! environment draw) of the capture's training frames, with the **teacher's** render under the
//! draw's map as the target.
//!
//! The teacher is linear in the lights (its env-map render is the sum of its OLAT outputs), and a
//! map's `rows × cols` directional lights sit at fixed cell centres. So the set stores, per
//! (training frame, camera), the teacher's image under **each** cell's light at unit irradiance
//! (the frame's *basis*), and the target of any draw is the weighted sum `Σ_l E_l ⊙ basis_l`:
//! the teacher pays one deep shadow per light and frame and one U-Net pass per light and camera,
//! however many map draws the student sees.
//!
//! - **Draws**: `draws` seeded (training map, rotation) draws ([`crate::envset`]); rotations
//!   snap to multiples of `360° / cols` so that the rotated map's cells land on the basis cells
//!   (each draw's lights are matched to the basis by direction). Then `procedural` draws of
//!   seeded procedural maps ([`envset::procedural_map`]: sky, ground and one to three lobes of
//!   random colour, size and power), whose cells are the basis cells by construction: the
//!   captured maps are few (7 training maps), and a student that sees only them learns their
//!   colour balance instead of reading it from its lighting features.
//! - **Keys**: training frames of every sequence × `cameras_per_frame` of the capture's cameras
//!   (in turn) × draws (`SampleKey::light` holds the draw index).
//! - **Basis**: [`rh_infer::olat::olat_images`] (chunked; deep shadows at the env config's
//!   resolution), written once, atomically, as raw little-endian IEEE half floats `[L, 3, H, W]`
//!   (0–255 scale) under `TEACHER/distill/<set>/<seq>/<frame>_<cam>.f16` ([`distill_dir`]: shared
//!   by the student and DRAM runs of a teacher with the same settings) with `distill.json` naming
//!   the teacher run, its checkpoint step, the light grid, the plans' silhouette rays (the bases
//!   are rendered through the student's or DRAM's own plans) and the shape; a rerun (or `--resume`)
//!   reuses every file whose manifest matches and regenerates the set when the teacher changed.
//! - **Targets**: `Σ_l E_l ⊙ basis_l` divided by the draw's `Ē / π` (the normalisation of
//!   [`crate::envset`]): the hand under the map scaled to unit mean irradiance, on the 0–255
//!   scale.
//! - **Inputs**: the student's UV features (visibility traced once per frame toward the basis
//!   lights and reordered per draw, features per camera) or
//!   DRAM's hand-local map, cached in memory; plans and masks come from the [`SampleSource`].
//! - The sample's light factor is 1 (the prediction and the target are both normalised), so the
//!   losses are the teacher's, on the same 0–255 scale.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use std::time::Instant;

use glam::Vec3;
use rh_core::io;
use rh_light::{DirectionalLight, Light};
use rh_stage::Capture;
use rh_volume::uvfeatures::Visibility;
use tch::{Kind, Tensor};

use crate::envset::{self, EnvDraw, EnvSet, EnvSplit};
use crate::error::{Result, TrainError};
use crate::sample::{Sample, SampleKey, SampleSource};
use rh_infer::env::{StudentInputs, dram_input, map_lights, mean_irradiance};
use rh_infer::light::REFERENCE_IRRADIANCE;
use rh_infer::olat::olat_images;
use rh_infer::{EnvConfig, HandsFrame, InferTimes, Method, load_run};

/// `RUN/distill/distill.json`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Manifest {
    pub teacher: PathBuf,
    pub teacher_step: u64,
    pub rows: u32,
    pub cols: u32,
    pub shadow_resolution: usize,
    /// Rays per pixel side at the silhouette of the plans the bases are rendered through (the
    /// student's or DRAM's `plan_rays`; absent in sets written before it existed: 1).
    #[serde(default = "one_ray")]
    pub plan_rays: u32,
    /// Shape of every basis file: lights, 3, image height, width.
    pub shape: [usize; 4],
}

fn one_ray() -> u32 {
    1
}

/// Where the distillation basis of `cfg` rendered through plans of `plan_rays` rays per pixel
/// side at the silhouette lives: `TEACHER/distill/basis_<rows>x<cols>_s<shadow>` for one ray,
/// with `_rays<n>` appended for more, shared by every student and DRAM run of the teacher with the
/// same light grid and plans (a run with more cameras per frame adds files).
pub fn distill_dir(cfg: &EnvConfig, plan_rays: u32) -> PathBuf {
    let rays = if plan_rays > 1 { format!("_rays{plan_rays}") } else { String::new() };
    cfg.teacher.join("distill").join(format!("basis_{}x{}_s{}{rays}", cfg.rows, cfg.cols, cfg.shadow_resolution))
}

/// Distillation samples of one student or DRAM run.
pub struct EnvSource {
    pub cfg: EnvConfig,
    pub method: Method,
    pub envs: EnvSet,
    pub draws: Vec<EnvDraw>,
    pub dir: PathBuf,
    /// The run's `plan_rays`: the bases are rendered through its plans.
    plan_rays: u32,
    lights: Vec<Vec<DirectionalLight>>,
    /// The grid's lights at unit irradiance ([`basis_lights`]).
    basis: Vec<DirectionalLight>,
    /// Per draw: the weight `E_l / (Ē/π)` (per channel) of each basis light, `[L, 3, 1]`.
    weights: Vec<Tensor>,
    /// Per draw: the basis light at each of the draw's lights' directions ([`basis_match`]).
    draw_basis: Vec<Vec<usize>>,
    /// Basis images per (seq, frame, camera), `[L, 3, H·W]` (0–255 scale).
    bases: HashMap<(usize, usize, usize), Tensor>,
    frames: HashMap<(usize, usize), Rc<HandsFrame>>,
    student: HashMap<(usize, usize), Rc<StudentInputs>>,
    /// Texel visibility toward the basis lights per (seq, frame); a draw's is a reordering.
    vis: HashMap<(usize, usize), Rc<Visibility>>,
    inputs: HashMap<SampleKey, Tensor>,
    prepared: bool,
    /// Where the teacher renders' time went.
    pub prepare_times: InferTimes,
    /// Where the samples' time went (all `get` calls together).
    pub get_times: GetTimes,
}

/// Time spent building distillation samples, by part.
#[derive(Clone, Debug, Default)]
pub struct GetTimes {
    /// The view's plan and mask, and the pose.
    pub view: std::time::Duration,
    /// The frame's hands and the student's texel points (once per frame).
    pub frame: std::time::Duration,
    /// Texel visibility: traced toward the basis lights once per frame, reordered per sample.
    pub visibility: std::time::Duration,
    /// The network input (features per sample).
    pub input: std::time::Duration,
    /// The target (basis reads once per view, then a weighted sum per sample).
    pub target: std::time::Duration,
}

impl EnvSource {
    /// The source of a run with `cfg` (draws seeded by `seed`).
    pub fn new(cfg: &EnvConfig, method: Method, seed: u64, plan_rays: u32) -> Result<EnvSource> {
        let mut envs = EnvSet::open(&cfg.envmaps)?;
        let cell = 360.0 / cfg.cols as f32;
        let mut draws: Vec<EnvDraw> = envs
            .draws(EnvSplit::Train, cfg.draws, seed)?
            .into_iter()
            .map(|d| EnvDraw { rotation_deg: ((d.rotation_deg / cell).round() * cell) % 360.0, ..d })
            .collect();
        for i in 0..cfg.procedural {
            let name = format!("procedural_{i:03}");
            envs.maps.push(envset::procedural_map(
                seed ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                cfg.rows,
                cfg.cols,
            )?);
            envs.names.push(name.clone());
            draws.push(EnvDraw { map: envs.maps.len() - 1, name, rotation_deg: 0.0 });
        }
        let lights =
            draws.iter().map(|d| Ok(map_lights(&envs.map(d)?, cfg.rows, cfg.cols)?)).collect::<Result<Vec<_>>>()?;
        let basis = basis_lights(&envs, cfg)?;
        let draw_basis = draws
            .iter()
            .zip(&lights)
            .map(|(d, l)| basis_match(&basis, l).map_err(|e| TrainError::invalid(format!("env draw {}", d.name), e)))
            .collect::<Result<Vec<_>>>()?;
        let weights = lights.iter().zip(&draw_basis).map(|(l, m)| matched_weights(basis.len(), l, m)).collect();
        Ok(EnvSource {
            cfg: cfg.clone(),
            method,
            envs,
            draws,
            dir: distill_dir(cfg, plan_rays),
            plan_rays,
            lights,
            basis,
            weights,
            draw_basis,
            bases: HashMap::new(),
            frames: HashMap::new(),
            student: HashMap::new(),
            vis: HashMap::new(),
            inputs: HashMap::new(),
            prepared: false,
            prepare_times: InferTimes::default(),
            get_times: GetTimes::default(),
        })
    }

    /// Training keys: train frames × `cameras_per_frame` cameras × draws (see the module doc).
    pub fn keys(&self, capture: &Capture) -> Vec<SampleKey> {
        let cams = capture.camera_count();
        let per = self.cfg.cameras_per_frame.min(cams);
        let mut keys = Vec::new();
        let mut next = 0usize;
        for (si, seq) in capture.frames.sequences.iter().enumerate() {
            for &frame in capture.splits.train_frames.get(&seq.name).map(|v| v.as_slice()).unwrap_or(&[]) {
                for j in 0..per {
                    for d in 0..self.draws.len() {
                        keys.push(SampleKey { seq: si, frame, cam: (next + j) % cams, light: d });
                    }
                }
                next += per;
            }
        }
        keys
    }

    /// Number of (frame, camera) bases behind `keys` (what [`EnvSource::prepare`] renders).
    pub fn basis_count(keys: &[SampleKey]) -> usize {
        keys.iter().map(|k| (k.seq, k.frame, k.cam)).collect::<std::collections::HashSet<_>>().len()
    }

    /// The basis file of a (sequence, frame, camera).
    pub fn basis_path(&self, capture: &Capture, seq: usize, frame: usize, cam: usize) -> PathBuf {
        let s = &capture.frames.sequences[seq];
        self.dir.join(&s.name).join(format!("{}_{}.f16", s.frames[frame].name, capture.calibration.cameras[cam].name))
    }

    fn manifest_path(&self) -> PathBuf {
        self.dir.join("distill.json")
    }

    /// Waits for, then holds, an exclusive lock on `.<basis folder>.lock` beside the bases'
    /// folder (which [`EnvSource::prepare`] may delete and rebuild) until the file is dropped.
    fn claim(&self) -> Result<std::fs::File> {
        let parent = self.dir.parent().unwrap_or(Path::new("."));
        std::fs::create_dir_all(parent).map_err(|source| TrainError::Io { path: parent.to_path_buf(), source })?;
        let name = self.dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let path = parent.join(format!(".{name}.lock"));
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|source| TrainError::Io { path: path.clone(), source })?;
        file.lock().map_err(|source| TrainError::Io { path, source })?;
        Ok(file)
    }

    /// Renders the bases of `keys` that are not on disk yet (see the module doc), calling
    /// `progress(n)` per finished (frame, camera).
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
        let c = &source.capture.calibration.cameras[0];
        let manifest = Manifest {
            teacher: self.cfg.teacher.clone(),
            teacher_step: teacher.step,
            rows: self.cfg.rows,
            cols: self.cfg.cols,
            shadow_resolution: self.cfg.shadow_resolution,
            plan_rays: self.plan_rays,
            shape: [(self.cfg.rows * self.cfg.cols) as usize, 3, c.height as usize, c.width as usize],
        };
        // Runs of one teacher share its bases (a student and a DRAM trained at once): one at a
        // time checks, clears and renders them, and the next finds them done.
        let _claim = self.claim()?;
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
        // The missing bases by (seq, frame): shadows and light features are shared by its cameras.
        let mut groups: BTreeMap<(usize, usize), std::collections::BTreeSet<usize>> = BTreeMap::new();
        let mut seen = std::collections::HashSet::new();
        for k in keys {
            if !seen.insert((k.seq, k.frame, k.cam)) {
                continue;
            }
            if self.basis_path(&source.capture, k.seq, k.frame, k.cam).exists() {
                progress(1);
            } else {
                groups.entry((k.seq, k.frame)).or_default().insert(k.cam);
            }
        }
        let basis: Vec<Light> = self.basis.iter().copied().map(Light::Directional).collect();
        let mut times = InferTimes::default();
        for ((seq, frame), cams) in groups {
            let hands = source.hands_frame(seq, frame, &teacher.cfg)?;
            let mut views = Vec::new();
            let mut hits = Vec::new();
            for &cam in &cams {
                let (plan, v, _) = source.view_parts(seq, frame, cam)?;
                views.push((v, plan));
                if teacher.model.is_traced() {
                    let t0 = Instant::now();
                    hits.push(hands.pixel_hits(source.capture.camera(seq, frame, cam))?);
                    times.visibility += t0.elapsed();
                }
            }
            let images = olat_images(
                &teacher.model,
                &teacher.rt,
                &hands,
                &views,
                &basis,
                self.cfg.shadow_resolution,
                self.cfg.light_chunk,
                &mut times,
                teacher.model.is_traced().then_some(hits.as_slice()),
            )?;
            for (img, &cam) in images.iter().zip(&cams) {
                let v: Vec<f32> = Vec::try_from(img.to_kind(Kind::Float).to_device(tch::Device::Cpu).flatten(0, -1))
                    .map_err(|e: tch::TchError| TrainError::invalid("teacher basis", e.to_string()))?;
                if v.len() != manifest.shape.iter().product::<usize>() || v.iter().any(|x| !x.is_finite()) {
                    return Err(TrainError::invalid("teacher basis", "wrong size or not finite"));
                }
                let bytes: Vec<u8> = v.iter().flat_map(|&x| half::f16::from_f32(x).to_le_bytes()).collect();
                io::write_atomic(&self.basis_path(&source.capture, seq, frame, cam), &bytes)?;
                progress(1);
            }
        }
        self.prepare_times = times;
        self.prepared = true;
        Ok(())
    }

    /// Basis `[L, 3, H·W]` of a (sequence, frame, camera), read once.
    fn basis(
        &mut self,
        capture: &Capture,
        seq: usize,
        frame: usize,
        cam: usize,
        device: tch::Device,
    ) -> Result<Tensor> {
        if let Some(t) = self.bases.get(&(seq, frame, cam)) {
            return Ok(t.shallow_clone());
        }
        let path = self.basis_path(capture, seq, frame, cam);
        let bytes = std::fs::read(&path).map_err(|source| TrainError::Io { path: path.clone(), source })?;
        let c = &capture.calibration.cameras[cam];
        let l = (self.cfg.rows * self.cfg.cols) as usize;
        let (h, w) = (c.height as usize, c.width as usize);
        if bytes.len() != 2 * l * 3 * h * w {
            return Err(TrainError::config(
                path,
                format!(
                    "{} bytes, expected {} ({l} lights × 3 × {h} × {w} halves): stale set? delete it",
                    bytes.len(),
                    2 * l * 3 * h * w
                ),
            ));
        }
        let v: Vec<f32> = bytes.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect();
        if v.iter().any(|x| !x.is_finite()) {
            return Err(TrainError::config(path, "contains NaN or infinite values"));
        }
        let t = Tensor::from_slice(&v).view([l as i64, 3, (h * w) as i64]).to_device(device);
        self.bases.insert((seq, frame, cam), t.shallow_clone());
        Ok(t)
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
        let f = Rc::new(source.hands_frame(seq, frame, cfg)?);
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
        let t0 = Instant::now();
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
            let t1 = Instant::now();
            self.get_times.frame += t1 - t0;
            // Every draw's lights sit on the basis directions, so the frame's rays are traced
            // once, toward the basis, and each draw reorders the bits.
            let basis_vis = match self.vis.get(&(key.seq, key.frame)) {
                Some(v) => v.clone(),
                None => {
                    let v = Rc::new(inputs.visibility(&self.basis));
                    self.vis.insert((key.seq, key.frame), v.clone());
                    v
                }
            };
            let vis = basis_vis.remapped(&self.draw_basis[draw])?;
            let t2 = Instant::now();
            self.get_times.visibility += t2 - t1;
            let origin = source.capture.camera(key.seq, key.frame, key.cam).origin();
            let x = inputs.features(origin, &lights, &vis, device)?;
            self.get_times.input += t2.elapsed();
            x
        } else {
            let f = self.frame(source, key.seq, key.frame, cfg)?;
            let t1 = Instant::now();
            self.get_times.frame += t1 - t0;
            let map = self.envs.map(&self.draws[draw])?;
            let x = dram_input(&map, &f, self.cfg.rows, self.cfg.cols, device)?;
            self.get_times.input += t1.elapsed();
            x
        };
        self.inputs.insert(key, t.shallow_clone());
        Ok(t)
    }

    /// The target of `key`: the draw's weighted sum of the frame's basis `[1, 3, H, W]`.
    fn target(&mut self, capture: &Capture, key: SampleKey, device: tch::Device) -> Result<Tensor> {
        let basis = self.basis(capture, key.seq, key.frame, key.cam, device)?;
        let w = self.weights.get(key.light).ok_or_else(|| TrainError::invalid("env draw", "out of range"))?;
        let c = &capture.calibration.cameras[key.cam];
        // Per channel, the weights `[1, L]` times the basis `[L, H·W]` (a strided view of
        // `[L, 3, H·W]`): one matrix-vector product each, no `[L, 3, H·W]` temporary.
        let w = w.to_device(device);
        let t = tch::no_grad(|| {
            let rows: Vec<Tensor> =
                (0..3).map(|ch| w.select(1, ch).view([1, -1]).matmul(&basis.select(1, ch))).collect();
            Tensor::cat(&rows, 0)
        });
        Ok(t.view([1, 3, c.height as i64, c.width as i64]))
    }

    /// The sample of `key` (the targets must have been prepared).
    pub fn get(&mut self, source: &mut SampleSource, key: SampleKey, cfg: &crate::TrainConfig) -> Result<Sample> {
        let device = source.device();
        let t0 = Instant::now();
        let (plan, _, mask) = source.view_parts(key.seq, key.frame, key.cam)?;
        let theta = source.theta(key.seq, key.frame)?;
        self.get_times.view += t0.elapsed();
        let features = self.input(source, key, cfg)?;
        let t1 = Instant::now();
        let target = self.target(&source.capture, key, device)?;
        self.get_times.target += t1.elapsed();
        if target.size()[2..] != mask.size()[2..] {
            return Err(TrainError::config(
                self.basis_path(&source.capture, key.seq, key.frame, key.cam),
                "image size differs from the capture's (stale distillation set? delete TEACHER/distill)",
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
            visibility: None,
        })
    }
}

/// The basis lights of `cfg`'s grid: each cell's direction at unit irradiance (the cells of the
/// first training map at rotation 0; directions do not depend on the map's content).
pub fn basis_lights(envs: &EnvSet, cfg: &EnvConfig) -> Result<Vec<DirectionalLight>> {
    let first = *envs.train.first().ok_or_else(|| TrainError::config(&envs.dir, "no training environment maps"))?;
    let map = envs.map(&EnvDraw { map: first, name: envs.names[first].clone(), rotation_deg: 0.0 })?;
    Ok(map_lights(&map, cfg.rows, cfg.cols)?
        .into_iter()
        .map(|l| DirectionalLight { direction: l.direction, irradiance: Vec3::ONE })
        .collect())
}

/// Per basis light, the weight `E / (Ē/π)` of the draw's light at its direction, `[L, 3, 1]`;
/// fails when a light lies off every basis direction (a rotation off the cell grid, or a map
/// whose width the grid's columns do not divide).
pub fn basis_weights(basis: &[DirectionalLight], lights: &[DirectionalLight]) -> std::result::Result<Tensor, String> {
    Ok(matched_weights(basis.len(), lights, &basis_match(basis, lights)?))
}

/// [`basis_weights`] of `lights` over `count` basis lights, light `i` at basis light `matched[i]`
/// ([`basis_match`]).
fn matched_weights(count: usize, lights: &[DirectionalLight], matched: &[usize]) -> Tensor {
    let unit = mean_irradiance(lights) / REFERENCE_IRRADIANCE;
    let inv = Vec3::select(unit.cmpgt(Vec3::ZERO), unit.recip(), Vec3::ZERO);
    let mut w = vec![0.0f32; 3 * count];
    for (l, &j) in lights.iter().zip(matched) {
        let e = l.irradiance * inv;
        for c in 0..3 {
            w[3 * j + c] += e[c];
        }
    }
    Tensor::from_slice(&w).view([count as i64, 3, 1])
}

/// Per light, the basis light nearest its direction; fails when one lies off every basis
/// direction (by more than about 0.8°).
pub fn basis_match(basis: &[DirectionalLight], lights: &[DirectionalLight]) -> std::result::Result<Vec<usize>, String> {
    lights
        .iter()
        .map(|l| {
            let (j, dot) = basis
                .iter()
                .enumerate()
                .map(|(j, b)| (j, b.direction.dot(l.direction)))
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .ok_or("no basis lights")?;
            if dot < 0.9999 {
                return Err(format!(
                    "a light at {} is {:.2}° off the nearest basis cell",
                    l.direction,
                    dot.clamp(-1.0, 1.0).acos().to_degrees()
                ));
            }
            Ok(j)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One-ray plans keep the basis folder and manifest of the sets written before the plans'
    /// rays were recorded; a run with supersampled silhouettes gets a folder of its own.
    #[test]
    fn bases_of_other_plans_live_apart() {
        let cfg = EnvConfig { teacher: PathBuf::from("T"), ..EnvConfig::default() };
        let (one, two) = (distill_dir(&cfg, 1), distill_dir(&cfg, 2));
        assert_eq!(
            one,
            Path::new("T/distill").join(format!("basis_{}x{}_s{}", cfg.rows, cfg.cols, cfg.shadow_resolution))
        );
        assert_eq!(
            two.file_name().unwrap().to_string_lossy(),
            format!("{}_rays2", one.file_name().unwrap().to_string_lossy())
        );
        let old = r#"{"teacher": "T", "teacher_step": 5, "rows": 8, "cols": 16, "shadow_resolution": 64,
                      "shape": [128, 3, 128, 128]}"#;
        let m: Manifest = serde_json::from_str(old).unwrap();
        assert_eq!(m.plan_rays, 1);
        let back: Manifest =
            serde_json::from_str(&serde_json::to_string(&Manifest { plan_rays: 2, ..m.clone() }).unwrap()).unwrap();
        assert_eq!(back.plan_rays, 2);
        assert_ne!(back, m);
    }
}
