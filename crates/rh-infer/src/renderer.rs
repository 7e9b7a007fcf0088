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
use rh_volume::{PrimitiveGrid, RenderPlan};
use tch::{Device, Kind, Tensor};

use crate::config::{EnvConfig, TrainConfig};
use crate::env::{StudentInputs, dram_input, env_factor, map_lights};
use crate::error::{InferError, Result};
use crate::frame::HandsFrame;
use crate::light::view_dirs;
use crate::model::{Model, render_slab};
use crate::olat::olat_sum;
use crate::times::{InferTimes, sync};

/// The render plan of a camera as a tensor plan, `rays × rays` rays at silhouette pixels
/// ([`RenderPlan::build_silhouette`]).
pub fn tensor_plan(grid: &PrimitiveGrid, camera: &Camera, min_weight: f32, rays: u32, device: Device) -> TensorPlan {
    let plan = RenderPlan::build_silhouette(&Marcher::new(grid), camera, min_weight, rays);
    TensorPlan::from_csr(&plan.row_ptr, &plan.voxel, &plan.weight, &plan.alpha, plan.width, plan.height, device)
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
        let plans: Vec<TensorPlan> = cameras
            .iter()
            .map(|camera| tensor_plan(&frame.grid, camera, self.cfg.min_weight, self.cfg.plan_rays, device))
            .collect();
        times.plan += t0.elapsed();
        let env = self.env_config()?;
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
            olat_sum(self.model, self.rt, frame, &views, &lights, res, chunk, times)?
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
            .map(|(slab, plan)| {
                let img = tch::no_grad(|| render_slab(slab, plan));
                let alpha = plan.alpha_image();
                sync(&img);
                sync(&alpha);
                (img, alpha)
            })
            .collect();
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
