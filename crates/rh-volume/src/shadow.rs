//! Deep shadow maps (`docs/ARCHITECTURE.md`, "Deep shadows"): the transmittance T of every voxel from one light, by marching
//! the same frozen-opacity volume from the light.
//!
//! Rays: for a point light, a virtual pinhole camera at the light looking at the centre of the
//! boxes' bounding sphere (centred on the mean box centre), its field of view just covering that
//! sphere, `resolution²` rays; for a directional light, `resolution²` parallel rays along
//! `−direction` on a square lattice spanning the sphere's diameter. The lattice's orientation is
//! taken from the primitives (towards the first box centre off the axis), so rotating the whole
//! scene rotates the rays with it and the features are exactly equivariant.
//!
//! Each ray is marched with MVP's marcher (stopping at A = 1 − 10⁻⁴, as the camera rays do) and
//! keeps its opacity profile `A(t)`: the accumulated opacity before and after every lattice sample
//! that adds opacity, linear across the sample's step `[t − dt/2, t + dt/2]`, constant between
//! such samples and after the last one: a deep shadow map in the sense of Lokovic & Veach. Each
//! voxel then *gathers*: its lookup point `q` is projected into the ray lattice and
//! `T = Σ_r b_r (1 − A_r(t_q))` over the 4 nearest rays (bilinear weights `b_r`, `t_q` the depth
//! of `q` along the rays); rays outside the lattice count as unobstructed (1 − A = 1).
//!
//! The lookup point is the voxel's closest surface point moved along the surface normal by a
//! slope-scaled bias (the normal-offset bias of shadow mapping): with `x` the voxel centre, `d` its
//! signed distance, `n` the unit gradient of the voxels' signed distances (central differences in
//! the box) and `l` the direction to the light, `q = x − d·n + (0.2 + clamp(16·(n·l), −2, 1))·dt·n`,
//! dt the marching step (half a median normal voxel spacing). So every voxel reads the shadow of
//! *its surface point*, up to 1.2 steps outside the volume's opaque shell where the surface faces
//! the light and up to 1.8 steps inside it where it faces away. Why: the shadow map resolves about
//! one ray spacing (1.6–2.4 mm on the hand scenes at the cpu preset), while a point on the dark
//! side within |n·l| ≲ 0.3 of the terminator projects within half a millimetre of its own
//! silhouette; and a voxel centre a voxel off the surface sees around a finger where its surface
//! point does not.
//!
//! This replaces the splatting of the paper's code (Goliath's): every sample adding
//! `(1 − A)·w` and `w` into its 8 trilinear corner voxels, `T = Σw(1 − A)/(Σw + ε)`, unreached
//! voxels shadowed. Against the light stage's shadow rays from the surface points of surface voxels
//! (`apps/rhands/tests/alignment.rs`, cpu preset) splatting agreed on 91.9 % / 90.3 % (one hand,
//! point / directional light) and 84.7 % / 86.1 % (two hands); this gathering agrees on 96.7 % /
//! 95.8 % and 96.5 % / 96.9 % (paper preset: 99.0 / 98.6 and 98.3 / 98.5 %, was 95.9 / 94.4 and
//! 89.6 / 90.1 %). The splat's footprint reached a voxel across the shell, and its few samples per
//! voxel left the terminator and cast-shadow edges noisy.
//!
//! A point light among the primitives (inside their bounding sphere: a near-field light by the
//! fingers) marches `resolution²` rays over the whole sphere of directions instead, on a lat-long
//! lattice whose azimuth wraps around (see `omni_lattice`).
//!
//! Voxels with no surface within the signed-distance query radius (NaN distance) look up their
//! own centre. No gradients.

use glam::Vec3;
use rayon::prelude::*;
use rh_core::{Camera, Ray};
use rh_light::Light;

use crate::march::{Marcher, PrimSample, Scratch};
use crate::{PrimitiveGrid, Result, SlabLayout, VolumeError};

