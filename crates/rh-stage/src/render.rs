//! The ground-truth renderer: primary rays per camera, direct lighting with ray-traced shadows,
//! and subsurface scattering from shared irradiance points.
//!
//! Pixel value = box filter over `spp` stratified samples: the pixel is cut into
//! `cols = ⌈√spp⌉` × `⌈spp/cols⌉` strata and sample `k` is jittered inside stratum `k`
//! (one sample per pixel sits at the pixel centre); the jitter comes from [`crate::rng::Rng`]
//! seeded by (seed, pixel index), so a render is bit-identical for a seed. For every sample hit
//! (`x`, shading normal `n`, direction to the camera `v`) the radiance is
//!
//! ```text
//! L = Σ_lights f(l, v)·E_l·max(0, n·l)·V(x, l)   +   (skin) (1 − nail)·albedo(uv)·M(x)/π
//! ```
//!
//! with `V` a shadow ray per sample and light, and `M` the SSS exitance. `M` is split into the
//! part a point re-emits from its own irradiance and the part scattered in from its neighbours:
//! `M(x) = S(x) + s(x)·E(x)`, where `S` (scattered, `M_i − s_i·E_i` at the points) and `s` (the
//! self fraction) are interpolated with the hit's barycentrics and `E(x)` is the irradiance at
//! the sample itself, with its own shadow rays. At the points this is exactly the diffusion
//! result; between them it keeps cast-shadow edges at pixel (not mesh) resolution, sharp in blue
//! and softened by scattered red, as on real skin. `S` depends only on pose and lights,
//! never on the camera: [`LitScene::prepare`] computes it once (shadow rays at the points,
//! irradiance, diffusion) and every camera reuses it; likewise a [`GBuffer`] (the primary hits)
//! depends only on pose and camera and is reused for every light. Everything is linear in the
//! lights, so an image under several lights equals the sum of their OLAT images. Background is
//! black; the mask is the fraction of a pixel's samples that hit an object.

use std::f32::consts::PI;

use glam::{Vec2, Vec3};
use rayon::prelude::*;
use rh_core::{Camera, GrayImage, Ray, RgbImage};
use rh_light::Light;

use crate::brdf::{ggx_brdf, ggx_specular};
use crate::geometry::StageGeometry;
use crate::material::Material;
use crate::rng::Rng;

/// One primary-ray hit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceSample {
    pub position: Vec3,
    /// Interpolated vertex normal, on the side facing the camera.
    pub normal: Vec3,
    /// Geometric (face) normal, on the side facing the camera.
    pub face_normal: Vec3,
    /// Unit direction toward the camera.
    pub view: Vec3,
    pub uv: Vec2,
    /// Index into the merged mesh.
    pub triangle: u32,
    pub object: u32,
    /// Barycentrics of corners 1 and 2.
    pub b1: f32,
    pub b2: f32,
}

/// The primary hits of one camera: `spp` samples per pixel, row-major pixels.
pub struct GBuffer {
    pub width: u32,
    pub height: u32,
    pub spp: u32,
    /// `width·height·spp` entries; `None` where the sample saw the background.
    pub samples: Vec<Option<SurfaceSample>>,
}

/// A rendered image and its coverage mask.
#[derive(Clone, Debug, PartialEq)]
pub struct Rendered {
    pub image: RgbImage,
    pub mask: GrayImage,
}

/// Sub-pixel offsets in [0, 1)² of the `spp` samples of a pixel (see the module doc).
pub fn sample_offsets(spp: u32, rng: &mut Rng) -> Vec<Vec2> {
    if spp <= 1 {
        return vec![Vec2::splat(0.5)];
    }
    let cols = (spp as f32).sqrt().ceil() as u32;
    let rows = spp.div_ceil(cols);
    (0..spp)
        .map(|k| {
            let (sx, sy) = (k % cols, k / cols);
            Vec2::new((sx as f32 + rng.next_f32()) / cols as f32, (sy as f32 + rng.next_f32()) / rows as f32)
        })
        .collect()
}

impl GBuffer {
    /// Traces the primary rays of `camera` (`spp` ≥ 1 samples per pixel).
    pub fn trace(geom: &StageGeometry, camera: &Camera, spp: u32, seed: u64) -> GBuffer {
        let spp = spp.max(1);
        let (w, h) = (camera.width, camera.height);
        let mut samples = vec![None; (w * h * spp) as usize];
        samples.par_chunks_mut((w * spp) as usize).enumerate().for_each(|(y, row)| {
            for x in 0..w {
                let pixel = y as u64 * w as u64 + x as u64;
                let mut rng = Rng::stream(seed, pixel);
                for (k, o) in sample_offsets(spp, &mut rng).into_iter().enumerate() {
                    let ray = camera.ray(x as f32 + o.x, y as f32 + o.y);
                    row[(x * spp) as usize + k] = hit_sample(geom, &ray);
                }
            }
        });
        GBuffer { width: w, height: h, spp, samples }
    }

