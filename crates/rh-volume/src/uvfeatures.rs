//! The student's UV-space lighting features (`docs/ARCHITECTURE.md`, "The student"): for a set of directional lights (an
//! environment map's), per UV texel of each hand at the student resolution,
//! - diffuse (3): `Σ_l V_l · max(0, n·ω_l) · E_l / Σ_l E_l`;
//! - three Phong lobes p = 1, 16, 32 (3 × 3): `Σ_l V_l · max(0, r·ω_l)^p · E_l / Σ_l E_l`, `r` the
//!   view direction (toward the camera) reflected about `n`;
//!
//! per RGB channel, `E_l` the light's irradiance, `ω_l` its direction (toward the light). `V_l` is
//! 1 when a ray from the texel's surface point, offset along the normal, toward the light misses
//! the meshes (rh-core's triangle BVH), and 0 for lights below the surface's horizon
//! (`n·ω ≤ 0`, no ray traced) and for texels buried inside another part of closed meshes (an
//! interpenetrating finger: every ray from there hits the part around it).
//!
//! Output `[12][res][hands·res]`, channels `[diffuse RGB | p1 RGB | p16 RGB | p32 RGB]`, hand h
//! in columns `h·res ..`; texel `(x, y)` has UV centre `((x + ½)/res, (y + ½)/res)` (v down).
//! Texels no chart covers (within half a texel) are zero. Visibility depends only on the pose and
//! the light directions, so it is computed separately ([`StudentUv::visibility`]) and can be
//! reused across cameras.

use glam::{Vec2, Vec3};
use rayon::prelude::*;
use rh_core::bvh::TriangleBvh;
use rh_core::{Ray, TriMesh};
use rh_light::DirectionalLight;

use crate::uvmap::{UvLocator, surface_point};
use crate::{Result, VolumeError};

/// Feature channels: diffuse 3 + 3 Phong lobes × 3.
pub const STUDENT_CHANNELS: usize = 12;
/// The Phong exponents.
pub const PHONG_EXPONENTS: [i32; 3] = [1, 16, 32];
/// Default offset of visibility ray origins along the normal (metres).
pub const DEFAULT_OFFSET: f32 = 5e-4;

/// Texel surface points of a posed scene and a BVH of its meshes.
pub struct StudentUv {
    pub res: usize,
    pub hands: usize,
    /// Per texel (`(h·res + y)·res + x`): surface point and unit normal, if covered.
    pub points: Vec<Option<(Vec3, Vec3)>>,
    offset: f32,
    bvh: TriangleBvh,
    /// Per texel: buried inside another part of closed meshes (see [`StudentUv::visibility`]).
    buried: Vec<bool>,
}

/// Per (texel, light) visibility bits, texel-major.
pub struct Visibility {
    pub lights: usize,
    words: usize,
    bits: Vec<u64>,
}

impl Visibility {
    pub fn get(&self, texel: usize, light: usize) -> bool {
        self.bits[texel * self.words + light / 64] >> (light % 64) & 1 == 1
    }

    /// The visibility of lights `from[i]` of this set, as lights `i`: the same texels toward a
    /// reordering (or a selection) of the directions, without tracing them again. Fails when an
    /// index is out of range.
    pub fn remapped(&self, from: &[usize]) -> Result<Visibility> {
        if let Some(&bad) = from.iter().find(|&&j| j >= self.lights) {
            return Err(VolumeError::invalid("visibility", format!("light {bad} of {}", self.lights)));
        }
        let words = from.len().div_ceil(64).max(1);
        let texels = self.bits.len() / self.words;
        let mut bits = vec![0u64; texels * words];
        for (t, out) in bits.chunks_exact_mut(words).enumerate() {
            for (i, &j) in from.iter().enumerate() {
                out[i / 64] |= (self.bits[t * self.words + j / 64] >> (j % 64) & 1) << (i % 64);
            }
        }
        Ok(Visibility { lights: from.len(), words, bits })
    }
}

/// Where each texel centre of a mesh's atlas lies on the mesh, at `res × res` (texel
/// `y·res + x`): its triangle and barycentrics, or `None` where no chart covers it within half a
/// texel. It depends only on the atlas (UVs and UV triangles), not on the pose.
#[derive(Clone, Debug)]
pub struct TexelAnchors {
    pub res: usize,
    anchors: Vec<Option<(u32, [f32; 3])>>,
    /// Triangles of the mesh it was located on.
    triangles: usize,
}

impl TexelAnchors {
    /// Locates every texel centre of `mesh`'s atlas; fails when the mesh has no UV atlas or is
    /// invalid, or when `res` is 0.
    pub fn new(mesh: &TriMesh, res: usize) -> Result<TexelAnchors> {
        if res == 0 {
            return Err(VolumeError::invalid("student UV", "needs res ≥ 1"));
        }
        let loc = UvLocator::new(mesh)?;
        let anchors = (0..res * res)
            .into_par_iter()
            .map(|t| {
                let uv = Vec2::new(((t % res) as f32 + 0.5) / res as f32, ((t / res) as f32 + 0.5) / res as f32);
                loc.locate(mesh, uv, 0.5 / res as f32).map(|sp| (sp.triangle, sp.bary))
            })
            .collect();
        Ok(TexelAnchors { res, anchors, triangles: mesh.triangles.len() })
    }
}

