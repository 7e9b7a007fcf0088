//! One light's per-voxel inputs of the teacher and GGX, and the light factor.
//!
//! The networks predict voxel colour for a light delivering the **reference irradiance** π W/m²
//! at the voxel (the one under which a white Lambert surface facing the light has radiance 1,
//! i.e. 255 on the networks' 0–255 linear scale: so the prediction reads as 255 × reflectance,
//! and the teachers' ReLU(25·T + 100) starts at the scale of the targets). The **light factor**
//! `[1, 3S, H, W']` (slice-major `3z + c`, like the colour slab) is the irradiance the light
//! actually delivers there, in that unit: `I_c / (π r²)` for a point light of intensity `I`
//! (W/sr) at distance `r` (the capture's stage lights, π W/sr at about 1 m, give ≈ 1), `E_c / π`
//! for a directional light of irradiance `E`. It is known geometry, so near-field lights work
//! the same as stage lights.

use glam::Vec3;
use rh_light::Light;
use rh_volume::features::teacher_features;
use rh_volume::{DeepShadow, PrimitiveGrid};
use tch::{Device, Kind, Tensor};

use crate::error::Result;

/// The irradiance (W/m²) the networks' colours are predicted for (see the module doc).
pub const REFERENCE_IRRADIANCE: f32 = std::f32::consts::PI;

/// A flat `f32` buffer as a tensor of `shape` on `device`.
pub fn to_tensor(data: &[f32], shape: &[i64], device: Device) -> Tensor {
    Tensor::from_slice(data).view(shape).to_device(device)
}

/// Light directions, `1 − T`, `T`, falloff and intensity of one light, as tensors.
pub struct LightEntry {
    pub light_dirs: Tensor,
    pub occlusion: Tensor,
    pub transmittance: Tensor,
    /// `1 / r²` per voxel for a point light, 1 for a directional one, `[1, S, H, W']`.
    pub falloff: Tensor,
    /// Intensity (point) or irradiance (directional) over [`REFERENCE_IRRADIANCE`], `[3]`.
    pub intensity: Tensor,
}

impl LightEntry {
    /// The light factor `[1, 3S, H, W']` (slice-major like the colour slab).
    pub fn light_factor(&self) -> Tensor {
        let sz = self.falloff.size();
        (self.falloff.unsqueeze(2) * self.intensity.view([1, 1, 3, 1, 1])).view([1, 3 * sz[1], sz[2], sz[3]])
    }
}

/// The view-direction features `[1, 3S, H, W']` (channels 3S..6S of the teacher features) of a
/// camera centred at `origin`. They do not depend on the light or the shadow: any light and an
/// all-lit shadow give the same channels.
pub fn view_dirs(grid: &PrimitiveGrid, origin: Vec3, any_light: &Light, device: Device) -> Result<Tensor> {
    let l = grid.layout;
    let lit = DeepShadow { layout: l, transmittance: vec![1.0; l.voxels()] };
    let all = teacher_features(grid, origin, any_light, &lit)?;
    let (s, hw) = (l.s, l.height() * l.width());
    Ok(to_tensor(&all[3 * s * hw..6 * s * hw], &[1, 3 * s as i64, l.height() as i64, l.width() as i64], device))
}

/// Light directions, `1 − T`, T, falloff and intensity of one light, as tensors.
pub fn light_entry(grid: &PrimitiveGrid, light: &Light, shadow: &DeepShadow, device: Device) -> Result<LightEntry> {
    let l = grid.layout;
    let (s, hw) = (l.s, l.height() * l.width());
    // The light channels (0..3S) and 1 − T (6S..7S) do not depend on the camera.
    let all = teacher_features(grid, Vec3::ZERO, light, shadow)?;
    let shape = |c: usize| [1, c as i64, l.height() as i64, l.width() as i64];
    let mut falloff = vec![0.0f32; l.voxels()];
    let s3 = s * s * s;
    let (intensity, point) = match light {
        Light::Point(p) => (p.intensity, Some(p.position)),
        Light::Directional(d) => (d.irradiance, None),
    };
    for k in 0..grid.len() {
        for v in 0..s3 {
            let idx = grid.slab_voxel(k, v);
            falloff[idx] = match point {
                Some(pos) => 1.0 / (pos - grid.voxel_position(k, v)).length_squared().max(1e-8),
                None => 1.0,
            };
        }
    }
    Ok(LightEntry {
        light_dirs: to_tensor(&all[..3 * s * hw], &shape(3 * s), device),
        occlusion: to_tensor(&all[6 * s * hw..], &shape(s), device),
        transmittance: to_tensor(&shadow.transmittance, &shape(s), device),
        falloff: to_tensor(&falloff, &shape(s), device),
        intensity: Tensor::from_slice(&(intensity / REFERENCE_IRRADIANCE).to_array())
            .to_kind(Kind::Float)
            .to_device(device),
    })
}
