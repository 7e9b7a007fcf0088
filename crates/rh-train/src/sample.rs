//! Training samples: one (sequence, frame, camera, light) of a light-stage capture turned into
//! what a training step needs, with a memory-bounded cache of what does not change between steps.
//!
//! Pipeline (`docs/ARCHITECTURE.md`, "Training and distillation"): the frame's posed mesh → [`PrimitiveGrid`] → [`Marcher`]; per (frame,
//! camera) the [`RenderPlan`] and the view-direction features; per (frame, light) the
//! [`DeepShadow`], the light-direction and `1 − T` features and the per-voxel inverse-square
//! falloff; per (frame, camera, light) the target image. Features are assembled per sample as
//! `[light 3S | view 3S | 1 − T S]`, exactly what `rh_volume::features::teacher_features` gives.
//!
//! Scales:
//! - **target**: the capture's linear radiance × 255 (the 0–255 linear scale of the networks'
//!   λs = 25, λb = 100), `[1, 3, H, W]`; **mask**: the capture's coverage > 0.5, `[1, 1, H, W]`;
//! - **light factor** `[1, 3S, H, W]` (slice-major `3z + c`, like the colour slab): the networks
//!   predict voxel colour for a light delivering the **reference irradiance** π W/m² at the voxel
//!   (the one under which a white Lambert surface facing the light has radiance 1, i.e. 255: so
//!   the prediction reads as 255 × reflectance, and the teachers' ReLU(25·T + 100) starts at the
//!   scale of the targets). The factor is the irradiance the light actually delivers there, in
//!   that unit: `I_c / (π r²)` for a point light of intensity `I` (W/sr) at distance `r` (the
//!   capture's stage lights, π W/sr at about 1 m, give ≈ 1), `E_c / π` for a directional light of
//!   irradiance `E`. It is known geometry, so near-field lights work the same as stage lights.
//!
//! Cache (bounded by `budget_bytes`, counted as tensor bytes; when full, new entries are computed
//! on every use instead of stored, nothing is evicted): primitive grids and θ per (seq, frame)
//! (always kept); render plan + view directions + mask per (seq, frame, cam); light directions,
//! `1 − T`, `T` and falloff per (seq, frame, light); target per (seq, frame, cam, light).
//! Deep shadows are computed in a one-thread rayon pool: `DeepShadow::compute` sums per-chunk
//! partial maps with a rayon `reduce`, whose grouping (and so the last bits of T) depends on work
//! stealing; one thread makes it bit-reproducible, which exact resume relies on.

use std::collections::HashMap;
use std::rc::Rc;
use std::time::{Duration, Instant};

use glam::Quat;
use rh_core::{GrayImage, RgbImage, TriMesh};
use rh_hand::{HandModel, Side};
use rh_light::Light;
use rh_nets::plan::TensorPlan;
use rh_stage::Capture;
use rh_volume::features::POSE_DIM;
use rh_volume::march::Marcher;
use rh_volume::shadow::ShadowPoints;
use rh_volume::{DeepShadow, HandTemplate, PrimitiveGrid, RenderPlan};
use tch::{Device, Tensor};

use rh_core::bvh::TriangleBvh;
use rh_infer::light::{LightEntry, light_entry, to_tensor, view_dirs};
use rh_infer::model::{lit, render_slab, render_traced};
use rh_infer::{HandsFrame, TrainConfig};
use rh_volume::pixel_shadow::{DEFAULT_SUBSAMPLES, PixelHits};

use crate::error::{Result, TrainError};

/// Indices of one training or test sample into the capture.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SampleKey {
    pub seq: usize,
    pub frame: usize,
    pub cam: usize,
    pub light: usize,
}

/// Which split of the capture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// Training frames × all cameras × training lights.
    Train,
    /// Held-out frames × all cameras × held-out lights.
    Test,
}

