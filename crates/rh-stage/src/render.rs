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
    /// The skin's textures at `uv`, looked up once per sample for every light that shades it:
    /// albedo, nail weight and GGX roughness (zero on other materials).
    pub albedo: Vec3,
    pub nail: f32,
    pub alpha: f32,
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
    let uv = u0 * b0 + u1 * hit.b1 + u2 * hit.b2;
    let object = geom.triangle_object[t];
    let (albedo, nail, alpha) = match &geom.objects[object as usize].material {
        Material::Skin(sk) => (sk.albedo_at(uv), sk.nail_at(uv), sk.alpha_at(uv)),
        _ => (Vec3::ZERO, 0.0, 0.0),
    };
    Some(SurfaceSample {
        position: ray.at(hit.t),
        normal,
        face_normal: face,
        view,
        uv,
        triangle: hit.triangle,
        object,
        b1: hit.b1,
        b2: hit.b2,
        albedo,
        nail,
        alpha,
    })
}

/// The shadow segment from `p` (offset off the surface with face normal `ng`) toward the light:
/// its origin and end, or `None` where it is too short to be blocked.
#[inline]
fn shadow_segment(geom: &StageGeometry, p: Vec3, ng: Vec3, dir: Vec3, distance: f32) -> Option<(Vec3, f32)> {
    let side = if ng.dot(dir) >= 0.0 { ng } else { -ng };
    let origin = p + side * geom.ray_eps;
    let t_max = if distance.is_finite() { distance - 2.0 * geom.ray_eps } else { f32::INFINITY };
    (t_max > 0.0).then_some((origin, t_max))
}

/// Whether the segment from `p` toward the light is blocked: one ray through the tree, the plain
/// reference of [`sum_unshadowed`].
#[inline]
fn shadowed(geom: &StageGeometry, p: Vec3, ng: Vec3, dir: Vec3, distance: f32) -> bool {
    shadow_segment(geom, p, ng, dir, distance).is_some_and(|(o, t)| geom.bvh.occluded(&Ray::new(o, dir), 0.0, t))
}

/// Shadow rays per ray stream: enough for the stream to share its nodes among many rays, few
/// enough that a chunk's terms stay in cache.
const STREAM_RAYS: usize = 8192;

/// One light at one point before its shadow test: the direction toward it, its irradiance
/// facing it and `cos` to the shading normal, and what the shadow ray needs (the surface's offset
/// normal, the light's distance).
struct Term {
    dir: Vec3,
    irradiance: Vec3,
    cos: f32,
    normal: Vec3,
    distance: f32,
}

