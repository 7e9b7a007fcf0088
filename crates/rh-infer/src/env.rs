//! Environment-map lighting as the student and DRAM see it: the map's directional lights, the
//! normalisation the networks predict for, DRAM's hand-local input, the student's UV inputs, and
//! the tone-map exposure of env-lit images.
//!
//! - **Lights**: the rotated map cut into a `rows × cols` lat-long grid, the *map lights*
//!   (`EnvMap::to_directional_lights`; energy-conserving, no clamping: a sun ends up as one bright
//!   light that casts a hard shadow).
//! - **Normalisation**: the networks predict colours for the map scaled to unit *mean
//!   irradiance* `Ē = Σ_l E_l / 4` per channel (the irradiance any surface would receive if the
//!   map's power came uniformly from all directions; a white Lambertian surface under a uniform
//!   map of radiance L has Ē = πL). The light factor of an env-lit colour is `Ē / π` per channel
//!   (colour 255 ≙ the radiance of a white Lambertian surface under the uniform map), so a map's
//!   exposure scale and tint pass through exactly.
//! - **Exposure** of env-lit images for metrics and PNGs: `2π / lum(Σ_l E_l)`, i.e. a white
//!   Lambertian surface under a uniform map of the same power maps to ½ before the sRGB curve;
//!   the same for every method and the ground truth.
//! - **DRAM input**: the map in each hand's root frame (directions `d_local = Rᵀ d_world`,
//!   mirrored in x for left hands, whose canonical model is the right one mirrored) at `rows ×
//!   cols`, as radiance over `Ē` (per channel), built by splatting a 4× finer grid of the map's
//!   lights into the local cells (energy-conserving), `[3, rows, hands·cols]`.

use glam::{Quat, Vec2, Vec3};
use rh_core::TriMesh;
use rh_hand::Side;
use rh_light::envmap::{direction_to_uv, lat_long_solid_angle};
use rh_light::{DirectionalLight, EnvMap};
use rh_volume::uvfeatures::{DEFAULT_OFFSET, STUDENT_CHANNELS, StudentUv, TexelAnchors, Visibility};
use tch::{Device, Tensor};

use crate::error::{InferError, Result};
use crate::frame::HandsFrame;
use crate::light::REFERENCE_IRRADIANCE;

/// Luminance (Rec. 709) of linear RGB.
pub fn luminance(c: Vec3) -> f32 {
    c.dot(Vec3::new(0.2126, 0.7152, 0.0722))
}

/// Σ_l E_l of a light set (per channel).
pub fn total_irradiance(lights: &[DirectionalLight]) -> Vec3 {
    lights.iter().map(|l| l.irradiance).sum()
}

/// The mean irradiance `Ē = Σ E / 4` (per channel; see the module doc).
pub fn mean_irradiance(lights: &[DirectionalLight]) -> Vec3 {
    total_irradiance(lights) / 4.0
}

/// The tone-map exposure of images lit by `lights` (see the module doc).
pub fn exposure(lights: &[DirectionalLight]) -> f32 {
    let l = luminance(total_irradiance(lights));
    if l > 0.0 { std::f32::consts::TAU / l } else { 1.0 }
}

/// The `rows × cols` directional lights of a map (see the module doc).
pub fn map_lights(map: &EnvMap, rows: u32, cols: u32) -> Result<Vec<DirectionalLight>> {
    map.to_directional_lights(rows, cols).map_err(|e| InferError::invalid("environment lights", e.to_string()))
}

/// DRAM's input for one frame: `[3, rows, hands·cols]` row-major (channel, row, column), the
/// map in each hand's root frame over `Ē` (see the module doc).
pub fn local_env(map: &EnvMap, hands: &[(Side, Quat)], rows: u32, cols: u32) -> Result<Vec<f32>> {
    let fine = {
        let (w, h) = (map.image().width, map.image().height);
        map_lights(map, (4 * rows).min(h), (4 * cols).min(w))?
    };
    let unit = mean_irradiance(&fine);
    let inv = Vec3::select(unit.cmpgt(Vec3::ZERO), unit.recip(), Vec3::ZERO);
    let (r, c) = (rows as usize, cols as usize);
    let width = hands.len() * c;
    let mut out = vec![0.0f32; 3 * r * width];
    for (h, (side, rot)) in hands.iter().enumerate() {
        let to_local = rot.inverse();
        for l in &fine {
            let mut d = to_local * l.direction;
            if *side == Side::Left {
                d.x = -d.x;
            }
            let uv = direction_to_uv(d.normalize_or(Vec3::Y));
            let uv = uv.clamp(Vec2::ZERO, Vec2::splat(0.999_999));
            let (x, y) = ((uv.x * c as f32) as usize % c, ((uv.y * r as f32) as usize).min(r - 1));
            let radiance = l.irradiance * inv / lat_long_solid_angle(y as u32, rows, cols);
            for ch in 0..3 {
                out[(ch * r + y) * width + h * c + x] += radiance[ch];
            }
        }
    }
    Ok(out)
}