/// Normal offset of the lookup point above the surface, in marching steps (0.2, i.e. a tenth of a
/// median normal voxel spacing: about where the volume turns opaque at normal incidence).
pub const NORMAL_BIAS_STEPS: f32 = 0.2;
/// Slope of the bias in `n·l`, in marching steps (16).
pub const SLOPE_BIAS_STEPS: f32 = 16.0;
/// Bound on the slope-scaled part of the bias into the surface (facing away from the light), in
/// marching steps (2).
pub const MAX_SLOPE_BIAS_IN_STEPS: f32 = 2.0;
/// Bound on the slope-scaled part of the bias out of the surface (facing the light), in marching
/// steps (1): smaller than inwards, since where fingers touch a longer push reaches into the
/// neighbour's shell.
pub const MAX_SLOPE_BIAS_OUT_STEPS: f32 = 1.0;

/// Per-voxel transmittance from one light.
#[derive(Clone, Debug, PartialEq)]
pub struct DeepShadow {
    pub layout: SlabLayout,
    /// T per voxel in slab layout `[S][H][W]` (spatial voxel index; 0 in invalid slots).
    pub transmittance: Vec<f32>,
}

/// One lattice sample of a ray's opacity profile: `t`, A before and A after it.
type ProfileSample = (f32, f32, f32);

/// A world point in the ray lattice: continuous lattice coordinates `(a, b)` (ray `b·res + a` at
/// integers) and the depth along the rays.
type LatticePoint = (f32, f32, f32);

/// The ray lattice: ray `i`, and the projection of a world point into the lattice (`None` behind
/// a point light).
struct Lattice {
    ray: Box<dyn Fn(usize) -> Ray + Sync>,
    project: Box<dyn Fn(Vec3) -> Option<LatticePoint> + Sync>,
    /// Whether the lattice's first coordinate wraps around (the lat-long lattice of a point light
    /// among the primitives).
    wrap: bool,
}

/// What every voxel's lookup point is made of, apart from the light: its closest surface point
/// `x − d·n` and the unit normal `n` there, or its own centre where it has no normal (no
/// distance, or a flat one). The same for every light of a pose, so a caller that computes many
/// shadows of one grid builds it once ([`DeepShadow::compute_with`]).
pub struct ShadowPoints {
    /// Per voxel, in the grid's order `[k][z][y][x]`: the surface point (or the centre) and the
    /// normal.
    points: Vec<(Vec3, Option<Vec3>)>,
}

impl ShadowPoints {
    pub fn new(grid: &PrimitiveGrid) -> ShadowPoints {
        let s3 = grid.s().pow(3);
        let points = (0..grid.len() * s3)
            .into_par_iter()
            .map(|i| {
                let (k, l) = (i / s3, i % s3);
                let x = grid.voxel_position(k, l);
                let d = grid.voxel_sdf[k * s3 + l];
                match sdf_normal(grid, k, l).filter(|_| d.is_finite()) {
                    Some(n) => (x - d * n, Some(n)),
                    None => (x, None),
                }
            })
            .collect();
        ShadowPoints { points }
    }

    /// The lookup point of voxel `i` (grid order) for `light`: [`lookup_point`]'s expressions,
    /// in its order, so the same bits.
    pub fn lookup(&self, grid: &PrimitiveGrid, light: &Light, i: usize) -> Vec3 {
        let (surface, n) = self.points[i];
        let Some(n) = n else { return surface };
        let nl = n.dot(light.incident(surface).dir);
        let slope = (SLOPE_BIAS_STEPS * nl).clamp(-MAX_SLOPE_BIAS_IN_STEPS, MAX_SLOPE_BIAS_OUT_STEPS);
        surface + n * ((NORMAL_BIAS_STEPS + slope) * grid.step)
    }
}

