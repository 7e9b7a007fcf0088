//! Rendering with trained models: any hands, pose, camera and lights (point, directional, an
//! environment map's directional lights), for `rhands relight`, the qualitative grids, the
//! distillation targets and the environment-map evaluation.
//!
//! - **Teacher and GGX** relight one light at a time: for each light its deep shadow, light
//!   directions and `1 − T` features and its light factor (irradiance at each voxel over the
//!   reference irradiance, [`crate::sample`]), the network's colour for it, times the factor,
//!   **summed over the lights** (chunks of lights are one network batch), then one render through
//!   the plan (rendering is linear in the slab, so the sum of OLAT slabs renders as the sum of
//!   OLAT images). Point lights are near-field lights like the stage's.
//! - **Student and DRAM** relight from directional lights only (an environment map's): the
//!   student from its UV features (visibility-aware diffuse and Phong lobes, `rh_volume::
//!   uvfeatures`), DRAM from the map in each hand's root frame ([`crate::envset::local_env`]);
//!   both predict the colour for the lights normalised to unit mean irradiance, times `Ē / π`
//!   (see [`crate::envset`]).
//!
//! Outputs are on the networks' 0–255 linear scale (`[1, 3, H, W]`); `/ 255` is linear radiance
//! in the light stage's units.

use std::time::{Duration, Instant};

use glam::{Quat, Vec3};
use rh_core::{Camera, RgbImage, TriMesh, TriangleBvh};
use rh_hand::{HandModel, Pose, RootTransform, Side};
use rh_light::{DirectionalLight, EnvMap, Light};
use rh_nets::Runtime;
use rh_nets::plan::TensorPlan;
use rh_volume::march::Marcher;
use rh_volume::uvfeatures::{DEFAULT_OFFSET, STUDENT_CHANNELS, StudentUv, Visibility};
use rh_volume::{DeepShadow, GridConfig, HandTemplate, PrimitiveGrid, RenderPlan, SurfaceParts};
use tch::{Device, Kind, Tensor};

use crate::config::TrainConfig;
use crate::envset;
use crate::error::{Result, TrainError};
use crate::model::{Model, render_slab};
use crate::sample::{light_entry, view_dirs};

/// The posed hands of one frame, as the networks see them.
pub struct HandsFrame {
    pub meshes: Vec<TriMesh>,
    /// Side and root rotation per hand (DRAM's hand-local map).
    pub roots: Vec<(Side, Quat)>,
    /// θ `[hands, 25]`.
    pub theta: Tensor,
    pub grid: PrimitiveGrid,
    /// Triangle BVH over the meshes in order (the templates' bind-pose trees refitted).
    pub mesh_bvh: TriangleBvh,
}

/// A hand model's primitives at its bind pose (`w × w` of `s³` voxels), to be placed on each
/// posed mesh of that model ([`HandTemplate::place`]): built once per model, as MVP's primitives
/// carry their opacity with them. Every frame the networks see (training samples, distillation,
/// evaluation, relighting, the benchmark) is placed from these.
pub fn hand_template(model: &HandModel, w: usize, s: usize) -> Result<HandTemplate> {
    let bind = model.pose(&Pose::rest(), &RootTransform::default());
    HandTemplate::new(&bind, &surface_parts(model), w, s, &GridConfig::default())
        .map_err(|e| TrainError::invalid(format!("hand model {} ({:?})", model.name(), model.side()), e.to_string()))
}

/// Each triangle's part: the joint with the largest skinning weight summed over its corners; parts
/// are related along the rig's parent links.
pub fn surface_parts(model: &HandModel) -> SurfaceParts {
    let (mesh, weights) = (model.bind_mesh(), model.skin_weights());
    let joints = model.rig().joints();
    let label = mesh
        .triangles
        .iter()
        .map(|tri| {
            let mut sum = vec![0.0f32; joints.len()];
            for &v in tri {
                for (&j, &wt) in weights.joints[v as usize].iter().zip(&weights.weights[v as usize]) {
                    if let Some(s) = sum.get_mut(j as usize) {
                        *s += wt;
                    }
                }
            }
            (0..sum.len()).max_by(|&a, &b| sum[a].total_cmp(&sum[b])).unwrap_or(0) as u16
        })
        .collect();
    SurfaceParts { label, parent: joints.iter().map(|j| j.parent.map(|p| p as u16)).collect() }
}