/// Everything one step needs, on the compute device (fp32).
pub struct Sample {
    pub key: SampleKey,
    /// Teacher features `[1, 7S, H, W]` (`[light 3S | view 3S | 1 − T S]`).
    pub features: Tensor,
    /// Physical transmittance T `[1, S, H, W]` (the warm-up's replacement for σ(shadow)).
    pub transmittance: Tensor,
    /// Irradiance at each voxel over [`REFERENCE_IRRADIANCE`], `[1, 3S, H, W]`.
    pub light_factor: Tensor,
    /// θ of each hand, `[hands, 25]`.
    pub theta: Tensor,
    pub plan: Rc<TensorPlan>,
    /// Linear radiance × 255, `[1, 3, H, W]`.
    pub target: Tensor,
    /// Coverage > 0.5, `[1, 1, H, W]`.
    pub mask: Tensor,
    /// A traced teacher's pixel visibility of the light, `[1, 1, H, W]` (`None` for the other
    /// models).
    pub visibility: Option<Tensor>,
}

/// Time spent building samples, by stage.
#[derive(Clone, Copy, Debug, Default)]
pub struct SourceTimes {
    pub grid: Duration,
    pub plan: Duration,
    pub shadow: Duration,
    pub features: Duration,
    pub images: Duration,
    /// Samples served, and how many found everything cached.
    pub served: u64,
    pub hits: u64,
}

struct FrameEntry {
    grid: PrimitiveGrid,
    theta: Tensor,
    /// The deep shadows' lookup geometry of the grid, built with the frame's first shadow.
    shadow_points: std::cell::OnceCell<ShadowPoints>,
    /// For a traced visibility: the posed meshes' BVH.
    mesh_bvh: Option<TriangleBvh>,
}

struct ViewEntry {
    plan: Rc<TensorPlan>,
    view_dirs: Tensor,
    mask: Tensor,
    /// For a traced visibility: the camera's pixel hits on the meshes.
    hits: Option<Rc<PixelHits>>,
}

/// Samples of one capture, at one scale, with the cache.
pub struct SampleSource {
    pub capture: Capture,
    shadow_resolution: usize,
    min_weight: f32,
    /// Render-plan rays per pixel side ([`TrainConfig::plan_rays`]).
    plan_rays: u32,
    /// Whether samples carry the traced pixel visibility of their light (a traced teacher).
    traced: bool,
    device: Device,
    models: HashMap<Side, HandModel>,
    /// Each model's primitives at its bind pose ([`crate::infer::hand_template`]).
    templates: HashMap<Side, HandTemplate>,
    frames: HashMap<(usize, usize), Rc<FrameEntry>>,
    views: HashMap<(usize, usize, usize), Rc<ViewEntry>>,
    lights: HashMap<(usize, usize, usize), Rc<LightEntry>>,
    targets: HashMap<SampleKey, Tensor>,
    visibilities: HashMap<SampleKey, Tensor>,
    budget: usize,
    used: usize,
    shadow_pool: rayon::ThreadPool,
    pub times: SourceTimes,
}

fn bytes(t: &Tensor) -> usize {
    t.numel() * t.kind().elt_size_in_bytes()
}

/// `[1, 3, H, W]` from an image, each value multiplied by `scale`.
pub fn image_tensor(img: &RgbImage, scale: f32, device: Device) -> Tensor {
    let v: Vec<f32> = img.data.iter().flat_map(|p| [p.x * scale, p.y * scale, p.z * scale]).collect();
    Tensor::from_slice(&v)
        .view([1, img.height as i64, img.width as i64, 3])
        .permute([0, 3, 1, 2])
        .contiguous()
        .to_device(device)
}

/// `[1, 1, H, W]` in {0, 1}: coverage > 0.5.
pub fn mask_tensor(mask: &GrayImage, device: Device) -> Tensor {
    let v: Vec<f32> = mask.data.iter().map(|&m| if m > 0.5 { 1.0 } else { 0.0 }).collect();
    to_tensor(&v, &[1, 1, mask.height as i64, mask.width as i64], device)
}

