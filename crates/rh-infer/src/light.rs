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

/// Light directions, `1 − T`, T, falloff and intensity of one light, as tensors: the light's
/// channels of the teacher's features ([`teacher_features`]: each voxel's direction to the light
/// in its primitive's frame; `1 − T`; 0 in empty slots) computed alone, the direction once per
/// primitive for a directional light (the same at every voxel). The same values as
/// [`light_entry_reference`], to the bit.
pub fn light_entry(grid: &PrimitiveGrid, light: &Light, shadow: &DeepShadow, device: Device) -> Result<LightEntry> {
    let l = grid.layout;
    if shadow.layout != l || shadow.transmittance.len() != l.voxels() {
        return Err(
            rh_volume::VolumeError::mismatch("deep shadow map and primitive grid have different slab layouts").into()
        );
    }
    let (s, hw) = (l.s, l.height() * l.width());
    let s3 = s * s * s;
    let mut dirs = vec![0.0f32; 3 * s * hw];
    let mut occlusion = vec![0.0f32; s * hw];
    let mut falloff = vec![0.0f32; l.voxels()];
    let intensity = match light {
        Light::Point(p) => p.intensity,
        Light::Directional(d) => d.irradiance,
    };
    for k in 0..grid.len() {
        let rt = grid.primitives[k].rotation.transpose();
        let along = match light {
            Light::Directional(d) => (rt * d.direction).normalize_or_zero(),
            Light::Point(_) => Vec3::ZERO,
        };
        for vl in 0..s3 {
            let v = grid.slab_voxel(k, vl);
            let (z, yx) = (v / hw, v % hw);
            let (ld, f) = match light {
                Light::Directional(_) => (along, 1.0),
                Light::Point(p) => {
                    let x = grid.voxel_position(k, vl);
                    (
                        (rt * light.incident(x).dir).normalize_or_zero(),
                        1.0 / (p.position - x).length_squared().max(1e-8),
                    )
                }
            };
            for c in 0..3 {
                dirs[(z * 3 + c) * hw + yx] = ld[c];
            }
            occlusion[z * hw + yx] = 1.0 - shadow.transmittance[v];
            falloff[v] = f;
        }
    }
    let shape = |c: usize| [1, c as i64, l.height() as i64, l.width() as i64];
    Ok(LightEntry {
        light_dirs: to_tensor(&dirs, &shape(3 * s), device),
        occlusion: to_tensor(&occlusion, &shape(s), device),
        transmittance: to_tensor(&shadow.transmittance, &shape(s), device),
        falloff: to_tensor(&falloff, &shape(s), device),
        intensity: Tensor::from_slice(&(intensity / REFERENCE_IRRADIANCE).to_array())
            .to_kind(Kind::Float)
            .to_device(device),
    })
}

/// [`light_entry`] the plain way, from the teacher's full feature stack (light and view
/// directions, `1 − T`) and a per-voxel falloff: the reference the fast form is tested against.
pub fn light_entry_reference(
    grid: &PrimitiveGrid,
    light: &Light,
    shadow: &DeepShadow,
    device: Device,
) -> Result<LightEntry> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use rh_core::TriMesh;
    use rh_light::{DirectionalLight, PointLight};
    use rh_volume::GridConfig;
    use rh_volume::march::Marcher;

    /// The light's channels computed alone give the reference's tensors to the bit, for a point
    /// light (per-voxel direction and falloff) and a directional one (per primitive).
    #[test]
    fn light_entry_matches_the_reference() {
        let meshes = [
            TriMesh::uv_sphere(Vec3::ZERO, 0.04, 24, 48),
            TriMesh::uv_sphere(Vec3::new(0.01, 0.07, 0.0), 0.022, 24, 48),
        ];
        let refs: Vec<&TriMesh> = meshes.iter().collect();
        let p = rh_core::Preset::tiny();
        let grid = PrimitiveGrid::build(&refs, p.w, p.s, &GridConfig::default()).unwrap();
        let marcher = Marcher::new(&grid);
        for light in [
            Light::Point(PointLight::new(Vec3::new(0.02, 0.4, 0.05), Vec3::new(1.0, 2.0, 3.0)).unwrap()),
            Light::Directional(DirectionalLight::new(Vec3::new(0.4, 1.0, -0.3), Vec3::ONE).unwrap()),
        ] {
            let shadow = DeepShadow::compute(&marcher, &light, 24).unwrap();
            let a = light_entry(&grid, &light, &shadow, Device::Cpu).unwrap();
            let b = light_entry_reference(&grid, &light, &shadow, Device::Cpu).unwrap();
            for (x, y) in [
                (&a.light_dirs, &b.light_dirs),
                (&a.occlusion, &b.occlusion),
                (&a.transmittance, &b.transmittance),
                (&a.falloff, &b.falloff),
                (&a.intensity, &b.intensity),
            ] {
                assert!(x.equal(y), "{light:?}");
            }
            assert!(a.occlusion.max().double_value(&[]) > 0.5, "some voxels are in shadow");
        }
    }
}
