//! Rendering with trained models: any hands, pose, camera and lights (point, directional, an
//! environment map's directional lights), for `rhands relight`, the benchmark, the qualitative
//! grids, the distillation targets and the environment-map evaluation. Each render records the
//! time of its stages ([`InferTimes`]), so that the benchmark times this one path.
//!
//! - **Teacher and GGX** relight one light at a time ([`crate::olat`]).
//! - **Student and DRAM** relight from directional lights only (an environment map's): the
//!   student from its UV features (visibility-aware diffuse and Phong lobes, `rh_volume::
//!   uvfeatures`), DRAM from the map in each hand's root frame ([`crate::env::local_env`]); both
//!   predict the colour for the lights normalised to unit mean irradiance, times `Ē / π` (see
//!   [`crate::env`]).
//!
//! Outputs are on the networks' 0–255 linear scale (`[1, 3, H, W]`); `/ 255` is linear radiance
//! in the light stage's units.

use std::time::Instant;

use glam::Vec3;
use rh_core::{Camera, RgbImage};
use rh_light::{DirectionalLight, EnvMap, Light};
use rh_nets::Runtime;
use rh_nets::plan::TensorPlan;
use rh_volume::march::Marcher;
use rh_volume::{DirectMarch, RenderPlan};
use tch::{Device, Kind, Tensor};

use crate::config::{EnvConfig, TrainConfig};
use crate::env::{StudentInputs, dram_input, env_factor, map_lights};
use crate::error::{InferError, Result};
use crate::frame::HandsFrame;
use crate::light::view_dirs;
use crate::model::{Model, render_slab};
use crate::olat::{TracedViews, olat_sum};
use crate::times::{InferTimes, sync};

/// `plan` as a tensor plan on `device`.
pub fn tensor_plan(plan: &RenderPlan, device: Device) -> TensorPlan {
    TensorPlan::from_csr(&plan.row_ptr, &plan.voxel, &plan.weight, &plan.alpha, plan.width, plan.height, device)
}

/// A camera's ray march, ready for the slab wherever it is: on the CPU, for one slab per camera
/// or one ray per pixel, the march straight through the slab ([`DirectMarch`], with its
/// `rays × rays` rays at the silhouette: one slab per frame needs no plan written out, and the
/// march reads the decoder's channels-last slab as it is); on the CPU for many slabs per camera
/// (a traced model's light-by-light images) with supersampled silhouettes, the plan, built once
/// and applied by its own sparse product ([`RenderPlan::apply`]; rendering a trained model needs
/// no gradient, and converting the plan to index tensors and applying it as a gather and
/// `index_add` cost more than the product itself); on another device a [`TensorPlan`].
pub enum FramePlan<'m, 'g> {
    Direct(DirectMarch<'m, 'g>, u32),
    Cpu(RenderPlan),
    Device(TensorPlan),
}

impl<'m, 'g> FramePlan<'m, 'g> {
    /// The march of `camera` for `grid` on `device`, by `marcher` (of that grid); `one_slab`:
    /// the camera renders a single slab (not one per light).
    pub fn new(
        marcher: &'m Marcher<'g>,
        camera: &Camera,
        min_weight: f32,
        rays: u32,
        device: Device,
        one_slab: bool,
    ) -> Self {
        if device == Device::Cpu && (rays <= 1 || one_slab) {
            return FramePlan::Direct(DirectMarch::new(marcher, camera), rays);
        }
        let plan = RenderPlan::build_silhouette(marcher, camera, min_weight, rays);
        match device {
            Device::Cpu => FramePlan::Cpu(plan),
            _ => FramePlan::Device(tensor_plan(&plan, device)),
        }
    }