impl SampleSource {
    /// A source over `capture` at the scale and render plan of a run's configuration (`w`, `s`,
    /// `min_weight`, `plan_rays`), deep shadows at `shadow_resolution` rays per side.
    pub fn for_config(
        capture: Capture,
        cfg: &TrainConfig,
        shadow_resolution: usize,
        budget_bytes: usize,
        device: Device,
    ) -> Result<SampleSource> {
        let mut source =
            SampleSource::new(capture, cfg.w, cfg.s, shadow_resolution, cfg.min_weight, budget_bytes, device)?;
        source.plan_rays = cfg.plan_rays.max(1);
        source.traced = !cfg.method.is_env() && cfg.visibility == rh_infer::Visibility::Traced;
        Ok(source)
    }

    /// A source over `capture` at `w` primitives per side and `s` voxels per side, one plan ray
    /// per pixel.
    pub fn new(
        capture: Capture,
        w: usize,
        s: usize,
        shadow_resolution: usize,
        min_weight: f32,
        budget_bytes: usize,
        device: Device,
    ) -> Result<SampleSource> {
        let mut models = HashMap::new();
        for seq in &capture.frames.sequences {
            for f in &seq.frames {
                for h in &f.hands {
                    if let std::collections::hash_map::Entry::Vacant(e) = models.entry(h.side) {
                        e.insert(capture.info.hand_model(h.side)?);
                    }
                }
            }
        }
        let templates = models
            .iter()
            .map(|(&side, m)| Ok((side, rh_infer::frame::hand_template(m, w, s)?)))
            .collect::<Result<HashMap<_, _>>>()?;
        let shadow_pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .map_err(|e| TrainError::invalid("deep-shadow thread pool", e.to_string()))?;
        Ok(SampleSource {
            capture,
            shadow_resolution,
            min_weight,
            plan_rays: 1,
            traced: false,
            device,
            models,
            templates,
            frames: HashMap::new(),
            views: HashMap::new(),
            lights: HashMap::new(),
            targets: HashMap::new(),
            visibilities: HashMap::new(),
            budget: budget_bytes,
            used: 0,
            shadow_pool,
            times: SourceTimes::default(),
        })
    }

    /// The samples of a split: (frames of the split) × cameras × (lights of the split), for every
    /// sequence (one-hand and two-hand alike), in sequence order.
    pub fn keys(capture: &Capture, split: Split) -> Vec<SampleKey> {
        let (frames, lights) = match split {
            Split::Train => (&capture.splits.train_frames, &capture.splits.train_lights),
            Split::Test => (&capture.splits.test_frames, &capture.splits.test_lights),
        };
        let mut keys = Vec::new();
        for (si, seq) in capture.frames.sequences.iter().enumerate() {
            for &frame in frames.get(&seq.name).map(|v| v.as_slice()).unwrap_or(&[]) {
                for cam in 0..capture.camera_count() {
                    for &light in lights {
                        keys.push(SampleKey { seq: si, frame, cam, light });
                    }
                }
            }
        }
        keys
    }

    /// Bytes held by the cache (grids not counted).
    pub fn cached_bytes(&self) -> usize {
        self.used
    }

    fn fits(&mut self, n: usize) -> bool {
        if self.used + n <= self.budget {
            self.used += n;
            true
        } else {
            false
        }
    }

    /// The primitive templates of hands of `sides`, in order.
    pub fn templates(&self, sides: &[Side]) -> Result<Vec<&HandTemplate>> {
        sides
            .iter()
            .map(|s| self.templates.get(s).ok_or_else(|| TrainError::invalid("hand", format!("no {s:?} hand model"))))
            .collect()
    }

    /// Posed meshes of a frame (one per hand).
    pub fn meshes(&self, seq: usize, frame: usize) -> Result<Vec<TriMesh>> {
        let (s, f) = self.frame_entry(seq, frame)?;
        f.hands
            .iter()
            .enumerate()
            .map(|(hi, h)| {
                let pose = h.pose().map_err(|e| {
                    TrainError::config(self.capture.layout.frames(), format!("{s}.frames[{frame}].hands[{hi}]: {e}"))
                })?;
                let model =
                    self.models.get(&h.side).ok_or_else(|| TrainError::invalid("hand", "no model for this side"))?;
                Ok(model.pose(&pose, &h.root()))
            })
            .collect()
    }