impl DeepShadow {
    /// Marches `resolution²` rays from `light` and gathers every voxel's transmittance.
    pub fn compute(marcher: &Marcher, light: &Light, resolution: usize) -> Result<DeepShadow> {
        DeepShadow::compute_with(marcher, &ShadowPoints::new(marcher.grid), light, resolution)
    }

    /// [`DeepShadow::compute`] with the grid's lookup geometry already built (`points` must be
    /// [`ShadowPoints::new`] of `marcher`'s grid).
    pub fn compute_with(
        marcher: &Marcher,
        points: &ShadowPoints,
        light: &Light,
        resolution: usize,
    ) -> Result<DeepShadow> {
        let grid = marcher.grid;
        if points.points.len() != grid.len() * grid.s().pow(3) {
            return Err(VolumeError::invalid("deep shadow points", "built for another grid"));
        }
        if resolution == 0 {
            return Err(VolumeError::invalid("deep shadow resolution", "must be ≥ 1"));
        }
        let lattice = lattice(grid, light, resolution)?;
        let dt = grid.step;
        // Every ray's opacity profile, in lattice order.
        let profiles: Vec<Vec<ProfileSample>> = (0..resolution * resolution)
            .into_par_iter()
            // Jobs of one lattice row: the rays through the hand cost far more than those past
            // it, and rayon splits a job further only when it is stolen.
            .with_max_len(resolution)
            .map_init(Scratch::default, |scratch, i| {
                let ray = (lattice.ray)(i);
                let mut profile = Vec::new();
                marcher.march(&ray, 0.0, f32::INFINITY, scratch, |st| {
                    // Samples that add no opacity (outside the shell) leave A constant, as empty
                    // space does: they need no entry.
                    // (The marcher visits only samples inside at least one box: `samples` is never
                    // empty.)
                    if st.contrib > 0.0 {
                        let t = sample_t(grid, &st.samples[0], &ray, dt);
                        profile.push((t, st.a_before, st.a_before + st.contrib));
                    }
                });
                profile
            })
            .collect();
        let s3 = grid.s().pow(3);
        let per_voxel: Vec<f32> = (0..grid.len() * s3)
            .into_par_iter()
            .map(|i| {
                let q = points.lookup(grid, light, i);
                let Some((fa, fb, t)) = (lattice.project)(q) else { return 1.0 };
                let (a0, b0) = (fa.floor(), fb.floor());
                let (wa, wb) = (fa - a0, fb - b0);
                let mut tr = 0.0;
                for (da, db, w) in
                    [(0, 0, (1.0 - wa) * (1.0 - wb)), (1, 0, wa * (1.0 - wb)), (0, 1, (1.0 - wa) * wb), (1, 1, wa * wb)]
                {
                    let (mut ia, ib) = (a0 as i64 + da, b0 as i64 + db);
                    if lattice.wrap {
                        ia = ia.rem_euclid(resolution as i64);
                    }
                    let inside = (0..resolution as i64).contains(&ia) && (0..resolution as i64).contains(&ib);
                    let a =
                        if inside { opacity_at(&profiles[ib as usize * resolution + ia as usize], t, dt) } else { 0.0 };
                    tr += w * (1.0 - a);
                }
                tr.clamp(0.0, 1.0)
            })
            .collect();
        let mut transmittance = vec![0.0f32; grid.layout.voxels()];
        for (i, tr) in per_voxel.into_iter().enumerate() {
            transmittance[grid.slab_voxel(i / s3, i % s3)] = tr;
        }
        Ok(DeepShadow { layout: grid.layout, transmittance })
    }

    /// T of voxel `l` of primitive `k`.
    pub fn at(&self, grid: &PrimitiveGrid, k: usize, l: usize) -> f32 {
        self.transmittance[grid.slab_voxel(k, l)]
    }
}