    /// The image `[1, 3, H, W]` (black background) of a lit slab `[1, 3S, H, W']` and the alpha
    /// image `[1, H, W]`.
    pub fn render(&self, slab: &Tensor) -> Result<(Tensor, Tensor)> {
        match self {
            FramePlan::Device(plan) => Ok((tch::no_grad(|| render_slab(slab, plan)), plan.alpha_image())),
            FramePlan::Cpu(plan) => {
                // `[1, 3S, H, W']` in NCHW order is the plan's slab layout `[S][3][H][W']`.
                let flat = slab.detach().to_kind(Kind::Float).contiguous().view(-1);
                let values = Vec::<f32>::try_from(&flat).map_err(InferError::from)?;
                let img = plan.apply(&values)?;
                Ok(image_tensors(&img, &plan.alpha))
            }
            FramePlan::Direct(march, rays) => {
                // `[1, H, W', 3S]`: no copy when the slab is channels-last already.
                let hwc = slab.detach().to_kind(Kind::Float).permute([0, 2, 3, 1]).contiguous().view(-1);
                let values = Vec::<f32>::try_from(&hwc).map_err(InferError::from)?;
                let (img, alpha) = march.render_silhouette(&values, Vec3::ZERO, *rays)?;
                Ok(image_tensors(&img, &alpha))
            }
        }
    }
}