    fn frame_entry(&self, seq: usize, frame: usize) -> Result<(&str, &rh_stage::dataset::FrameEntry)> {
        let s = self
            .capture
            .frames
            .sequences
            .get(seq)
            .ok_or_else(|| TrainError::invalid("sequence", format!("{seq} out of range")))?;
        let f = s
            .frames
            .get(frame)
            .ok_or_else(|| TrainError::invalid("frame", format!("{}: frame {frame} out of range", s.name)))?;
        Ok((&s.name, f))
    }

    fn frame(&mut self, seq: usize, frame: usize) -> Result<Rc<FrameEntry>> {
        if let Some(f) = self.frames.get(&(seq, frame)) {
            return Ok(f.clone());
        }
        let t0 = Instant::now();
        let (name, entry) = self.frame_entry(seq, frame)?;
        if entry.hands.is_empty() {
            return Err(TrainError::config(self.capture.layout.frames(), format!("{name}.frames[{frame}]: no hands")));
        }
        let mut theta = Vec::with_capacity(entry.hands.len() * POSE_DIM);
        for (hi, h) in entry.hands.iter().enumerate() {
            if h.theta.len() != POSE_DIM {
                return Err(TrainError::config(
                    self.capture.layout.frames(),
                    format!("{name}.frames[{frame}].hands[{hi}].theta: {} values, expected {POSE_DIM}", h.theta.len()),
                ));
            }
            theta.extend_from_slice(&h.theta);
        }
        let hands = entry.hands.len() as i64;
        let meshes = self.meshes(seq, frame)?;
        let refs: Vec<&TriMesh> = meshes.iter().collect();
        let sides: Vec<Side> = entry.hands.iter().map(|h| h.side).collect();
        let templates = self.templates(&sides)?;
        let grid = HandTemplate::place(&templates, &refs)?;
        let mesh_bvh = if self.traced { Some(HandTemplate::mesh_bvh(&templates, &refs)?) } else { None };
        let f = Rc::new(FrameEntry {
            grid,
            theta: to_tensor(&theta, &[hands, POSE_DIM as i64], self.device),
            shadow_points: std::cell::OnceCell::new(),
            mesh_bvh,
        });
        self.frames.insert((seq, frame), f.clone());
        self.times.grid += t0.elapsed();
        Ok(f)
    }

    fn view(&mut self, seq: usize, frame: usize, cam: usize) -> Result<(Rc<ViewEntry>, bool)> {
        if let Some(v) = self.views.get(&(seq, frame, cam)) {
            return Ok((v.clone(), true));
        }
        let f = self.frame(seq, frame)?;
        if cam >= self.capture.camera_count() {
            return Err(TrainError::invalid("camera", format!("{cam} out of range")));
        }
        let camera = *self.capture.camera(seq, frame, cam);
        let marcher = Marcher::new(&f.grid);
        let t0 = Instant::now();
        let plan = RenderPlan::build_silhouette(&marcher, &camera, self.min_weight, self.plan_rays);
        let tplan = rh_infer::renderer::tensor_plan(&plan, self.device);
        self.times.plan += t0.elapsed();
        let t0 = Instant::now();
        // Capture::open guarantees at least one light.
        let view_dirs = view_dirs(&f.grid, camera.origin(), &Light::Point(self.capture.rig.lights[0]), self.device)?;
        self.times.features += t0.elapsed();
        let t0 = Instant::now();
        let mask = mask_tensor(&self.capture.read_mask(seq, frame, cam)?, self.device);
        self.times.images += t0.elapsed();
        let t0 = Instant::now();
        let hits = match &f.mesh_bvh {
            Some(bvh) => Some(Rc::new(PixelHits::trace(bvh, &camera, DEFAULT_SUBSAMPLES)?)),
            None => None,
        };
        self.times.shadow += t0.elapsed();
        let entry = Rc::new(ViewEntry { plan: Rc::new(tplan), view_dirs, mask, hits });
        let p = &entry.plan;
        let n = bytes(&p.pixel)
            + bytes(&p.voxel)
            + bytes(&p.weight)
            + bytes(&p.alpha)
            + bytes(&entry.view_dirs)
            + bytes(&entry.mask)
            + entry.hits.as_ref().map_or(0, |h| h.bytes());
        if self.fits(n) {
            self.views.insert((seq, frame, cam), entry.clone());
        }
        Ok((entry, false))
    }