/// The student's UV inputs of a frame: texel surface points and the mesh BVH.
pub struct StudentInputs {
    pub uv: StudentUv,
}

impl StudentInputs {
    /// The texel points of `frame` at `res × res` per hand: from the frame's texel maps where it
    /// holds them at `res` (located once per hand model), else located in each mesh's atlas.
    pub fn new(frame: &HandsFrame, res: usize) -> Result<StudentInputs> {
        let refs: Vec<&TriMesh> = frame.meshes.iter().collect();
        let bvh = frame.mesh_bvh.clone();
        let uv = if frame.texels.len() == refs.len() && frame.texels.iter().all(|a| a.res == res) {
            let anchors: Vec<&TexelAnchors> = frame.texels.iter().map(|a| a.as_ref()).collect();
            StudentUv::with_anchors(&refs, &anchors, DEFAULT_OFFSET, bvh)?
        } else {
            StudentUv::with_bvh(&refs, res, DEFAULT_OFFSET, bvh)?
        };
        Ok(StudentInputs { uv })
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
    let v = local_env(map, &frame.roots, rows, cols)?;
    let h = frame.roots.len() as i64;
    Ok(Tensor::from_slice(&v).view([1, 3, rows as i64, h * cols as i64]).to_device(device))
}

/// The light factor of a normalised env-lit colour: `Ē / π` per channel, `[1, 3S, 1, 1]`
/// (slice-major: channel `3z + c` = channel c).
pub fn env_factor(lights: &[DirectionalLight], s: usize, device: Device) -> Tensor {
    let e = mean_irradiance(lights) / REFERENCE_IRRADIANCE;
    Tensor::from_slice(&e.to_array()).repeat([s as i64]).view([1, 3 * s as i64, 1, 1]).to_device(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_uniform_map_normalises_to_the_white_lambertian_reference() {
        // A uniform map: Ē = πL, exposure makes a white Lambertian surface ½.
        let uniform = EnvMap::constant(Vec3::splat(2.0), 64, 32).unwrap();
        let l = map_lights(&uniform, 8, 16).unwrap();
        assert!((mean_irradiance(&l) - Vec3::splat(std::f32::consts::PI * 2.0)).abs().max_element() < 1e-3);
        assert!((exposure(&l) * 2.0 - 0.5).abs() < 1e-4);
        // Hand-local input of a uniform map is 1/π everywhere (radiance L over Ē = πL), rotated or
        // mirrored.
        let q = Quat::from_rotation_z(0.7) * Quat::from_rotation_x(0.3);
        let v = local_env(&uniform, &[(Side::Right, q), (Side::Left, Quat::IDENTITY)], 4, 8).unwrap();
        assert_eq!(v.len(), 3 * 4 * 16);
        let want = 1.0 / std::f32::consts::PI;
        assert!(v.iter().all(|x| (x - want).abs() < 0.35 * want), "{v:?}");
        let mean = v.iter().sum::<f32>() / v.len() as f32;
        assert!((mean - want).abs() < 0.05 * want, "{mean}");
    }

    #[test]
    fn local_env_rotates_with_the_hand() {
        // A map bright in one direction: the hand-local input finds it at R⁻¹·d, and rotating
        // map and hand together leaves it unchanged.
        let map = &EnvMap::load(&rh_core::assets::require("envmaps/apartment.hdr").unwrap()).unwrap();
        let q = Quat::from_rotation_y(0.9);
        let a = local_env(map, &[(Side::Right, Quat::IDENTITY)], 8, 16).unwrap();
        let rotated = map.clone().with_rotation_deg(0.9f32.to_degrees()).unwrap();
        let b = local_env(&rotated, &[(Side::Right, q)], 8, 16).unwrap();
        let (sa, sb): (f32, f32) = (a.iter().sum(), b.iter().sum());
        let diff: f32 = a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum();
        assert!(diff < 0.15 * sa.max(sb), "local maps differ by {diff} of {sa}");
    }
}