impl HandsFrame {
    /// From posed meshes, each hand's θ (25 values), root and primitive template (built by
    /// [`hand_template`] at the sizes of `cfg`).
    pub fn new(
        meshes: Vec<TriMesh>,
        thetas: &[Vec<f32>],
        roots: Vec<(Side, Quat)>,
        templates: &[&HandTemplate],
        cfg: &TrainConfig,
        device: Device,
    ) -> Result<HandsFrame> {
        if meshes.is_empty() || meshes.len() != thetas.len() || meshes.len() != roots.len() {
            return Err(TrainError::invalid("hands", "need one θ and one root per posed hand mesh"));
        }
        let mut flat = Vec::new();
        for (h, t) in thetas.iter().enumerate() {
            if t.len() != rh_volume::features::POSE_DIM || t.iter().any(|v| !v.is_finite()) {
                return Err(TrainError::invalid(format!("hands[{h}].theta"), "need 25 finite joint angles"));
            }
            flat.extend_from_slice(t);
        }
        if let Some(t) = templates.iter().find(|t| t.size() != (cfg.w, cfg.s)) {
            return Err(TrainError::invalid(
                "hands",
                format!("a primitive template of {:?} (w, s), the config asks for ({}, {})", t.size(), cfg.w, cfg.s),
            ));
        }
        let refs: Vec<&TriMesh> = meshes.iter().collect();
        let grid = HandTemplate::place(templates, &refs)?;
        let mesh_bvh = HandTemplate::mesh_bvh(templates, &refs)?;
        let theta = Tensor::from_slice(&flat).view([meshes.len() as i64, 25]).to_device(device);
        Ok(HandsFrame { meshes, roots, theta, grid, mesh_bvh })
    }
}

/// Time per stage of one render (summed over calls).
#[derive(Clone, Copy, Debug, Default)]
pub struct InferTimes {
    pub joint: Duration,
    pub shadows: Duration,
    pub visibility: Duration,
    pub features: Duration,
    pub network: Duration,
    pub plan: Duration,
    pub march: Duration,
}

/// The render plan of a camera as a tensor plan, `rays × rays` rays at silhouette pixels
/// ([`RenderPlan::build_silhouette`]).
pub fn tensor_plan(grid: &PrimitiveGrid, camera: &Camera, min_weight: f32, rays: u32, device: Device) -> TensorPlan {
    let plan = RenderPlan::build_silhouette(&Marcher::new(grid), camera, min_weight, rays);
    TensorPlan::from_csr(&plan.row_ptr, &plan.voxel, &plan.weight, &plan.alpha, plan.width, plan.height, device)
}

/// Σ over `lights` of a teacher's or GGX's OLAT colour × light factor, `[1, 3S, H, W']` per
/// entry of `views` (view-direction features of each camera), on the 0–255 scale. `chunk`
/// lights are one network batch; deep shadows at `shadow_resolution` rays per side.
#[allow(clippy::too_many_arguments)]
pub fn olat_sum(
    model: &Model,
    rt: &Runtime,
    frame: &HandsFrame,
    views: &[Tensor],
    lights: &[Light],
    shadow_resolution: usize,
    chunk: usize,
    times: &mut InferTimes,
) -> Result<Vec<Tensor>> {
    let l = frame.grid.layout;
    let shape = [1, 3 * l.s as i64, l.height() as i64, l.width() as i64];
    let mut sums: Vec<Tensor> = views.iter().map(|_| Tensor::zeros(shape, (Kind::Float, rt.device))).collect();
    for_each_olat_chunk(model, rt, frame, views, lights, shadow_resolution, chunk, times, |v, lit| {
        sums[v] += lit.sum_dim_intlist([0i64].as_slice(), true, Kind::Float);
        Ok(())
    })?;
    Ok(sums)
}

/// Each light's OLAT image through each view's plan: per entry of `views`, `[L, 3, H, W]` on the
/// 0–255 scale (light `i` of `lights` at index `i`), the basis of the distillation set
/// ([`crate::distill`]).
#[allow(clippy::too_many_arguments)]
pub fn olat_images(
    model: &Model,
    rt: &Runtime,
    frame: &HandsFrame,
    views: &[(Tensor, std::rc::Rc<TensorPlan>)],
    lights: &[Light],
    shadow_resolution: usize,
    chunk: usize,
    times: &mut InferTimes,
) -> Result<Vec<Tensor>> {
    let feats: Vec<Tensor> = views.iter().map(|(v, _)| v.shallow_clone()).collect();
    let mut parts: Vec<Vec<Tensor>> = views.iter().map(|_| Vec::new()).collect();
    let mut march = Duration::ZERO;
    for_each_olat_chunk(model, rt, frame, &feats, lights, shadow_resolution, chunk, times, |v, lit| {
        let t0 = Instant::now();
        for i in 0..lit.size()[0] {
            parts[v].push(tch::no_grad(|| render_slab(&lit.narrow(0, i, 1), &views[v].1)));
        }
        march += t0.elapsed();
        Ok(())
    })?;
    times.march += march;
    Ok(parts.iter().map(|p| Tensor::cat(p, 0)).collect())
}