    fn light(&mut self, seq: usize, frame: usize, light: usize) -> Result<(Rc<LightEntry>, bool)> {
        if let Some(l) = self.lights.get(&(seq, frame, light)) {
            return Ok((l.clone(), true));
        }
        let f = self.frame(seq, frame)?;
        let pl = *self
            .capture
            .rig
            .lights
            .get(light)
            .ok_or_else(|| TrainError::invalid("light", format!("{light} out of range")))?;
        let light_v = Light::Point(pl);
        let t0 = Instant::now();
        let res = self.shadow_resolution;
        let grid = &f.grid;
        let pool = &self.shadow_pool;
        let points = f.shadow_points.get_or_init(|| pool.install(|| ShadowPoints::new(grid)));
        let shadow = pool.install(|| DeepShadow::compute_with(&Marcher::new(grid), points, &light_v, res))?;
        self.times.shadow += t0.elapsed();
        let t0 = Instant::now();
        let entry = Rc::new(light_entry(&f.grid, &light_v, &shadow, self.device)?);
        self.times.features += t0.elapsed();
        let n =
            bytes(&entry.light_dirs) + bytes(&entry.occlusion) + bytes(&entry.transmittance) + bytes(&entry.falloff);
        if self.fits(n) {
            self.lights.insert((seq, frame, light), entry.clone());
        }
        Ok((entry, false))
    }

    fn target(&mut self, key: SampleKey) -> Result<(Tensor, bool)> {
        if let Some(t) = self.targets.get(&key) {
            return Ok((t.shallow_clone(), true));
        }
        let t0 = Instant::now();
        let img = self.capture.read_olat(key.seq, key.frame, key.cam, key.light)?;
        if img.first_non_finite().is_some() {
            let s = &self.capture.frames.sequences[key.seq];
            let path = self.capture.layout.olat(
                &s.name,
                &s.frames[key.frame].name,
                &self.capture.calibration.cameras[key.cam].name,
                &self.capture.lights.lights[key.light].name,
            );
            return Err(TrainError::config(path, "contains NaN or infinite values"));
        }
        let t = image_tensor(&img, 255.0, self.device);
        self.times.images += t0.elapsed();
        if self.fits(bytes(&t)) {
            self.targets.insert(key, t.shallow_clone());
        }
        Ok((t, false))
    }

    /// The traced pixel visibility `[1, 1, H, W]` of a sample's light from its camera.
    fn visibility(&mut self, key: SampleKey, hits: &PixelHits) -> Result<(Tensor, bool)> {
        if let Some(t) = self.visibilities.get(&key) {
            return Ok((t.shallow_clone(), true));
        }
        let f = self.frame(key.seq, key.frame)?;
        let Some(bvh) = &f.mesh_bvh else {
            return Err(TrainError::invalid("visibility", "the frame was built without its meshes' tree"));
        };
        let pl = *self
            .capture
            .rig
            .lights
            .get(key.light)
            .ok_or_else(|| TrainError::invalid("light", format!("{} out of range", key.light)))?;
        let t0 = Instant::now();
        let v = hits.visibility(bvh, &Light::Point(pl));
        let t = to_tensor(&v, &[1, 1, hits.height as i64, hits.width as i64], self.device);
        self.times.shadow += t0.elapsed();
        if self.fits(bytes(&t)) {
            self.visibilities.insert(key, t.shallow_clone());
        }
        Ok((t, false))
    }