/// `[1, 3, H, W]` and `[1, H, W]` tensors of an image and its alpha.
fn image_tensors(img: &RgbImage, alpha: &[f32]) -> (Tensor, Tensor) {
    let (w, h) = (img.width as i64, img.height as i64);
    let planar: Vec<f32> = (0..3).flat_map(|c| img.data.iter().map(move |p| p[c])).collect();
    (Tensor::from_slice(&planar).view([1, 3, h, w]), Tensor::from_slice(alpha).view([1, h, w]))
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
    pub fn env_config(&self) -> Result<EnvConfig> {
        match &self.cfg.env {
            Some(e) => Ok(e.clone()),
            None => EnvConfig::named(&self.cfg.preset, Default::default(), Default::default()),
        }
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
        let mut images = self.render_cameras(frame, std::slice::from_ref(camera), lighting, times)?;
        images.pop().ok_or_else(|| InferError::invalid("render", "no image"))
    }

    /// [`Renderer::render`] from each of `cameras`. The teacher and GGX compute each light's
    /// deep shadow once for all of them (shadows depend on the pose and the light, not the
    /// camera), then run their network per camera.
    pub fn render_cameras(
        &self,
        frame: &HandsFrame,
        cameras: &[Camera],
        lighting: &Lighting,
        times: &mut InferTimes,
    ) -> Result<Vec<(Tensor, Tensor)>> {
        let device = self.rt.device;
        let t0 = Instant::now();
        let marcher = Marcher::new(&frame.grid);
        let plans: Vec<FramePlan> = cameras
            .iter()
            .map(|camera| {
                FramePlan::new(
                    &marcher,
                    camera,
                    self.cfg.min_weight,
                    self.cfg.plan_rays,
                    device,
                    !self.model.is_traced(),
                )
            })
            .collect();
        times.plan += t0.elapsed();
        let env = self.env_config()?;
        // A traced teacher's directly lit image of each camera, rendered light by light.
        let mut extra: Vec<Option<Tensor>> = Vec::new();
        let slabs: Vec<Tensor> = if self.model.is_olat() {
            let lights: Vec<Light> = match lighting {
                Lighting::Lights(l) => l.to_vec(),
                Lighting::Env(map) => map_lights(map, env.rows, env.cols)?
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
            let views = cameras
                .iter()
                .map(|camera| view_dirs(&frame.grid, camera.origin(), &any, device))
                .collect::<Result<Vec<_>>>()?;
            times.features += t0.elapsed();
            let (res, chunk) = match lighting {
                Lighting::Env(_) => (env.shadow_resolution, env.light_chunk),
                Lighting::Lights(_) => (self.cfg.shadow_resolution, env.light_chunk),
            };
            if self.model.is_traced() {
                let t0 = Instant::now();
                let hits = cameras.iter().map(|c| frame.pixel_hits(c)).collect::<Result<Vec<_>>>()?;
                times.visibility += t0.elapsed();
                let render = |v: usize, slab: &Tensor| -> Result<Tensor> { Ok(plans[v].render(slab)?.0) };
                let traced = TracedViews { hits: &hits, render: &render };
                let sums = olat_sum(self.model, self.rt, frame, &views, &lights, res, chunk, times, Some(&traced))?;
                let (slabs, direct): (Vec<_>, Vec<_>) = sums.into_iter().unzip();
                extra = direct;
                slabs
            } else {
                olat_sum(self.model, self.rt, frame, &views, &lights, res, chunk, times, None)?
                    .into_iter()
                    .map(|(slab, _)| slab)
                    .collect()
            }
        } else {
            let Lighting::Env(map) = lighting else {
                return Err(InferError::invalid(
                    "lights",
                    "the student and DRAM relight environment maps only (point and directional lights need the teacher or GGX)",
                ));
            };
            cameras.iter().map(|camera| self.map_slab(frame, camera, map, &env, times)).collect::<Result<_>>()?
        };
        let t0 = Instant::now();
        let images = slabs
            .iter()
            .zip(&plans)
            .enumerate()
            .map(|(v, (slab, plan))| {
                let (img, alpha) = plan.render(slab)?;
                let img = match extra.get(v) {
                    Some(Some(direct)) => img + direct,
                    _ => img,
                };
                sync(&img);
                sync(&alpha);
                Ok((img, alpha))
            })
            .collect::<Result<Vec<_>>>()?;
        times.march += t0.elapsed();
        Ok(images)
    }

    /// The student's or DRAM's slab colour of `frame` seen from `camera` under `map`.
    fn map_slab(
        &self,
        frame: &HandsFrame,
        camera: &Camera,
        map: &EnvMap,
        env: &EnvConfig,
        times: &mut InferTimes,
    ) -> Result<Tensor> {
        let device = self.rt.device;
        let lights = map_lights(map, env.rows, env.cols)?;
        let c = match self.model {
            Model::Student(_) => {
                let t0 = Instant::now();
                let inputs = StudentInputs::new(frame, env.uv)?;
                times.uv_points += t0.elapsed();
                let t0 = Instant::now();
                let vis = inputs.visibility(&lights);
                times.visibility += t0.elapsed();
                let t0 = Instant::now();
                let f = inputs.features(camera.origin(), &lights, &vis, device)?;
                times.features += t0.elapsed();
                let t0 = Instant::now();
                let joint = tch::no_grad(|| self.model.student_joint(self.rt, &frame.theta))
                    .ok_or_else(|| InferError::invalid("model", "a student without a joint encoder"))?;
                sync(&joint);
                times.joint += t0.elapsed();
                let t0 = Instant::now();
                let c = tch::no_grad(|| self.model.student_colour(self.rt, &f, &joint))?;
                sync(&c);
                times.network += t0.elapsed();
                c
            }
            _ => {
                let t0 = Instant::now();
                let f = dram_input(map, frame, env.rows, env.cols, device)?;
                times.features += t0.elapsed();
                let t0 = Instant::now();
                let c = tch::no_grad(|| self.model.colour(self.rt, &f, &frame.theta, None));
                sync(&c);
                times.network += t0.elapsed();
                c
            }
        };
        Ok(c * env_factor(&lights, self.cfg.s, device))
    }
}

/// `[1, 3, H, W]` on the 0–255 scale → linear radiance.
pub fn tensor_image(t: &Tensor) -> Result<RgbImage> {
    let sz = t.size();
    let hwc =
        (t.detach().to_kind(Kind::Float).to_device(Device::Cpu).squeeze_dim(0).permute([1, 2, 0]) / 255.0).contiguous();
    let v: Vec<f32> = Vec::try_from(hwc.flatten(0, -1)).map_err(InferError::from)?;
    let data = v.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])).collect();
    Ok(RgbImage::from_data(sz[3] as u32, sz[2] as u32, data)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rh_hand::{HandModel, RootTransform, Side, random_pose};
    use rh_volume::plan::DEFAULT_MIN_WEIGHT;
    use rh_volume::{GridConfig, PrimitiveGrid};

    /// On the CPU a frame's plan is applied by the plan's own product: the image and alpha of a
    /// tensor plan, for slabs in either memory layout, to rounding.
    #[test]
    fn the_cpu_plan_renders_what_the_tensor_plan_renders() {
        let model = HandModel::load("procedural", Side::Right).unwrap();
        let mesh = model.pose(&random_pose(3), &RootTransform::default());
        let grid = PrimitiveGrid::build(&[&mesh], 16, 4, &GridConfig::default()).unwrap();
        let camera =
            rh_core::Framing::fit(Vec3::new(0.3, 0.2, 1.0).normalize(), 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
                .and_then(|f| f.camera(48, 40))
                .unwrap();
        let plan = RenderPlan::build_silhouette(&Marcher::new(&grid), &camera, DEFAULT_MIN_WEIGHT, 2);
        assert!(plan.alpha.iter().filter(|a| **a > 0.99).count() > 100, "the hand covers the image");
        let tensor = tensor_plan(&plan, Device::Cpu);
        let l = grid.layout;
        tch::manual_seed(11);
        let slab =
            Tensor::rand([1, 3 * l.s as i64, l.height() as i64, l.width() as i64], (Kind::Float, Device::Cpu)) * 255.0;
        let (want, want_alpha) = FramePlan::Device(tensor).render(&slab).unwrap();
        let cpu = FramePlan::Cpu(plan);
        for slab in [slab.shallow_clone(), rh_nets::layers::channels_last(&slab)] {
            let (got, alpha) = cpu.render(&slab).unwrap();
            assert_eq!(got.size(), want.size());
            let diff = (&got - &want).abs().max().double_value(&[]);
            assert!(diff < 1e-3, "images differ by {diff} (0–255 scale)");
            assert!(alpha.equal(&want_alpha));
        }
    }

    /// A CPU frame that renders one slab marches it directly: the tensor plan's image (to
    /// rounding) and alpha (bit for bit), with one ray per pixel and with 2 × 2 rays at the
    /// silhouette, for slabs in either memory layout and in bf16; many slabs per camera with
    /// supersampled silhouettes get the plan.
    #[test]
    fn the_direct_march_renders_what_the_tensor_plan_renders() {
        let model = HandModel::load("procedural", Side::Right).unwrap();
        let mesh = model.pose(&random_pose(4), &RootTransform::default());
        let grid = PrimitiveGrid::build(&[&mesh], 16, 4, &GridConfig::default()).unwrap();
        let marcher = Marcher::new(&grid);
        let camera =
            rh_core::Framing::fit(Vec3::new(-0.2, 0.3, 1.0).normalize(), 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
                .and_then(|f| f.camera(40, 48))
                .unwrap();
        let new = |rays, one_slab| FramePlan::new(&marcher, &camera, DEFAULT_MIN_WEIGHT, rays, Device::Cpu, one_slab);
        assert!(matches!(new(1, false), FramePlan::Direct(_, 1)));
        assert!(matches!(new(2, false), FramePlan::Cpu(_)));
        let l = grid.layout;
        tch::manual_seed(12);
        let slab =
            Tensor::rand([1, 3 * l.s as i64, l.height() as i64, l.width() as i64], (Kind::Float, Device::Cpu)) * 255.0;
        let bf16 = rh_nets::layers::channels_last(&slab.to_kind(Kind::BFloat16));
        for rays in [1, 2] {
            let direct = new(rays, true);
            assert!(matches!(direct, FramePlan::Direct(_, r) if r == rays));
            let plan = RenderPlan::build_silhouette(&marcher, &camera, DEFAULT_MIN_WEIGHT, rays);
            assert!(plan.alpha.iter().filter(|a| **a > 0.99).count() > 100, "the hand covers the image");
            let tensor = FramePlan::Device(tensor_plan(&plan, Device::Cpu));
            for slab in [slab.shallow_clone(), rh_nets::layers::channels_last(&slab), bf16.shallow_clone()] {
                let (want, want_alpha) = tensor.render(&slab.to_kind(Kind::Float)).unwrap();
                let (got, alpha) = direct.render(&slab).unwrap();
                assert_eq!(got.size(), want.size());
                let diff = (&got - &want).abs().max().double_value(&[]);
                assert!(diff < 1e-3, "{rays}²: images differ by {diff} (0–255 scale)");
                assert!(alpha.equal(&want_alpha), "{rays}²: alpha");
            }
        }
    }
}