/// Runs the teacher or GGX over `lights` in chunks of `chunk` and calls `each(view, lit)` with
/// each chunk's colour × light factor `[B, 3S, H, W']` (0–255 scale) for every entry of `views`.
#[allow(clippy::too_many_arguments)]
fn for_each_olat_chunk(
    model: &Model,
    rt: &Runtime,
    frame: &HandsFrame,
    views: &[Tensor],
    lights: &[Light],
    shadow_resolution: usize,
    chunk: usize,
    times: &mut InferTimes,
    mut each: impl FnMut(usize, Tensor) -> Result<()>,
) -> Result<()> {
    if !model.is_olat() {
        return Err(TrainError::invalid("model", "only the teacher and GGX relight one light at a time"));
    }
    let grid = &frame.grid;
    let marcher = Marcher::new(grid);
    for part in lights.chunks(chunk.max(1)) {
        let t0 = Instant::now();
        let entries = part
            .iter()
            .map(|light| {
                let shadow = DeepShadow::compute(&marcher, light, shadow_resolution)?;
                light_entry(grid, light, &shadow, rt.device)
            })
            .collect::<Result<Vec<_>>>()?;
        times.shadows += t0.elapsed();
        let t0 = Instant::now();
        let dirs = Tensor::cat(&entries.iter().map(|e| e.light_dirs.shallow_clone()).collect::<Vec<_>>(), 0);
        let occl = Tensor::cat(&entries.iter().map(|e| e.occlusion.shallow_clone()).collect::<Vec<_>>(), 0);
        let factor = Tensor::cat(&entries.iter().map(|e| e.light_factor()).collect::<Vec<_>>(), 0);
        let b = part.len() as i64;
        times.features += t0.elapsed();
        for (vi, v) in views.iter().enumerate() {
            let t0 = Instant::now();
            let features =
                Tensor::cat(&[dirs.shallow_clone(), v.expand([b, -1, -1, -1], false), occl.shallow_clone()], 1);
            let colour = tch::no_grad(|| model.colour(rt, &features, &frame.theta, None));
            times.network += t0.elapsed();
            each(vi, colour * &factor)?;
        }
    }
    Ok(())
}

/// The student's UV inputs of a frame: texel surface points and the mesh BVH.
pub struct StudentInputs {
    pub uv: StudentUv,
}

impl StudentInputs {
    pub fn new(frame: &HandsFrame, res: usize) -> Result<StudentInputs> {
        let refs: Vec<&TriMesh> = frame.meshes.iter().collect();
        Ok(StudentInputs { uv: StudentUv::with_bvh(&refs, res, DEFAULT_OFFSET, frame.mesh_bvh.clone())? })
    }

    /// Visibility of the lights' directions from every texel.
    pub fn visibility(&self, lights: &[DirectionalLight]) -> Visibility {
        let dirs: Vec<Vec3> = lights.iter().map(|l| l.direction).collect();
        self.uv.visibility(&dirs)
    }

    /// UV features `[1, 12, U, hands·U]` for a camera at `origin`.
    pub fn features(
        &self,
        origin: Vec3,
        lights: &[DirectionalLight],
        vis: &Visibility,
        device: Device,
    ) -> Result<Tensor> {
        let f = self.uv.features(origin, lights, vis)?;
        let (r, h) = (self.uv.res as i64, self.uv.hands as i64);
        Ok(Tensor::from_slice(&f).view([1, STUDENT_CHANNELS as i64, r, h * r]).to_device(device))
    }
}

/// DRAM's input `[1, 3, rows, hands·cols]` of a frame under a map.
pub fn dram_input(map: &EnvMap, frame: &HandsFrame, rows: u32, cols: u32, device: Device) -> Result<Tensor> {
    let v = envset::local_env(map, &frame.roots, rows, cols)?;
    let h = frame.roots.len() as i64;
    Ok(Tensor::from_slice(&v).view([1, 3, rows as i64, h * cols as i64]).to_device(device))
}

/// The light factor of a normalised env-lit colour: `Ē / π` per channel, `[1, 3S, 1, 1]`
/// (slice-major: channel `3z + c` = channel c).
pub fn env_factor(lights: &[DirectionalLight], s: usize, device: Device) -> Tensor {
    let e = envset::mean_irradiance(lights) / crate::sample::REFERENCE_IRRADIANCE;
    Tensor::from_slice(&e.to_array()).repeat([s as i64]).view([1, 3 * s as i64, 1, 1]).to_device(device)
}