    /// Fraction of each pixel's samples that hit an object.
    pub fn mask(&self) -> GrayImage {
        let data = self
            .samples
            .chunks(self.spp as usize)
            .map(|px| px.iter().filter(|s| s.is_some()).count() as f32 / self.spp as f32)
            .collect();
        GrayImage { width: self.width, height: self.height, data }
    }

    /// Box-filters a per-sample value (background samples count as zero).
    pub fn resolve(&self, f: impl Fn(&SurfaceSample) -> Vec3 + Sync) -> RgbImage {
        let inv = 1.0 / self.spp as f32;
        let data = self
            .samples
            .par_chunks(self.spp as usize)
            .map(|px| px.iter().flatten().map(&f).sum::<Vec3>() * inv)
            .collect();
        RgbImage { width: self.width, height: self.height, data }
    }
}

fn hit_sample(geom: &StageGeometry, ray: &Ray) -> Option<SurfaceSample> {
    let hit = geom.bvh.intersect(ray, 0.0, f32::INFINITY)?;
    let t = hit.triangle as usize;
    let m = &geom.mesh;
    let [i0, i1, i2] = m.triangles[t].map(|i| i as usize);
    let b0 = 1.0 - hit.b1 - hit.b2;
    let (p0, p1, p2) = (m.positions[i0], m.positions[i1], m.positions[i2]);
    let view = -ray.dir;
    let mut face = (p1 - p0).cross(p2 - p0).normalize_or(Vec3::Z);
    let mut normal = (m.normals[i0] * b0 + m.normals[i1] * hit.b1 + m.normals[i2] * hit.b2).normalize_or(face);
    if face.dot(view) < 0.0 {
        // Seen from behind (open meshes): shade the side facing the camera.
        face = -face;
        normal = -normal;
    }
    let [u0, u1, u2] = m.uv_corners(t);
    Some(SurfaceSample {
        position: ray.at(hit.t),
        normal,
        face_normal: face,
        view,
        uv: u0 * b0 + u1 * hit.b1 + u2 * hit.b2,
        triangle: hit.triangle,
        object: geom.triangle_object[t],
        b1: hit.b1,
        b2: hit.b2,
    })
}

/// Whether the segment from `p` (offset off the surface with face normal `ng`) toward the light
/// is blocked.
#[inline]
fn shadowed(geom: &StageGeometry, p: Vec3, ng: Vec3, dir: Vec3, distance: f32) -> bool {
    let side = if ng.dot(dir) >= 0.0 { ng } else { -ng };
    let origin = p + side * geom.ray_eps;
    let t_max = if distance.is_finite() { distance - 2.0 * geom.ray_eps } else { f32::INFINITY };
    t_max > 0.0 && geom.bvh.occluded(&Ray::new(origin, dir), 0.0, t_max)
}

/// Camera-independent shading data for a set of lights: irradiance and SSS exitance at the
/// scattering objects' points (indexed like the merged mesh's vertices; zero elsewhere).
#[derive(Clone, Debug, PartialEq)]
pub struct ShadedPoints {
    /// Irradiance `E_i = Σ_l E_l·max(0, n_i·l)·V_i(l)` at each SSS point.
    pub irradiance: Vec<Vec3>,
    /// Convolved irradiance `M_i` (radiant exitance per unit albedo) at each SSS point.
    pub exitance: Vec<Vec3>,
    /// `M_i − s_i·E_i`: what point `i` receives from the other points.
    pub scattered: Vec<Vec3>,
}

impl ShadedPoints {
    /// Shadow rays at every SSS point, irradiance, then diffusion (see [`crate::sss`]).
    pub fn prepare(geom: &StageGeometry, lights: &[Light]) -> ShadedPoints {
        let n = geom.mesh.positions.len();
        let mut irradiance = vec![Vec3::ZERO; n];
        let mut exitance = vec![Vec3::ZERO; n];
        for (k, sss) in geom.sss.iter().enumerate() {
            let Some(sss) = sss else { continue };
            let range = geom.vertex_ranges[k].clone();
            let (pos, nrm) = (&geom.mesh.positions[range.clone()], &geom.mesh.normals[range.clone()]);
            let e: Vec<Vec3> = pos
                .par_iter()
                .zip(nrm.par_iter())
                .with_min_len(256)
                .map(|(&p, &nv)| {
                    let mut e = Vec3::ZERO;
                    for l in lights {
                        let inc = l.incident(p);
                        let cos = nv.dot(inc.dir);
                        if cos > 0.0 && inc.irradiance != Vec3::ZERO && !shadowed(geom, p, nv, inc.dir, inc.distance) {
                            e += inc.irradiance * cos;
                        }
                    }
                    e
                })
                .collect();
            let m = sss.convolve(&e);
            irradiance[range.clone()].copy_from_slice(&e);
            exitance[range].copy_from_slice(&m);
        }
        let scattered = exitance
            .iter()
            .zip(&irradiance)
            .zip(&geom.sss_self)
            .map(|((m, e), s)| (*m - *s * *e).max(Vec3::ZERO))
            .collect();
        ShadedPoints { irradiance, exitance, scattered }
    }
}

