//! Traced pixel visibility: for one camera, the fraction of each pixel's surface that a light
//! reaches, traced against the posed meshes (`docs/ARCHITECTURE.md`, "The teacher", traced
//! visibility).
//!
//! Each pixel is cut into `sub × sub` strata and a camera ray through each stratum's centre finds
//! its first hit on the meshes ([`PixelHits::trace`]; it depends on pose and camera only, so it is
//! shared by every light). Per light, a shadow ray from each hit (offset off the surface by a
//! small fraction of the meshes' size, on the light's side of the face) toward the light decides
//! whether that sample is lit; a hit whose face turns away from the light is not. A pixel's
//! visibility is the lit share of its hits, and 1 where no stratum hits (so the volume's own
//! silhouette keeps its colour). This is what the light stage's shadow rays see, sample for
//! sample, at the pixel's resolution rather than the slab's.

use glam::{Vec2, Vec3};
use rayon::prelude::*;
use rh_core::bvh::TriangleBvh;
use rh_core::{Camera, Ray};
use rh_light::Light;

use crate::{Result, VolumeError};

/// Strata per pixel side of the traced visibility.
pub const DEFAULT_SUBSAMPLES: u32 = 4;

/// Offset of a shadow ray's origin off the surface, as a fraction of the meshes' bounding-box
/// diagonal (the light stage's rule).
const RAY_EPS: f32 = 2e-5;

/// The first hits of one camera's stratified pixel rays on the meshes.
pub struct PixelHits {
    pub width: u32,
    pub height: u32,
    /// Strata per pixel side.
    pub sub: u32,
    /// Per pixel, the range of its hits in `points` / `normals`: `start[p]..start[p + 1]`.
    start: Vec<u32>,
    points: Vec<Vec3>,
    /// Unit face normals, turned toward the camera.
    normals: Vec<Vec3>,
    eps: f32,
}

impl PixelHits {
    /// Traces `sub × sub` rays per pixel of `camera` against `bvh`.
    pub fn trace(bvh: &TriangleBvh, camera: &Camera, sub: u32) -> Result<PixelHits> {
        if sub == 0 {
            return Err(VolumeError::invalid("pixel visibility", "needs at least one ray per pixel side"));
        }
        let (w, h) = (camera.width, camera.height);
        let offsets: Vec<Vec2> = crate::plan::strata(sub).into_iter().map(Vec2::from).collect();
        let rows: Vec<Vec<(u32, Vec3, Vec3)>> = (0..h)
            .into_par_iter()
            .map(|y| {
                let mut row = Vec::new();
                for x in 0..w {
                    for o in &offsets {
                        let ray = camera.ray(x as f32 + o.x, y as f32 + o.y);
                        let Some((hit, n)) = bvh.intersect_with_normal(&ray, 0.0, f32::INFINITY) else { continue };
                        let mut n = n.normalize_or(Vec3::Z);
                        if n.dot(ray.dir) > 0.0 {
                            n = -n;
                        }
                        row.push((x, ray.at(hit.t), n));
                    }
                }
                row
            })
            .collect();
        let mut start = Vec::with_capacity((w * h) as usize + 1);
        let total: usize = rows.iter().map(Vec::len).sum();
        let (mut points, mut normals) = (Vec::with_capacity(total), Vec::with_capacity(total));
        for row in &rows {
            let mut it = row.iter().peekable();
            for x in 0..w {
                start.push(points.len() as u32);
                while let Some(&&(_, p, n)) = it.peek().filter(|e| e.0 == x) {
                    points.push(p);
                    normals.push(n);
                    it.next();
                }
            }
        }
        start.push(points.len() as u32);
        let diag = bvh.bounds().max - bvh.bounds().min;
        let diag = diag.length();
        let eps = if diag.is_finite() { (diag * RAY_EPS).max(1e-7) } else { 1e-5 };
        Ok(PixelHits { width: w, height: h, sub, start, points, normals, eps })
    }

    /// Hits stored (at most `sub²` per pixel).
    pub fn hit_count(&self) -> usize {
        self.points.len()
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        self.start.len() * 4 + self.points.len() * 24
    }

    /// The shadow ray of hit `i` toward `light`: origin, direction and length, or `None` where
    /// the face turns away from the light (or the light sits on the surface).
    fn shadow_ray(&self, i: usize, light: &Light) -> Option<(Vec3, Vec3, f32)> {
        let (p, n) = (self.points[i], self.normals[i]);
        let inc = light.incident(p);
        if n.dot(inc.dir) <= 0.0 || inc.distance <= 0.0 {
            return None;
        }
        let t_max = if inc.distance.is_finite() { inc.distance - 2.0 * self.eps } else { f32::INFINITY };
        (t_max > 0.0).then_some((p + n * self.eps, inc.dir, t_max))
    }