impl StudentUv {
    /// Locates every texel centre of every hand's atlas at `res × res` and builds the BVH.
    pub fn new(meshes: &[&TriMesh], res: usize, offset: f32) -> Result<StudentUv> {
        let mut all = TriMesh::default();
        meshes.iter().for_each(|m| all.append(m));
        let mut bvh = TriangleBvh::new(&all);
        bvh.set_closed(meshes.iter().all(|m| m.bounds_solids()));
        StudentUv::with_bvh(meshes, res, offset, bvh)
    }

    /// As [`StudentUv::new`] with a BVH already over the meshes' triangles in order (e.g. a bind
    /// pose's tree refitted to the posed meshes, [`TriangleBvh::refit`]).
    pub fn with_bvh(meshes: &[&TriMesh], res: usize, offset: f32, bvh: TriangleBvh) -> Result<StudentUv> {
        if res == 0 || meshes.is_empty() {
            return Err(VolumeError::invalid("student UV", "needs res ≥ 1 and at least one mesh"));
        }
        let anchors = meshes
            .iter()
            .enumerate()
            .map(|(h, m)| {
                TexelAnchors::new(m, res).map_err(|e| VolumeError::invalid(format!("meshes[{h}]"), e.to_string()))
            })
            .collect::<Result<Vec<_>>>()?;
        StudentUv::with_anchors(meshes, &anchors.iter().collect::<Vec<_>>(), offset, bvh)
    }

    /// As [`StudentUv::with_bvh`] with each mesh's texels already located in its atlas
    /// (`anchors[h]`, found once per hand model: the atlas does not move with the pose). The
    /// same points as locating them again, bit for bit.
    pub fn with_anchors(
        meshes: &[&TriMesh],
        anchors: &[&TexelAnchors],
        offset: f32,
        bvh: TriangleBvh,
    ) -> Result<StudentUv> {
        let Some(res) = anchors.first().map(|a| a.res) else {
            return Err(VolumeError::invalid("student UV", "needs at least one mesh"));
        };
        if anchors.len() != meshes.len() || anchors.iter().any(|a| a.res != res) || res == 0 {
            return Err(VolumeError::invalid("student UV", "needs one texel map of one resolution ≥ 1 per mesh"));
        }
        let triangles: usize = meshes.iter().map(|m| m.triangles.len()).sum();
        if bvh.triangle_count() != triangles {
            return Err(VolumeError::invalid(
                "student UV",
                format!("the BVH holds {} triangles, the meshes {triangles}", bvh.triangle_count()),
            ));
        }
        if let Some(h) = (0..meshes.len()).find(|&h| anchors[h].triangles != meshes[h].triangles.len()) {
            return Err(VolumeError::invalid(
                format!("meshes[{h}]"),
                format!(
                    "{} triangles; its texel map was located on a mesh of {}",
                    meshes[h].triangles.len(),
                    anchors[h].triangles
                ),
            ));
        }
        let mut points = Vec::with_capacity(meshes.len() * res * res);
        for (m, a) in meshes.iter().zip(anchors) {
            points.par_extend(a.anchors.par_iter().map(|anchor| {
                anchor.map(|(t, w)| {
                    let sp = surface_point(m, t, w);
                    (sp.position, sp.normal)
                })
            }));
        }
        // Rays from inside a solid (a texel buried in an interpenetrating finger) all leave it
        // through a triangle seen from behind, which the culling of a closed tree skips: such
        // texels see no light, as every ray of the reference hits something. Its first hit
        // along its own normal tells one (a buried texel's normal points through the other solid).
        // A property of the pose, so found once for every light set.
        let buried = if bvh.is_closed() {
            points
                .par_iter()
                .with_min_len(16)
                .map(|pt| pt.is_some_and(|(p, n)| bvh.first_hit_from_behind(&Ray::new(p + n * offset, n))))
                .collect()
        } else {
            vec![false; points.len()]
        };
        Ok(StudentUv { res, hands: meshes.len(), points, offset, bvh, buried })
    }