/// A scene prepared for one set of lights: render it from any number of cameras.
pub struct LitScene<'a> {
    pub geometry: &'a StageGeometry,
    pub lights: Vec<Light>,
    pub points: ShadedPoints,
}

impl<'a> LitScene<'a> {
    /// Does the camera-independent work for `lights` (see [`ShadedPoints::prepare`]).
    pub fn prepare(geometry: &'a StageGeometry, lights: &[Light]) -> LitScene<'a> {
        LitScene { geometry, lights: lights.to_vec(), points: ShadedPoints::prepare(geometry, lights) }
    }

    /// Renders from `camera` (traces its primary rays first).
    pub fn render(&self, camera: &Camera, spp: u32, seed: u64) -> Rendered {
        let g = GBuffer::trace(self.geometry, camera, spp, seed);
        Rendered { image: self.shade(&g), mask: g.mask() }
    }

    /// Shades precomputed primary hits.
    pub fn shade(&self, gbuffer: &GBuffer) -> RgbImage {
        gbuffer.resolve(|s| shade_sample(self.geometry, &self.points, &self.lights, s))
    }
}

/// Radiance toward the camera at one sample (see the module doc).
pub fn shade_sample(geom: &StageGeometry, points: &ShadedPoints, lights: &[Light], s: &SurfaceSample) -> Vec3 {
    let material = &geom.objects[s.object as usize].material;
    let (n, v) = (s.normal, s.view);
    let mut c = Vec3::ZERO;
    // Skin: albedo, nail weight, and the interpolated SSS terms (scattered part, self fraction).
    let mut sss: Option<(Vec3, Vec3)> = None;
    let (lambert_weight, albedo, skin_alpha) = match material {
        Material::Skin(sk) => {
            let albedo = sk.albedo_at(s.uv);
            let nail = sk.nail_at(s.uv);
            if sk.sss {
                let [i0, i1, i2] = geom.mesh.triangles[s.triangle as usize].map(|i| i as usize);
                let b0 = 1.0 - s.b1 - s.b2;
                let lerp = |v: &[Vec3]| v[i0] * b0 + v[i1] * s.b1 + v[i2] * s.b2;
                sss = Some((lerp(&points.scattered), lerp(&geom.sss_self)));
                (nail, albedo, sk.alpha_at(s.uv))
            } else {
                (1.0, albedo, sk.alpha_at(s.uv))
            }
        }
        _ => (0.0, Vec3::ZERO, 0.0),
    };
    let mut e_here = Vec3::ZERO;
    for light in lights {
        let inc = light.incident(s.position);
        let l = inc.dir;
        let cos = n.dot(l);
        if cos <= 0.0 || inc.irradiance == Vec3::ZERO {
            continue;
        }
        let f = match material {
            Material::Lambert { albedo } => *albedo / PI,
            Material::Ggx { alpha, f0, specular, albedo } => ggx_brdf(*alpha, *f0, *specular, *albedo, n, l, v),
            Material::Skin(sk) => {
                // Lambert part: on the nails (weight = nail) or everywhere when SSS is off.
                Vec3::splat(ggx_specular(skin_alpha, sk.f0, n, l, v)) + lambert_weight * albedo / PI
            }
        };
        if (f == Vec3::ZERO && sss.is_none()) || shadowed(geom, s.position, s.face_normal, l, inc.distance) {
            continue;
        }
        c += f * inc.irradiance * cos;
        e_here += inc.irradiance * cos;
    }
    if let Some((scattered, self_fraction)) = sss {
        c += (1.0 - lambert_weight) * albedo * (scattered + self_fraction * e_here) / PI;
    }
    c
}

/// Renders `lights` from `camera`: [`LitScene::prepare`] then [`LitScene::render`].
pub fn render(geom: &StageGeometry, camera: &Camera, lights: &[Light], spp: u32, seed: u64) -> Rendered {
    LitScene::prepare(geom, lights).render(camera, spp, seed)
}

/// The diffuse albedo of the first hit (skin: the texture at the hit UV), no lighting, and the
/// coverage mask.
pub fn render_unlit_albedo_geometry(geom: &StageGeometry, camera: &Camera, spp: u32, seed: u64) -> Rendered {
    let g = GBuffer::trace(geom, camera, spp, seed);
    let image = g.resolve(|s| geom.objects[s.object as usize].material.albedo_at(s.uv));
    Rendered { image, mask: g.mask() }
}