/// What to light a frame with.
pub enum Lighting<'a> {
    /// Point and directional lights (teacher and GGX).
    Lights(&'a [Light]),
    /// An environment map: its `rows × cols` directional lights.
    Env(&'a EnvMap),
}

/// A model ready to render frames.
pub struct Renderer<'a> {
    pub model: &'a Model,
    pub rt: &'a Runtime,
    pub cfg: &'a TrainConfig,
}

impl Renderer<'_> {
    /// The run's environment settings (a teacher or GGX run: its preset's).
    pub fn env_config(&self) -> crate::EnvConfig {
        self.cfg
            .env
            .clone()
            .unwrap_or_else(|| crate::EnvConfig::preset(&self.cfg.preset, Default::default(), Default::default()))
    }

    /// Renders `frame` from `camera` under `lighting`: `[1, 3, H, W]` (0–255 scale) and the alpha
    /// image `[H, W]`.
    pub fn render(
        &self,
        frame: &HandsFrame,
        camera: &Camera,
        lighting: &Lighting,
        times: &mut InferTimes,
    ) -> Result<(Tensor, Tensor)> {
        let device = self.rt.device;
        let t0 = Instant::now();
        let plan = tensor_plan(&frame.grid, camera, self.cfg.min_weight, self.cfg.plan_rays, device);
        times.plan += t0.elapsed();
        let env = self.env_config();
        let env_lights = |map: &EnvMap| envset::lights(map, env.rows, env.cols);
        let slab = if self.model.is_olat() {
            let lights: Vec<Light> = match lighting {
                Lighting::Lights(l) => l.to_vec(),
                Lighting::Env(map) => env_lights(map)?
                    .into_iter()
                    .filter(|l| l.irradiance.max_element() > 0.0)
                    .map(Light::Directional)
                    .collect(),
            };
            let t0 = Instant::now();
            let any = lights
                .first()
                .copied()
                .unwrap_or(Light::Directional(DirectionalLight { direction: Vec3::Y, irradiance: Vec3::ZERO }));
            let v = view_dirs(&frame.grid, camera.origin(), &any, device)?;
            times.features += t0.elapsed();
            let (res, chunk) = match lighting {
                Lighting::Env(_) => (env.shadow_resolution, env.light_chunk),
                Lighting::Lights(_) => (self.cfg.shadow_resolution, env.light_chunk),
            };
            olat_sum(self.model, self.rt, frame, &[v], &lights, res, chunk, times)?.remove(0)
        } else {
            let Lighting::Env(map) = lighting else {
                return Err(TrainError::invalid(
                    "lights",
                    "the student and DRAM relight environment maps only (point and directional lights need the teacher or GGX)",
                ));
            };
            let lights = env_lights(map)?;
            let input = match self.model {
                Model::Student(_) => {
                    let t0 = Instant::now();
                    let inputs = StudentInputs::new(frame, env.uv)?;
                    let vis = inputs.visibility(&lights);
                    times.visibility += t0.elapsed();
                    let t0 = Instant::now();
                    let f = inputs.features(camera.origin(), &lights, &vis, device)?;
                    times.features += t0.elapsed();
                    f
                }
                _ => {
                    let t0 = Instant::now();
                    let f = dram_input(map, frame, env.rows, env.cols, device)?;
                    times.features += t0.elapsed();
                    f
                }
            };
            let t0 = Instant::now();
            let c = tch::no_grad(|| self.model.colour(self.rt, &input, &frame.theta, None));
            let _ = c.double_value(&[0, 0, 0, 0]); // wait for the network before stopping the clock
            times.network += t0.elapsed();
            c * env_factor(&lights, self.cfg.s, device)
        };
        let t0 = Instant::now();
        let img = tch::no_grad(|| render_slab(&slab, &plan));
        let alpha = plan.alpha_image();
        let _ = img.double_value(&[0, 0, 0, 0]);
        times.march += t0.elapsed();
        Ok((img, alpha))
    }
}

/// `[1, 3, H, W]` on the 0–255 scale → linear radiance.
pub fn tensor_image(t: &Tensor) -> Result<RgbImage> {
    let sz = t.size();
    let hwc =
        (t.detach().to_kind(Kind::Float).to_device(Device::Cpu).squeeze_dim(0).permute([1, 2, 0]) / 255.0).contiguous();
    let v: Vec<f32> = Vec::try_from(hwc.flatten(0, -1)).map_err(TrainError::from)?;
    let data = v.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])).collect();
    Ok(RgbImage::from_data(sz[3] as u32, sz[2] as u32, data)?)
}