    /// Per pixel (row-major), the lit share of its hits toward `light` through `bvh` (the tree
    /// the hits were traced in), 1 where no ray hit. The shadow rays go through the tree as one
    /// ray stream ([`TriangleBvh::occluded_segments`]); equal to
    /// [`PixelHits::visibility_reference`] up to rays that graze a triangle's edge.
    pub fn visibility(&self, bvh: &TriangleBvh, light: &Light) -> Vec<f32> {
        let n = self.points.len();
        let chunk = n.div_ceil(2 * rayon::current_num_threads()).max(1024);
        let starts: Vec<usize> = (0..n).step_by(chunk).collect();
        let parts: Vec<Vec<bool>> = starts
            .par_iter()
            .with_max_len(1)
            .map(|&first| {
                let ids = first..(first + chunk).min(n);
                let rays: Vec<(usize, (Vec3, Vec3, f32))> =
                    ids.clone().filter_map(|i| self.shadow_ray(i, light).map(|r| (i, r))).collect();
                let origins: Vec<Vec3> = rays.iter().map(|r| r.1.0).collect();
                let dirs: Vec<Vec3> = rays.iter().map(|r| r.1.1).collect();
                let ends: Vec<f32> = rays.iter().map(|r| r.1.2).collect();
                let mut occluded = vec![false; rays.len()];
                bvh.occluded_segments(&origins, &dirs, &ends, &mut occluded);
                let mut lit = vec![false; ids.len()];
                for ((i, _), o) in rays.iter().zip(occluded) {
                    lit[i - first] = !o;
                }
                lit
            })
            .collect();
        let lit = parts.concat();
        self.resolve(|i| lit[i])
    }

    /// The plain reference of [`PixelHits::visibility`]: one ray per hit through
    /// [`TriangleBvh::occluded`].
    pub fn visibility_reference(&self, bvh: &TriangleBvh, light: &Light) -> Vec<f32> {
        self.resolve(|i| self.shadow_ray(i, light).is_some_and(|(o, d, t)| !bvh.occluded(&Ray::new(o, d), 0.0, t)))
    }

    fn resolve(&self, lit: impl Fn(usize) -> bool) -> Vec<f32> {
        self.start
            .windows(2)
            .map(|r| {
                let (a, b) = (r[0] as usize, r[1] as usize);
                if a == b { 1.0 } else { (a..b).filter(|&i| lit(i)).count() as f32 / (b - a) as f32 }
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rh_core::TriMesh;
    use rh_hand::{HandModel, RootTransform, Side, random_pose};
    use rh_light::{DirectionalLight, PointLight};

    fn scene(seed: u64) -> (TriMesh, TriangleBvh, Camera) {
        let model = HandModel::load("procedural", Side::Right).unwrap();
        let mesh = model.pose(&random_pose(seed), &RootTransform::default());
        let bvh = TriangleBvh::new(&mesh);
        let camera =
            rh_core::Framing::fit(Vec3::new(0.3, 0.4, 1.0).normalize(), 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
                .and_then(|f| f.camera(48, 40))
                .unwrap();
        (mesh, bvh, camera)
    }

    /// The ray stream gives the plain per-ray visibility (to a few grazing rays), for a
    /// directional and a point light; the hand casts shadows on itself, so both lit and shadowed
    /// pixels are present.
    #[test]
    fn the_streamed_visibility_is_the_per_ray_one() {
        let (mesh, bvh, camera) = scene(5);
        let hits = PixelHits::trace(&bvh, &camera, 3).unwrap();
        assert!(hits.hit_count() > 40 * 48 * 9 / 8, "the hand fills the image: {}", hits.hit_count());
        let centre = mesh.positions.iter().copied().sum::<Vec3>() / mesh.positions.len() as f32;
        let lights = [
            Light::Directional(DirectionalLight::new(Vec3::new(-0.6, 0.7, 0.3), Vec3::ONE).unwrap()),
            Light::Point(PointLight::new(centre + Vec3::new(0.2, -0.1, 0.3), Vec3::ONE).unwrap()),
        ];
        for light in &lights {
            let fast = hits.visibility(&bvh, light);
            let slow = hits.visibility_reference(&bvh, light);
            assert_eq!(fast.len(), 48 * 40);
            let differ = fast.iter().zip(&slow).filter(|(a, b)| a != b).count();
            assert!(differ <= 4, "{differ} pixels differ");
            let covered: Vec<f32> =
                hits.start.windows(2).zip(&fast).filter(|(r, _)| r[1] > r[0]).map(|(_, v)| *v).collect();
            assert!(covered.contains(&0.0) && covered.contains(&1.0), "lit and shadowed");
        }
    }

    /// The light from behind the camera reaches every hit that faces it unless the hand shadows
    /// it; a light from the far side reaches none of the hits the camera sees head-on; pixels
    /// without a hit read 1.
    #[test]
    fn visibility_follows_the_geometry() {
        let (_, bvh, camera) = scene(6);
        let hits = PixelHits::trace(&bvh, &camera, 2).unwrap();
        let toward_camera = (camera.origin() - bvh.bounds().min.lerp(bvh.bounds().max, 0.5)).normalize();
        let front = Light::Directional(DirectionalLight::new(toward_camera, Vec3::ONE).unwrap());
        let back = Light::Directional(DirectionalLight::new(-toward_camera, Vec3::ONE).unwrap());
        let (vf, vb) = (hits.visibility(&bvh, &front), hits.visibility(&bvh, &back));
        let covered = |p: usize| hits.start[p + 1] > hits.start[p];
        let n = vf.len();
        let cov = (0..n).filter(|&p| covered(p)).count();
        // Seen from the light's side, almost all of what the camera sees is lit.
        let lit_front = (0..n).filter(|&p| covered(p)).map(|p| vf[p]).sum::<f32>() / cov as f32;
        let lit_back = (0..n).filter(|&p| covered(p)).map(|p| vb[p]).sum::<f32>() / cov as f32;
        assert!(lit_front > 0.9, "front {lit_front}");
        assert!(lit_back < 0.1, "back {lit_back}");
        assert!((0..n).filter(|&p| !covered(p)).all(|p| vf[p] == 1.0 && vb[p] == 1.0));
        assert!(PixelHits::trace(&bvh, &camera, 0).is_err());
    }
}