/// The rays and their projection, oriented by the primitives (see the module docs).
fn lattice(grid: &PrimitiveGrid, light: &Light, resolution: usize) -> Result<Lattice> {
    // A bounding sphere and a ray-lattice orientation that rotate with the primitives, so that
    // rotating the whole scene rotates the rays with it.
    let centre = grid.primitives.iter().map(|p| p.center).sum::<Vec3>() / grid.len() as f32;
    let radius =
        grid.primitives.iter().map(|p| (p.center - centre).length() + p.half_size.length()).fold(0.0, f32::max) + 1e-4;
    let lattice_up = |fwd: Vec3| {
        grid.primitives
            .iter()
            .map(|p| p.center - centre)
            .map(|d| d - fwd * fwd.dot(d))
            .find(|d| d.length() > 1e-3 * radius)
            .map_or_else(|| fwd.any_orthonormal_vector(), |d| d.normalize())
    };
    Ok(match light {
        Light::Point(p) => {
            let dist = (p.position - centre).length();
            if !dist.is_finite() {
                return Err(VolumeError::invalid("light.position", format!("{} is not finite", p.position)));
            }
            if dist <= radius * 1.01 {
                return Ok(omni_lattice(p.position, centre, &lattice_up, resolution));
            }
            let fov = (2.0 * (radius / dist).asin().to_degrees() * 1.02).min(170.0);
            let fwd = (centre - p.position).normalize();
            let cam = Camera::look_at(p.position, centre, lattice_up(fwd), fov, resolution as u32, resolution as u32)?;
            let origin = p.position;
            Lattice {
                ray: Box::new(move |i| cam.ray((i % resolution) as f32 + 0.5, (i / resolution) as f32 + 0.5)),
                // The rays have unit directions from the light: depth is the distance to it.
                project: Box::new(move |q| cam.project(q).map(|uv| (uv.x - 0.5, uv.y - 0.5, (q - origin).length()))),
                wrap: false,
            }
        }
        Light::Directional(d) => {
            let toward = d.direction.normalize();
            let u = lattice_up(toward);
            let v = toward.cross(u);
            let spacing = 2.0 * radius / resolution as f32;
            let origin = centre + toward * (radius + 0.01) - (u + v) * radius;
            Lattice {
                ray: Box::new(move |i| {
                    let (a, b) = ((i % resolution) as f32 + 0.5, (i / resolution) as f32 + 0.5);
                    Ray::new(origin + u * (a * spacing) + v * (b * spacing), -toward)
                }),
                project: Box::new(move |q| {
                    let r = q - origin;
                    Some((r.dot(u) / spacing - 0.5, r.dot(v) / spacing - 0.5, -r.dot(toward)))
                }),
                wrap: false,
            }
        }
    })
}

/// The lattice of a near-field point light among the primitives (inside their bounding sphere,
/// e.g. a light by the fingers): `resolution²` rays from the light over the whole sphere of
/// directions on a lat-long grid (rh-light's convention, in a frame whose pole points at the
/// primitives' centre and whose seam is oriented by the primitives, so the rays rotate with the
/// scene); the azimuth wraps around.
fn omni_lattice(origin: Vec3, centre: Vec3, lattice_up: &dyn Fn(Vec3) -> Vec3, resolution: usize) -> Lattice {
    let fwd = (centre - origin).normalize_or(Vec3::Z);
    let up = lattice_up(fwd);
    // Frame: map-local +Y (the pole) = toward the centre, map-local −Z = `up`.
    let (y, z) = (fwd, -up);
    let x = y.cross(z);
    let to_world = glam::Mat3::from_cols(x, y, z);
    let to_local = to_world.transpose();
    let res = resolution as f32;
    Lattice {
        ray: Box::new(move |i| {
            let uv = glam::Vec2::new(((i % resolution) as f32 + 0.5) / res, ((i / resolution) as f32 + 0.5) / res);
            Ray::new(origin, (to_world * rh_light::envmap::uv_to_direction(uv)).normalize())
        }),
        project: Box::new(move |q| {
            let r = q - origin;
            let dist = r.length();
            if dist <= 0.0 {
                return None;
            }
            let uv = rh_light::envmap::direction_to_uv(to_local * (r / dist));
            Some((uv.x * res - 0.5, uv.y * res - 0.5, dist))
        }),
        wrap: true,
    }
}