    /// The sample of `key` (computed, or assembled from the cache).
    pub fn get(&mut self, key: SampleKey) -> Result<Sample> {
        let f = self.frame(key.seq, key.frame)?;
        let (view, hit_v) = self.view(key.seq, key.frame, key.cam)?;
        let (light, hit_l) = self.light(key.seq, key.frame, key.light)?;
        let (target, hit_t) = self.target(key)?;
        let (mask, plan) = (view.mask.shallow_clone(), view.plan.clone());
        if mask.size()[2..] != target.size()[2..] || plan.height != target.size()[2] || plan.width != target.size()[3] {
            return Err(TrainError::invalid(
                "capture",
                format!(
                    "camera {} image size differs from its calibration (plan {}×{})",
                    key.cam, plan.width, plan.height
                ),
            ));
        }
        let (visibility, hit_s) = match &view.hits {
            Some(h) => {
                let (v, hit) = self.visibility(key, h)?;
                (Some(v), hit)
            }
            None => (None, true),
        };
        self.times.served += 1;
        if hit_v && hit_l && hit_t && hit_s {
            self.times.hits += 1;
        }
        let features = Tensor::cat(&[&light.light_dirs, &view.view_dirs, &light.occlusion], 1);
        let light_factor = light.light_factor();
        Ok(Sample {
            key,
            features,
            transmittance: light.transmittance.shallow_clone(),
            light_factor,
            theta: f.theta.shallow_clone(),
            plan,
            target,
            mask,
            visibility,
        })
    }

    /// Builds (and caches, within the budget) every sample of `keys`, calling `progress` per key.
    pub fn prefetch(&mut self, keys: &[SampleKey], progress: &dyn Fn(u64)) -> Result<()> {
        for &k in keys {
            self.get(k)?;
            progress(1);
        }
        Ok(())
    }

    /// The render plan, view directions and mask of (frame, camera), cached like a sample's.
    pub(crate) fn view_parts(
        &mut self,
        seq: usize,
        frame: usize,
        cam: usize,
    ) -> Result<(Rc<TensorPlan>, Tensor, Tensor)> {
        let (v, _) = self.view(seq, frame, cam)?;
        Ok((v.plan.clone(), v.view_dirs.shallow_clone(), v.mask.shallow_clone()))
    }

    /// θ `[hands, 25]` of a frame.
    pub fn theta(&mut self, seq: usize, frame: usize) -> Result<Tensor> {
        Ok(self.frame(seq, frame)?.theta.shallow_clone())
    }

    /// The compute device of the tensors.
    /// The hands of a capture frame as the networks see them (meshes, θ, roots, primitives
    /// placed from this source's templates) at the sizes of `cfg`.
    pub fn hands_frame(&mut self, seq: usize, frame: usize, cfg: &TrainConfig) -> Result<HandsFrame> {
        let meshes = self.meshes(seq, frame)?;
        let entry = &self.capture.frames.sequences[seq].frames[frame];
        let thetas: Vec<Vec<f32>> = entry.hands.iter().map(|h| h.theta.clone()).collect();
        let roots: Vec<_> =
            entry.hands.iter().map(|h| (h.side, Quat::from_array(h.root_rotation_xyzw).normalize())).collect();
        let sides: Vec<_> = roots.iter().map(|r| r.0).collect();
        Ok(HandsFrame::new(meshes, &thetas, roots, &self.templates(&sides)?, cfg, self.device())?)
    }

    pub fn device(&self) -> Device {
        self.device
    }

    /// The primitive grid of a frame (built on first use).
    pub fn grid(&mut self, seq: usize, frame: usize) -> Result<PrimitiveGridRef> {
        Ok(PrimitiveGridRef(self.frame(seq, frame)?))
    }
}

/// A shared handle on a cached primitive grid.
pub struct PrimitiveGridRef(Rc<FrameEntry>);

impl std::ops::Deref for PrimitiveGridRef {
    type Target = PrimitiveGrid;
    fn deref(&self) -> &PrimitiveGrid {
        &self.0.grid
    }
}

/// Voxel colour `[1, 3S, H, W']` × the sample's light factor through its plan: `[1, 3, H, W]` on
/// the 0–255 scale. A traced teacher's two halves `[1, 6S, H, W']` render as `V · direct +
/// scattered` with the sample's pixel visibility `V`.
pub fn render(colour: &Tensor, sample: &Sample) -> Tensor {
    let lit = lit(colour, &sample.light_factor);
    match &sample.visibility {
        Some(v) => render_traced(&lit, &sample.plan, v),
        _ => render_slab(&lit, &sample.plan),
    }
}