    /// Visibility of every light direction (unit, toward the light) from every texel.
    ///
    /// The rays of all texels toward a chunk of the lights go through the tree together as one
    /// ray stream ([`TriangleBvh::occluded_rays`]), which the posed hands' closed surfaces let
    /// skip what faces away from a ray; texels buried inside another part see no light. Equal to
    /// [`StudentUv::visibility_reference`] up to rays that graze a triangle's edge.
    pub fn visibility(&self, directions: &[Vec3]) -> Visibility {
        let words = directions.len().div_ceil(64).max(1);
        // Two chunks of lights per thread, each chunk's rays from every texel one stream: longer
        // streams share each node's cost among more rays, and with one chunk per job two per
        // thread still balance (`cargo bench -p rh-volume --bench visibility`: 3.1 ms against 3.4
        // with four per thread, 3.6 with one, 3.7 with eight).
        let chunk = directions.len().div_ceil(2 * rayon::current_num_threads()).max(1);
        // Per chunk: (texel, light) of each ray, and whether it is occluded.
        type Traced = (Vec<(u32, u32)>, Vec<bool>);
        let traced: Vec<Traced> = directions
            .par_chunks(chunk)
            .enumerate()
            // One job per chunk, so that a thread done with its chunks takes the next one
            // (rayon splits larger jobs only when they are stolen).
            .with_max_len(1)
            .map(|(c, lights)| {
                // About half the lights are above a texel's horizon.
                let room = self.points.len() * lights.len() / 2 + 64;
                let (mut keys, mut origins, mut dirs) =
                    (Vec::with_capacity(room), Vec::with_capacity(room), Vec::with_capacity(room));
                for (t, pt) in self.points.iter().enumerate() {
                    let Some((p, n)) = *pt else { continue };
                    if self.buried[t] {
                        continue;
                    }
                    let origin = p + n * self.offset;
                    for (j, d) in lights.iter().enumerate() {
                        if n.dot(*d) > 0.0 {
                            keys.push((t as u32, (c * chunk + j) as u32));
                            origins.push(origin);
                            dirs.push(*d);
                        }
                    }
                }
                let mut occluded = vec![false; keys.len()];
                self.bvh.occluded_rays(&origins, &dirs, &mut occluded);
                (keys, occluded)
            })
            .collect();
        let mut bits = vec![0u64; self.points.len() * words];
        for (keys, occluded) in &traced {
            for (&(t, l), &o) in keys.iter().zip(occluded) {
                bits[t as usize * words + l as usize / 64] |= (!o as u64) << (l % 64);
            }
        }
        Visibility { lights: directions.len(), words, bits }
    }

    /// The plain reference of [`StudentUv::visibility`]: one ray per texel and light through
    /// [`TriangleBvh::occluded`].
    pub fn visibility_reference(&self, directions: &[Vec3]) -> Visibility {
        let words = directions.len().div_ceil(64).max(1);
        let per_texel: Vec<Vec<u64>> = self
            .points
            .par_iter()
            .with_min_len(8)
            .map(|pt| {
                let mut w = vec![0u64; words];
                if let Some((p, n)) = pt {
                    let origin = *p + *n * self.offset;
                    for (l, d) in directions.iter().enumerate() {
                        if n.dot(*d) > 0.0 && !self.bvh.occluded(&Ray::new(origin, *d), 0.0, f32::INFINITY) {
                            w[l / 64] |= 1 << (l % 64);
                        }
                    }
                }
                w
            })
            .collect();
        Visibility { lights: directions.len(), words, bits: per_texel.concat() }
    }

    /// Features `[12][res][hands·res]` for a camera centred at `camera_origin`.
    pub fn features(&self, camera_origin: Vec3, lights: &[DirectionalLight], vis: &Visibility) -> Result<Vec<f32>> {
        if vis.lights != lights.len() || vis.bits.len() != self.points.len() * vis.words {
            return Err(VolumeError::mismatch("visibility was computed for another light set or scene"));
        }
        let total: Vec3 = lights.iter().map(|l| l.irradiance).sum();
        let inv = Vec3::select(total.cmpgt(Vec3::ZERO), total.recip(), Vec3::ZERO);
        let per_texel: Vec<[Vec3; 4]> = self
            .points
            .par_iter()
            .enumerate()
            .with_min_len(8)
            .map(|(t, pt)| {
                let mut acc = [Vec3::ZERO; 4];
                let Some((p, n)) = pt else { return acc };
                let v = (camera_origin - *p).normalize_or(*n);
                let r = 2.0 * n.dot(v) * *n - v;
                for (l, light) in lights.iter().enumerate() {
                    if !vis.get(t, l) {
                        continue;
                    }
                    let w = light.direction;
                    acc[0] += n.dot(w).max(0.0) * light.irradiance;
                    let rw = r.dot(w).max(0.0);
                    if rw > 0.0 {
                        let r16 = rw.powi(16);
                        acc[1] += rw * light.irradiance;
                        acc[2] += r16 * light.irradiance;
                        acc[3] += r16 * r16 * light.irradiance;
                    }
                }
                acc.map(|a| a * inv)
            })
            .collect();
        let (res, width) = (self.res, self.hands * self.res);
        let plane = res * width;
        let mut out = vec![0.0f32; STUDENT_CHANNELS * plane];
        for (t, acc) in per_texel.iter().enumerate() {
            let (h, y, x) = (t / (res * res), (t / res) % res, t % res);
            let pix = y * width + h * res + x;
            for (g, a) in acc.iter().enumerate() {
                for c in 0..3 {
                    out[(g * 3 + c) * plane + pix] = a[c];
                }
            }
        }
        Ok(out)
    }

    /// Visibility and features in one call.
    pub fn features_traced(&self, camera_origin: Vec3, lights: &[DirectionalLight]) -> Result<Vec<f32>> {
        let dirs: Vec<Vec3> = lights.iter().map(|l| l.direction).collect();
        let vis = self.visibility(&dirs);
        self.features(camera_origin, lights, &vis)
    }
}