/// The ray parameter of a march sample, from its trilinear corners and weights in its first
/// primitive (the marcher reports no `t`): the weights with a corner offset of 1 along an axis sum
/// to the fractional index along it. Rounded to the marcher's lattice `t = k·dt`.
fn sample_t(grid: &PrimitiveGrid, ps: &PrimSample, ray: &Ray, dt: f32) -> f32 {
    let s = grid.s();
    let c0 = ps.corners[0] as usize;
    let w = &ps.weights;
    let f = Vec3::new(
        (c0 % s) as f32 + w[1] + w[3] + w[5] + w[7],
        ((c0 / s) % s) as f32 + w[2] + w[3] + w[6] + w[7],
        (c0 / (s * s)) as f32 + w[4] + w[5] + w[6] + w[7],
    );
    let y = f * (2.0 / (s - 1) as f32) - Vec3::ONE;
    let x = grid.primitives[ps.k as usize].world(y);
    ((x - ray.origin).dot(ray.dir) / dt).round() * dt
}

/// Accumulated opacity of a ray's profile at depth `t` (0 before the first sample).
fn opacity_at(profile: &[ProfileSample], t: f32, dt: f32) -> f32 {
    let j = profile.partition_point(|s| s.0 + 0.5 * dt <= t);
    match profile.get(j) {
        None => profile.last().map_or(0.0, |s| s.2),
        Some(&(ts, before, after)) if t >= ts - 0.5 * dt => {
            before + (after - before) * ((t - (ts - 0.5 * dt)) / dt).clamp(0.0, 1.0)
        }
        // In empty space before sample j: what the previous sample left.
        Some(_) => j.checked_sub(1).map_or(0.0, |p| profile[p].2),
    }
}

/// The point voxel `l` of primitive `k` reads its transmittance at (see the module docs): the
/// plain form of [`ShadowPoints::lookup`], which tests hold it to.
pub fn lookup_point(grid: &PrimitiveGrid, light: &Light, k: usize, l: usize) -> Vec3 {
    let x = grid.voxel_position(k, l);
    let d = grid.voxel_sdf[k * grid.s().pow(3) + l];
    let Some(n) = sdf_normal(grid, k, l).filter(|_| d.is_finite()) else { return x };
    let surface = x - d * n;
    let nl = n.dot(light.incident(surface).dir);
    let slope = (SLOPE_BIAS_STEPS * nl).clamp(-MAX_SLOPE_BIAS_IN_STEPS, MAX_SLOPE_BIAS_OUT_STEPS);
    surface + n * ((NORMAL_BIAS_STEPS + slope) * grid.step)
}

/// Unit world gradient of the voxels' signed distance at voxel `l` of primitive `k` (central
/// differences, one-sided at the box faces), `None` where a neighbour has no distance.
fn sdf_normal(grid: &PrimitiveGrid, k: usize, l: usize) -> Option<Vec3> {
    let s = grid.s();
    let p = &grid.primitives[k];
    let sdf = &grid.voxel_sdf[k * s.pow(3)..(k + 1) * s.pow(3)];
    let delta = 2.0 * p.half_size / (s - 1) as f32;
    let c = [l % s, (l / s) % s, l / (s * s)];
    let stride = [1, s, s * s];
    let mut g = Vec3::ZERO;
    for a in 0..3 {
        let lo = c[a].saturating_sub(1);
        let hi = (c[a] + 1).min(s - 1);
        let base = l - c[a] * stride[a];
        g[a] = (sdf[base + hi * stride[a]] - sdf[base + lo * stride[a]]) / ((hi - lo) as f32 * delta[a]);
    }
    (g.is_finite() && g.length() > 1e-6).then(|| p.rotation * g.normalize())
}