/// For each of `count` items (points or samples), `add` applied to each of its unshadowed terms in
/// the order `terms_of` lists them, from `T::default()`: the shadow rays of all items go through
/// the tree in one ray stream (`TriangleBvh::occluded_segments`), and what a term adds is only
/// computed once it is known to be lit. Equal to testing each term with [`shadowed`] up to the
/// stream's rounding (rays grazing an edge).
fn sum_unshadowed<T: Copy + Default>(
    geom: &StageGeometry,
    positions: impl Fn(usize) -> Vec3,
    count: usize,
    mut terms_of: impl FnMut(usize, &mut Vec<Term>),
    add: impl Fn(&mut T, usize, &Term),
) -> Vec<T> {
    let mut terms: Vec<Term> = Vec::new();
    // Per term: its item and its ray (`u32::MAX`: too short to be blocked).
    let mut owner: Vec<(u32, u32)> = Vec::new();
    let (mut origins, mut dirs, mut ends) = (Vec::new(), Vec::new(), Vec::new());
    for item in 0..count {
        let start = terms.len();
        terms_of(item, &mut terms);
        let p = positions(item);
        for t in &terms[start..] {
            let ray = match shadow_segment(geom, p, t.normal, t.dir, t.distance) {
                Some((o, end)) => {
                    origins.push(o);
                    dirs.push(t.dir);
                    ends.push(end);
                    (origins.len() - 1) as u32
                }
                None => u32::MAX,
            };
            owner.push((item as u32, ray));
        }
    }
    let mut occluded = vec![false; origins.len()];
    geom.bvh.occluded_segments(&origins, &dirs, &ends, &mut occluded);
    let mut sums = vec![T::default(); count];
    for (t, &(item, ray)) in terms.iter().zip(&owner) {
        if ray == u32::MAX || !occluded[ray as usize] {
            add(&mut sums[item as usize], item as usize, t);
        }
    }
    sums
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

/// Each light's irradiance term at point `p` with normal `n` before its shadow test (lights below
/// the horizon left out).
fn point_terms(p: Vec3, n: Vec3, lights: &[Light], out: &mut Vec<Term>) {
    for l in lights {
        let inc = l.incident(p);
        let cos = n.dot(inc.dir);
        if cos > 0.0 && inc.irradiance != Vec3::ZERO {
            out.push(Term { dir: inc.dir, irradiance: inc.irradiance, cos, normal: n, distance: inc.distance });
        }
    }
}

impl ShadedPoints {
    /// Shadow rays at every SSS point, irradiance, then diffusion (see [`crate::sss`]); the rays
    /// of a chunk of points go through the tree as one ray stream.
    pub fn prepare(geom: &StageGeometry, lights: &[Light]) -> ShadedPoints {
        ShadedPoints::prepare_with(geom, lights, true)
    }

    /// The plain twin of [`ShadedPoints::prepare`]: one shadow ray at a time.
    pub fn prepare_reference(geom: &StageGeometry, lights: &[Light]) -> ShadedPoints {
        ShadedPoints::prepare_with(geom, lights, false)
    }

    fn prepare_with(geom: &StageGeometry, lights: &[Light], stream: bool) -> ShadedPoints {
        let n = geom.mesh.positions.len();
        let mut irradiance = vec![Vec3::ZERO; n];
        let mut exitance = vec![Vec3::ZERO; n];
        for (k, sss) in geom.sss.iter().enumerate() {
            let Some(sss) = sss else { continue };
            let range = geom.vertex_ranges[k].clone();
            let (pos, nrm) = (&geom.mesh.positions[range.clone()], &geom.mesh.normals[range.clone()]);
            // Points per ray stream: every light's ray from each point of a chunk.
            let chunk = if stream { (STREAM_RAYS / lights.len().max(1)).max(1) } else { 256 };
            let e: Vec<Vec3> = pos
                .par_chunks(chunk)
                .zip(nrm.par_chunks(chunk))
                .flat_map_iter(|(pos, nrm)| {
                    let terms_of = |i: usize, out: &mut Vec<Term>| point_terms(pos[i], nrm[i], lights, out);
                    if stream {
                        let add = |e: &mut Vec3, _: usize, t: &Term| *e += t.irradiance * t.cos;
                        return sum_unshadowed(geom, |i| pos[i], pos.len(), terms_of, add);
                    }
                    let mut terms = Vec::new();
                    (0..pos.len())
                        .map(|i| {
                            terms.clear();
                            terms_of(i, &mut terms);
                            let lit = terms.iter().filter(|t| !shadowed(geom, pos[i], t.normal, t.dir, t.distance));
                            lit.fold(Vec3::ZERO, |e, t| e + t.irradiance * t.cos)
                        })
                        .collect()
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

    /// Shades precomputed primary hits: the shadow rays of a chunk of pixels (all their samples
    /// and lights) go through the tree as one ray stream. Equal to [`LitScene::shade_reference`] up
    /// to the stream's rounding.
    pub fn shade(&self, gbuffer: &GBuffer) -> RgbImage {
        let spp = gbuffer.spp as usize;
        let pixels = (gbuffer.width * gbuffer.height) as usize;
        // Pixels per stream; at least a few chunks per thread so that the hand's rows spread.
        let per = (STREAM_RAYS / (spp * self.lights.len().max(1)))
            .clamp(1, pixels.div_ceil(4 * rayon::current_num_threads()).max(1));
        let inv = 1.0 / spp as f32;
        let data = gbuffer
            .samples
            .par_chunks(per * spp)
            .flat_map_iter(|chunk| {
                let hits: Vec<&SurfaceSample> = chunk.iter().flatten().collect();
                let shading: Vec<SampleShading> =
                    hits.iter().map(|s| sample_shading(self.geometry, &self.points, s)).collect();
                let terms_of =
                    |i: usize, out: &mut Vec<Term>| light_terms(self.geometry, &shading[i], hits[i], &self.lights, out);
                let add = |a: &mut (Vec3, Vec3), i: usize, t: &Term| {
                    a.0 += brdf(self.geometry, &shading[i], hits[i], t.dir) * t.irradiance * t.cos;
                    a.1 += t.irradiance * t.cos;
                };
                let sums = sum_unshadowed(self.geometry, |i| hits[i].position, hits.len(), terms_of, add);
                let mut radiance = sums.iter().zip(&shading).map(|(&(c, e), sh)| sh.finish(c, e));
                // Box filter per pixel, in sample order (background samples count as zero).
                chunk
                    .chunks(spp)
                    .map(|px| px.iter().flatten().map(|_| radiance.next().unwrap_or_default()).sum::<Vec3>() * inv)
                    .collect::<Vec<Vec3>>()
            })
            .collect();
        RgbImage { width: gbuffer.width, height: gbuffer.height, data }
    }

    /// The plain twin of [`LitScene::shade`]: every sample shaded on its own, one shadow ray at a
    /// time ([`shade_sample`]).
    pub fn shade_reference(&self, gbuffer: &GBuffer) -> RgbImage {
        gbuffer.resolve(|s| shade_sample(self.geometry, &self.points, &self.lights, s))
    }
}

/// The light-independent part of a sample's shading: the skin's albedo, nail weight (Lambert
/// part) and roughness, and the interpolated SSS terms (scattered part, self fraction).
struct SampleShading {
    lambert_weight: f32,
    albedo: Vec3,
    skin_alpha: f32,
    sss: Option<(Vec3, Vec3)>,
}

impl SampleShading {
    /// The sample's radiance from its unshadowed direct terms `c` and their irradiance `e_here`.
    fn finish(&self, mut c: Vec3, e_here: Vec3) -> Vec3 {
        if let Some((scattered, self_fraction)) = self.sss {
            c += (1.0 - self.lambert_weight) * self.albedo * (scattered + self_fraction * e_here) / PI;
        }
        c
    }
}

fn sample_shading(geom: &StageGeometry, points: &ShadedPoints, s: &SurfaceSample) -> SampleShading {
    let (mut sss, mut lambert_weight, mut albedo, mut skin_alpha) = (None, 0.0, Vec3::ZERO, 0.0);
    if let Material::Skin(sk) = &geom.objects[s.object as usize].material {
        (albedo, skin_alpha) = (s.albedo, s.alpha);
        lambert_weight = 1.0;
        if sk.sss {
            let [i0, i1, i2] = geom.mesh.triangles[s.triangle as usize].map(|i| i as usize);
            let b0 = 1.0 - s.b1 - s.b2;
            let lerp = |v: &[Vec3]| v[i0] * b0 + v[i1] * s.b1 + v[i2] * s.b2;
            sss = Some((lerp(&points.scattered), lerp(&geom.sss_self)));
            lambert_weight = s.nail;
        }
    }
    SampleShading { lambert_weight, albedo, skin_alpha, sss }
}

/// The BRDF at sample `s` toward direction `l`.
#[inline]
fn brdf(geom: &StageGeometry, sh: &SampleShading, s: &SurfaceSample, l: Vec3) -> Vec3 {
    let (n, v) = (s.normal, s.view);
    match &geom.objects[s.object as usize].material {
        Material::Lambert { albedo } => *albedo / PI,
        Material::Ggx { alpha, f0, specular, albedo } => ggx_brdf(*alpha, *f0, *specular, *albedo, n, l, v),
        Material::Skin(sk) => {
            // Lambert part: on the nails (weight = nail) or everywhere when SSS is off.
            Vec3::splat(ggx_specular(sh.skin_alpha, sk.f0, n, l, v)) + sh.lambert_weight * sh.albedo / PI
        }
    }
}

/// Each light at sample `s` before its shadow test, in light order; lights below the horizon,
/// and lights that would add nothing (a zero BRDF and no subsurface scattering), are left out.
fn light_terms(geom: &StageGeometry, sh: &SampleShading, s: &SurfaceSample, lights: &[Light], out: &mut Vec<Term>) {
    for light in lights {
        let inc = light.incident(s.position);
        let cos = s.normal.dot(inc.dir);
        if cos <= 0.0 || inc.irradiance == Vec3::ZERO {
            continue;
        }
        // With subsurface scattering every lit light adds its irradiance, whatever the BRDF.
        if sh.sss.is_none() && brdf(geom, sh, s, inc.dir) == Vec3::ZERO {
            continue;
        }
        out.push(Term { dir: inc.dir, irradiance: inc.irradiance, cos, normal: s.face_normal, distance: inc.distance });
    }
}

/// Radiance toward the camera at one sample (see the module doc), one shadow ray at a time.
pub fn shade_sample(geom: &StageGeometry, points: &ShadedPoints, lights: &[Light], s: &SurfaceSample) -> Vec3 {
    let sh = sample_shading(geom, points, s);
    let mut terms = Vec::new();
    light_terms(geom, &sh, s, lights, &mut terms);
    let (mut c, mut e_here) = (Vec3::ZERO, Vec3::ZERO);
    for t in terms {
        if !shadowed(geom, s.position, t.normal, t.dir, t.distance) {
            c += brdf(geom, &sh, s, t.dir) * t.irradiance * t.cos;
            e_here += t.irradiance * t.cos;
        }
    }
    sh.finish(c, e_here)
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
