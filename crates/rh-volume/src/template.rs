//! Primitives built once per hand, re-placed on every posed mesh (as MVP does).
//!
//! [`PrimitiveGrid::build`] computes every voxel's opacity from the signed distance to the posed
//! meshes: about a quarter of a second per hand at the cpu preset, most of a student frame. The
//! paper's primitives instead carry their opacity in their own local frame and only move with the
//! mesh. A [`HandTemplate`] is the exact grid of one hand's **bind-pose** mesh (built once), with
//! each primitive's anchor on the mesh (triangle and barycentrics of its centre) and how much
//! [`crate::coverage`] grew it. [`HandTemplate::place`] puts the primitives on posed meshes of the
//! same topology:
//! - centre, frame `[t b n]` and tangent half-sizes as [`PrimitiveGrid::build`] computes them at
//!   the anchor of the posed mesh (the UV Jacobian follows the skin's stretch), times the bind
//!   pose's coverage growth;
//! - the half-size along the normal and every voxel's opacity field, signed distance, UV and
//!   overlap normalisation as at the bind pose (skin does not thicken when a finger bends).
//!
//! At the bind pose the placed grid equals the built one. Posed, the field follows each
//! primitive rigidly: where skin folds (the palm side of a bent finger) boxes crowd together, and
//! two hands never shape each other's field (each hand's opacity comes from its own mesh).
//! `apps/rhands/tests/alignment.rs` holds placed grids to the same silhouette and shadow bounds as
//! built ones. Cost per frame: the w² anchors, and per voxel near its surface its anchor's posed
//! surface point and tangent frame (computed eight voxels at a time, `HandTemplate::mismatches`):
//! about 3 ms per hand at the cpu preset on two cores.

use crate::grid::{Anchor, SurfaceParts, VoxelAnchor, occupancy, primitive_at, voxel_local};
use crate::uvfeatures::TexelAnchors;
use crate::uvmap::{SurfacePoint, surface_point, tangent_frame};
use crate::{GridConfig, Primitive, PrimitiveGrid, Result, SlabLayout, VolumeError};
use glam::{Mat3, Vec3};
use rayon::prelude::*;
use rh_core::{TriMesh, TriangleBvh};
use std::sync::{Arc, Mutex};

/// The primitives of one hand at its bind pose, ready to be placed on posed meshes.
#[derive(Clone, Debug)]
pub struct HandTemplate {
    /// The exact one-hand grid of the bind-pose mesh.
    grid: PrimitiveGrid,
    anchors: Vec<Anchor>,
    /// Per voxel (order of the grid's voxel arrays): its closest point on the primitive's own
    /// surface at the bind pose.
    voxel_anchors: Vec<VoxelAnchor>,
    /// Per voxel: its offset from that closest point in the point's tangent frame (bind pose).
    voxel_offsets: Vec<Vec3>,
    /// Per primitive: half-size after coverage / before (tangent axes; z unused).
    growth: Vec<Vec3>,
    config: GridConfig,
    /// Triangle BVH of the bind mesh, to be refitted to posed meshes ([`HandTemplate::mesh_bvh`]).
    bvh: TriangleBvh,
    /// Topology of the bind mesh (a posed mesh must match).
    vertices: usize,
    triangles: usize,
    /// The student's texel maps of this hand's atlas, one per resolution asked for so far
    /// ([`HandTemplate::texel_anchors`]); clones share them.
    texels: Arc<Mutex<Vec<Arc<TexelAnchors>>>>,
}

impl HandTemplate {
    /// Builds the grid of one hand's bind-pose mesh, `w × w` primitives of `s³` voxels, each
    /// voxel's signed distance taken to its primitive's own stretch of surface: triangles
    /// connected to the primitive's anchor near the box, of the anchor's part or a parent or child
    /// part (`parts`; one part for a rigid shape).
    pub fn new(bind: &TriMesh, parts: &SurfaceParts, w: usize, s: usize, config: &GridConfig) -> Result<HandTemplate> {
        if parts.label.len() != bind.triangles.len()
            || parts.label.iter().any(|&l| l as usize >= parts.parent.len())
            || parts.parent.iter().flatten().any(|&p| p as usize >= parts.parent.len())
        {
            return Err(VolumeError::invalid(
                "parts",
                format!("need one part (< {}) per triangle ({})", parts.parent.len(), bind.triangles.len()),
            ));
        }
        let (grid, anchors, voxel_anchors) = PrimitiveGrid::build_anchored(&[bind], w, s, config, Some(parts))?;
        let s3 = s * s * s;
        let voxel_offsets = (0..voxel_anchors.len())
            .into_par_iter()
            .map(|i| {
                let (tri, w) = voxel_anchors[i];
                if tri == u32::MAX {
                    return Vec3::ZERO;
                }
                let sp = surface_point(bind, tri, w);
                Mat3::from_cols_array_2d(&tangent_frame(&sp).map(|v| v.to_array())).transpose()
                    * (grid.voxel_position(i / s3, i % s3) - sp.position)
            })
            .collect();
        let growth = grid.primitives.iter().zip(&anchors).map(|(p, a)| p.half_size / a.half_size).collect();
        Ok(HandTemplate {
            grid,
            anchors,
            voxel_anchors,
            voxel_offsets,
            growth,
            config: config.clone(),
            bvh: {
                let mut bvh = TriangleBvh::new(bind);
                bvh.set_closed(bind.bounds_solids());
                bvh
            },
            vertices: bind.positions.len(),
            triangles: bind.triangles.len(),
            texels: Arc::default(),
        })
    }

    /// Fails, naming `what`, unless `mesh` has the bind mesh's vertices and triangles (and a
    /// normal per vertex).
    fn check_topology(&self, mesh: &TriMesh, what: &str) -> Result<()> {
        if mesh.positions.len() == self.vertices
            && mesh.triangles.len() == self.triangles
            && mesh.normals.len() == self.vertices
        {
            return Ok(());
        }
        Err(VolumeError::invalid(
            what,
            format!(
                "{} vertices, {} triangles, {} normals: the hand's bind mesh has {} vertices and {} triangles \
                 (pose the same mesh)",
                mesh.positions.len(),
                mesh.triangles.len(),
                mesh.normals.len(),
                self.vertices,
                self.triangles
            ),
        ))
    }

    /// The texel map of this hand's atlas at `res × res` for the student's UV features, located
    /// on `mesh` (any pose of this hand: the atlas does not move) the first time it is asked for
    /// and kept for every later frame.
    pub fn texel_anchors(&self, mesh: &TriMesh, res: usize) -> Result<Arc<TexelAnchors>> {
        let find = |list: &[Arc<TexelAnchors>]| list.iter().find(|a| a.res == res).cloned();
        if let Some(a) = find(&self.texels.lock().unwrap_or_else(|p| p.into_inner())) {
            return Ok(a);
        }
        self.check_topology(mesh, "mesh")?;
        // Located without holding the lock (it runs rayon jobs, and a thread waiting for them
        // may take another frame's job that asks for the same map); the first one stored wins.
        let located = Arc::new(TexelAnchors::new(mesh, res)?);
        let mut list = self.texels.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(a) = find(&list) {
            return Ok(a);
        }
        list.push(located.clone());
        Ok(located)
    }

    /// Primitives per side and voxels per side.
    pub fn size(&self) -> (usize, usize) {
        (self.grid.layout.w, self.grid.layout.s)
    }

    /// A triangle BVH over `posed` (posed meshes of `templates`' hands, in order; triangles
    /// numbered as [`TriMesh::append`] numbers their concatenation): the bind meshes' trees,
    /// joined and refitted, in a pass over the triangles instead of a build.
    pub fn mesh_bvh(templates: &[&HandTemplate], posed: &[&TriMesh]) -> Result<TriangleBvh> {
        let mut bvh = TriangleBvh::concat(templates.iter().map(|t| t.bvh.clone()).collect());
        let corners: Vec<[Vec3; 3]> = posed.iter().flat_map(|m| (0..m.triangles.len()).map(|i| m.corners(i))).collect();
        bvh.refit(&corners).map_err(|e| VolumeError::invalid("meshes", e.to_string()))?;
        Ok(bvh)
    }

    /// The bind-pose grid.
    pub fn bind_grid(&self) -> &PrimitiveGrid {
        &self.grid
    }

    /// The grid of `posed[h]` placed from `templates[h]` (hand `h` of the slab). All templates
    /// must share `w` and `s`; the field constants (step, shell, ramp, density) are the first
    /// template's (hands of one subject share them: a left hand is the mirrored right one).
    pub fn place(templates: &[&HandTemplate], posed: &[&TriMesh]) -> Result<PrimitiveGrid> {
        let Some(first) = templates.first() else {
            return Err(VolumeError::invalid("templates", "no hands"));
        };
        if templates.len() != posed.len() {
            return Err(VolumeError::invalid(
                "meshes",
                format!("{} posed meshes for {} hand templates", posed.len(), templates.len()),
            ));
        }
        let (w, s) = first.size();
        let layout = SlabLayout::new(templates.len(), w, s)?;
        let count: usize = templates.iter().map(|t| t.grid.len()).sum();
        let s3 = s * s * s;
        let base = &first.grid;
        let mut grid = PrimitiveGrid {
            layout,
            primitives: Vec::with_capacity(count),
            valid: vec![false; layout.primitive_slots()],
            opacity: Vec::with_capacity(count * s3),
            voxel_sdf: Vec::with_capacity(count * s3),
            voxel_hand: Vec::with_capacity(count * s3),
            voxel_uv: Vec::with_capacity(count * s3),
            step: base.step,
            shell: base.shell,
            ramp: base.ramp,
            density: base.density,
            field: Vec::with_capacity(if base.field.is_empty() { 0 } else { count * s3 }),
            norm: Vec::with_capacity(if base.norm.is_empty() { 0 } else { count * s3 }),
        };
        for (h, (t, mesh)) in templates.iter().zip(posed).enumerate() {
            if t.size() != (w, s) {
                return Err(VolumeError::invalid(
                    format!("templates[{h}]"),
                    format!(
                        "{}×{} primitives of {}³ voxels, hand 0 has {w}×{w} of {s}³",
                        t.size().0,
                        t.size().0,
                        t.size().1
                    ),
                ));
            }
            t.check_topology(mesh, &format!("meshes[{h}]"))?;
            for (k, (p0, a)) in t.grid.primitives.iter().zip(&t.anchors).enumerate() {
                let (i, j) = (p0.slot as usize % w, p0.slot as usize / w);
                let slot = layout.primitive_index(h, i, j) as u32;
                let sp = surface_point(mesh, a.triangle, a.bary);
                let mut p = match primitive_at(&sp, slot, h as u16, w, &t.config) {
                    Some(mut p) => {
                        let g = t.growth[k];
                        p.half_size = Vec3::new(p.half_size.x * g.x, p.half_size.y * g.y, p0.half_size.z);
                        p
                    }
                    // A texel squeezed to nothing by the pose keeps its bind-pose size.
                    None => moved(p0, &sp, slot, h as u16),
                };
                p.uv = p0.uv;
                grid.valid[slot as usize] = true;
                grid.primitives.push(p);
            }
            let first_new = grid.primitives.len() - t.grid.len();
            let (opacity, sdf, field) = t.voxels_on(&grid.primitives[first_new..], mesh);
            grid.opacity.extend(opacity);
            grid.voxel_sdf.extend(sdf);
            grid.voxel_hand.extend(std::iter::repeat_n(h as u16, t.grid.voxel_hand.len()));
            grid.voxel_uv.extend_from_slice(&t.grid.voxel_uv);
            grid.field.extend(field);
            grid.norm.extend_from_slice(&t.grid.norm);
        }
        Ok(grid)
    }
}

impl HandTemplate {
    /// Opacity, signed distance and sampled field of this hand's voxels in the placed
    /// `primitives` on `mesh`. A voxel near its own surface at the bind pose keeps its distance
    /// `d` to its bind-pose closest point `p` while it keeps its place relative to `p` (its offset
    /// in `p`'s tangent frame); a mismatch `m` of that offset, where the skin around `p` bends
    /// away from the box, grows the distance to `sign(d)·(|d| + m)`: exact where the skin moves
    /// rigidly with the box, and where the pose breaks the correspondence the voxel can only lose
    /// opacity, never carry it into empty space (a bent finger's straight continuation). Voxels
    /// far from every own surface stay so.
    fn voxels_on(&self, primitives: &[Primitive], mesh: &TriMesh) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        self.voxels_with(primitives, mesh, Lanes::best())
    }

    /// [`HandTemplate::voxels_on`] with the mismatches computed by `path`. Each job writes its
    /// boxes' voxels in place, and the voxels to recompute go through `path` eight at a time.
    fn voxels_with(&self, primitives: &[Primitive], mesh: &TriMesh, path: Lanes) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let g = &self.grid;
        let s = g.s();
        let s3 = s * s * s;
        let spacing = g.step / self.config.step_voxels;
        let offset = self.config.surface_offset_voxels * spacing;
        let radius = g.shell + g.ramp + offset + 2.0 * spacing;
        let sampled = !g.field.is_empty();
        let n = primitives.len() * s3;
        let (mut a, mut d, mut f) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        a.par_chunks_mut(s3)
            .zip(d.par_chunks_mut(s3))
            .zip(f.par_chunks_mut(s3))
            .zip(primitives)
            .enumerate()
            // Jobs of at most 16 boxes: rayon only splits a job further when it is stolen, so
            // the few large jobs it starts with leave a thread idle behind an uneven one.
            .with_max_len(16)
            .for_each(|(k, (((a, d), f), p))| {
                let base = k * s3;
                // A voxel's opacity, distance and field: from its mismatch `m` where it has one,
                // as at the bind pose where it is far from every own surface there.
                let mut write = |l: usize, m: Option<f32>| {
                    let i = base + l;
                    let Some(m) = m else {
                        a[l] = g.opacity[i];
                        d[l] = g.voxel_sdf[i];
                        if sampled {
                            f[l] = g.field[i];
                        }
                        return;
                    };
                    let d0 = g.voxel_sdf[i];
                    let dist = d0 + m.copysign(d0);
                    let norm = if sampled { g.norm[i] } else { 1.0 };
                    if dist.abs() <= radius {
                        let dd = dist + offset;
                        a[l] = g.density * occupancy(dd, g.shell, g.ramp) * norm;
                        d[l] = dist;
                        f[l] = dd.clamp(-radius, radius);
                    } else {
                        a[l] = 0.0;
                        d[l] = f32::NAN;
                        f[l] = radius.copysign(dist);
                    }
                };
                let (mut pending, mut count) = ([0usize; LANES], 0);
                for l in 0..s3 {
                    let i = base + l;
                    if self.voxel_anchors[i].0 == u32::MAX || g.voxel_sdf[i].is_nan() {
                        write(l, None);
                        continue;
                    }
                    pending[count] = l;
                    count += 1;
                    if count == LANES {
                        self.mismatches(p, base, &pending, mesh, path, &mut write);
                        count = 0;
                    }
                }
                self.mismatches(p, base, &pending[..count], mesh, path, &mut write);
            });
        if !sampled {
            f.clear();
        }
        (a, d, f)
    }

    /// The offset mismatch `m` of each voxel `l` of `live` (at most [`LANES`] indices into the
    /// `s³` voxels of the primitive `p` whose first voxel is `base`) on `mesh`, handed to
    /// `write(l, Some(m))`: the length of the voxel's offset from its anchor's posed surface point, in
    /// that point's tangent frame, minus its bind-pose offset. The lane paths compute all of
    /// `live` at once with the reference's operations in the reference's order; a lane that
    /// meets one of the reference's degenerate branches (no normal, no UV Jacobian, a tangent or
    /// bitangent of zero length) is recomputed by the reference.
    fn mismatches(
        &self,
        p: &Primitive,
        base: usize,
        live: &[usize],
        mesh: &TriMesh,
        path: Lanes,
        write: &mut impl FnMut(usize, Option<f32>),
    ) {
        let s = self.grid.s();
        let voxel = |l: usize| (self.voxel_anchors[base + l], p.world(voxel_local(l, s)), self.voxel_offsets[base + l]);
        if path == Lanes::Reference {
            for &l in live {
                let (a, x, o) = voxel(l);
                write(l, Some(mismatch(mesh, a, x, o)));
            }
            return;
        }
        let mut b = Batch::default();
        for (lane, &l) in live.iter().enumerate() {
            let (a, x, o) = voxel(l);
            b.set(lane, mesh, a, x, o);
        }
        let (mut m, mut bad) = ([0.0; LANES], [false; LANES]);
        match path {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Lanes::best` picks this path only where the CPU has AVX2, and the tests
            // take it only there.
            Lanes::Avx2 => unsafe { batch_mismatch_avx2(&b, &mut m, &mut bad) },
            _ => batch_mismatch(&b, &mut m, &mut bad),
        }
        for (lane, &l) in live.iter().enumerate() {
            if bad[lane] {
                let (a, x, o) = voxel(l);
                write(l, Some(mismatch(mesh, a, x, o)));
            } else {
                write(l, Some(m[lane]));
            }
        }
    }
}

/// How [`HandTemplate::place`] computes the voxels' offset mismatches.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Lanes {
    /// One voxel at a time through [`surface_point`] and [`tangent_frame`].
    Reference,
    /// Eight voxels per step, as the compiler vectorises them for the baseline CPU.
    Plain,
    /// Eight voxels per step, compiled for AVX2 (x86-64 only).
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Lanes {
    fn best() -> Lanes {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Lanes::Avx2;
        }
        Lanes::Plain
    }
}

/// Voxels per step of the lane paths.
const LANES: usize = 8;

/// One voxel's offset mismatch (see [`HandTemplate::mismatches`]): its anchor `(triangle,
/// barycentrics)` on `mesh`, its world position `x` and its bind-pose offset. The reference of
/// [`batch_mismatch`].
fn mismatch(mesh: &TriMesh, (tri, w): VoxelAnchor, x: Vec3, offset: Vec3) -> f32 {
    let sp = surface_point(mesh, tri, w);
    let [t, b, n] = tangent_frame(&sp);
    let to = x - sp.position;
    (Vec3::new(to.dot(t), to.dot(b), to.dot(n)) - offset).length()
}

/// Up to [`LANES`] voxels' inputs to [`mismatch`], one array per scalar (`[corner][axis][lane]`).
#[derive(Default)]
struct Batch {
    p: [[[f32; LANES]; 3]; 3],
    n: [[[f32; LANES]; 3]; 3],
    uv: [[[f32; LANES]; 2]; 3],
    w: [[f32; LANES]; 3],
    x: [[f32; LANES]; 3],
    offset: [[f32; LANES]; 3],
}

impl Batch {
    fn set(&mut self, lane: usize, mesh: &TriMesh, (tri, w): VoxelAnchor, x: Vec3, offset: Vec3) {
        let (v, u) = (mesh.triangles[tri as usize], mesh.uv_triangles[tri as usize]);
        for k in 0..3 {
            let (p, n, uv) = (mesh.positions[v[k] as usize], mesh.normals[v[k] as usize], mesh.uvs[u[k] as usize]);
            for a in 0..3 {
                self.p[k][a][lane] = p[a];
                self.n[k][a][lane] = n[a];
            }
            self.uv[k][0][lane] = uv.x;
            self.uv[k][1][lane] = uv.y;
            self.w[k][lane] = w[k];
        }
        for a in 0..3 {
            self.x[a][lane] = x[a];
            self.offset[a][lane] = offset[a];
        }
    }
}

/// [`mismatch`] of every lane of `b` into `m`, with `bad` set where the reference would take a
/// degenerate branch (the lane's `m` is then meaningless). The same operations in the same order
/// as [`surface_point`], [`tangent_frame`] and glam's `dot`, `normalize` and `length`, written out
/// per lane so that the compiler vectorises the loop over lanes.
#[inline(always)]
fn batch_mismatch(b: &Batch, m: &mut [f32; LANES], bad: &mut [bool; LANES]) {
    type V = [f32; 3];
    let dot = |a: V, c: V| a[0] * c[0] + a[1] * c[1] + a[2] * c[2];
    for l in 0..LANES {
        let (w0, w1, w2) = (b.w[0][l], b.w[1][l], b.w[2][l]);
        let p = |k: usize| -> V { [b.p[k][0][l], b.p[k][1][l], b.p[k][2][l]] };
        let nk = |k: usize| -> V { [b.n[k][0][l], b.n[k][1][l], b.n[k][2][l]] };
        let (p0, p1, p2) = (p(0), p(1), p(2));
        let (n0, n1, n2) = (nk(0), nk(1), nk(2));
        let position: V = std::array::from_fn(|a| p0[a] * w0 + p1[a] * w1 + p2[a] * w2);
        let sum: V = std::array::from_fn(|a| n0[a] * w0 + n1[a] * w1 + n2[a] * w2);
        let n_len2 = dot(sum, sum);
        let n_inv = 1.0 / n_len2.sqrt();
        let n: V = sum.map(|c| c * n_inv);
        let e1: V = std::array::from_fn(|a| p1[a] - p0[a]);
        let e2: V = std::array::from_fn(|a| p2[a] - p0[a]);
        let (d1x, d1y) = (b.uv[1][0][l] - b.uv[0][0][l], b.uv[1][1][l] - b.uv[0][1][l]);
        let (d2x, d2y) = (b.uv[2][0][l] - b.uv[0][0][l], b.uv[2][1][l] - b.uv[0][1][l]);
        let det = d1x * d2y - d1y * d2x;
        let dpdu: V = std::array::from_fn(|a| (e1[a] * d2y - e2[a] * d1y) / det);
        let dpdv: V = std::array::from_fn(|a| (e2[a] * d1x - e1[a] * d2x) / det);
        let ndu = dot(n, dpdu);
        let t0: V = std::array::from_fn(|a| dpdu[a] - n[a] * ndu);
        let t_len2 = dot(t0, t0);
        let t_inv = 1.0 / t_len2.sqrt();
        let t: V = t0.map(|c| c * t_inv);
        let (ndv, tdv) = (dot(n, dpdv), dot(t, dpdv));
        let b0: V = std::array::from_fn(|a| dpdv[a] - n[a] * ndv - t[a] * tdv);
        let b_len2 = dot(b0, b0);
        let b_inv = 1.0 / b_len2.sqrt();
        let bt: V = b0.map(|c| c * b_inv);
        let to: V = std::array::from_fn(|a| b.x[a][l] - position[a]);
        let q = [dot(to, t) - b.offset[0][l], dot(to, bt) - b.offset[1][l], dot(to, n) - b.offset[2][l]];
        m[l] = dot(q, q).sqrt();
        // The reference's regular branches (a NaN fails them too, and takes the reference).
        let regular = (n_len2 > 1e-12) & (det.abs() > 1e-14) & (t_len2 >= 1e-16) & (b_len2 > 1e-16);
        bad[l] = !regular;
    }
}

/// [`batch_mismatch`] compiled for AVX2 (eight lanes in one vector).
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn batch_mismatch_avx2(b: &Batch, m: &mut [f32; LANES], bad: &mut [bool; LANES]) {
    batch_mismatch(b, m, bad)
}

/// A bind-pose primitive moved to a posed surface point without re-deriving its size.
fn moved(p0: &Primitive, sp: &SurfacePoint, slot: u32, hand: u16) -> Primitive {
    let [t, b, n] = tangent_frame(sp);
    Primitive { slot, hand, center: sp.position, rotation: Mat3::from_cols(t, b, n), ..*p0 }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Affine3A, Quat};

    fn rigid(m: &TriMesh) -> SurfaceParts {
        SurfaceParts { label: vec![0; m.triangles.len()], parent: vec![None] }
    }

    fn moved_mesh(m: &TriMesh, a: Affine3A) -> TriMesh {
        let mut out = m.clone();
        out.positions = m.positions.iter().map(|&p| a.transform_point3(p)).collect();
        out.normals = m.normals.iter().map(|&n| a.transform_vector3(n)).collect();
        out
    }

    fn assert_grids_match(a: &PrimitiveGrid, b: &PrimitiveGrid, tol: f32) {
        assert_eq!(a.valid, b.valid);
        assert_eq!(a.len(), b.len());
        for (p, q) in a.primitives.iter().zip(&b.primitives) {
            assert_eq!((p.slot, p.hand), (q.slot, q.hand));
            assert!((p.center - q.center).length() < tol, "{} vs {}", p.center, q.center);
            assert!(p.rotation.abs_diff_eq(q.rotation, 1e-3));
            assert!((p.half_size - q.half_size).abs().max_element() < tol);
        }
        assert_eq!(a.field.len(), b.field.len());
        let worst = a.field.iter().zip(&b.field).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
        assert!(worst < tol, "field differs by {worst}");
        // Voxels at the query radius may fall on either side of it (and be left unnormalised).
        let near = |i: usize| !a.voxel_sdf[i].is_nan() && !b.voxel_sdf[i].is_nan();
        let worst = (0..a.norm.len()).filter(|&i| near(i)).map(|i| (a.norm[i] - b.norm[i]).abs()).fold(0.0, f32::max);
        assert!(worst < 1e-3, "overlap normalisation differs by {worst}");
        assert_eq!((a.step, a.shell, a.ramp, a.density), (b.step, b.shell, b.ramp, b.density));
    }

    /// The lane paths of the voxels' offset mismatches give the reference's opacities,
    /// distances and fields on a posed hand, bit for bit (the same IEEE operations in the same
    /// order, none fused).
    #[test]
    fn the_lane_paths_place_the_voxels_the_reference_places() {
        use rh_hand::{HandModel, RootTransform, Side, random_pose};
        let model = HandModel::load("procedural", Side::Right).unwrap();
        let bind = model.bind_mesh();
        let t = HandTemplate::new(bind, &rigid(bind), 16, 4, &GridConfig::default()).unwrap();
        let mut paths = vec![Lanes::Plain];
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            paths.push(Lanes::Avx2);
        }
        for seed in 0..3 {
            let posed = model.pose(&random_pose(seed), &RootTransform::default());
            let grid = HandTemplate::place(&[&t], &[&posed]).unwrap();
            let (a0, d0, f0) = t.voxels_with(&grid.primitives, &posed, Lanes::Reference);
            let recomputed = (0..t.voxel_anchors.len())
                .filter(|&i| t.voxel_anchors[i].0 != u32::MAX && !t.grid.voxel_sdf[i].is_nan())
                .count();
            assert!(recomputed > a0.len() / 4, "{recomputed} of {} voxels recomputed", a0.len());
            assert!(a0.iter().any(|&x| x > 0.0) && f0.len() == a0.len());
            for &path in &paths {
                let (a, d, f) = t.voxels_with(&grid.primitives, &posed, path);
                assert_eq!((a.len(), d.len(), f.len()), (a0.len(), d0.len(), f0.len()));
                let worst = |x: &[f32], y: &[f32]| {
                    x.iter()
                        .zip(y)
                        .filter(|(p, q)| !(p.is_nan() && q.is_nan()))
                        .map(|(p, q)| (p - q).abs())
                        .fold(0.0f32, f32::max)
                };
                assert!(d.iter().zip(&d0).all(|(p, q)| p.is_nan() == q.is_nan()), "{path:?}: the same voxels are far");
                for (name, x, y) in [("opacity", &a, &a0), ("distance", &d, &d0), ("field", &f, &f0)] {
                    let w = worst(x, y);
                    assert!(w == 0.0, "{path:?}, pose {seed}: {name} differs by {w}");
                }
            }
        }
    }

    #[test]
    fn placed_on_the_bind_mesh_equals_the_built_grid_and_moves_rigidly() {
        let m = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 32, 64);
        let cfg = GridConfig::default();
        let t = HandTemplate::new(&m, &rigid(&m), 8, 4, &cfg).unwrap();
        let built = PrimitiveGrid::build(&[&m], 8, 4, &cfg).unwrap();
        let placed = HandTemplate::place(&[&t], &[&m]).unwrap();
        assert_grids_match(&placed, &built, 1e-7);
        assert_eq!(placed.opacity, built.opacity);
        // UVs of voxels near the surface (the same closest point; u wraps at the sphere's seam).
        let worst = (0..built.voxel_uv.len())
            .filter(|&i| !built.voxel_sdf[i].is_nan())
            .map(|i| {
                let d = placed.voxel_uv[i] - built.voxel_uv[i];
                glam::Vec2::new(d.x - d.x.round(), d.y).length()
            })
            .fold(0.0, f32::max);
        assert!(worst < 5e-3, "voxel UVs differ by {worst}");

        // A rigid motion of the mesh moves every primitive with it; the field stays the one the
        // exact build computes on the moved mesh (a signed distance is invariant).
        let a = Affine3A::from_rotation_translation(Quat::from_euler(glam::EulerRot::XYZ, 0.4, -0.9, 0.2), Vec3::X);
        let mm = moved_mesh(&m, a);
        let placed = HandTemplate::place(&[&t], &[&mm]).unwrap();
        for (p, q) in placed.primitives.iter().zip(&t.bind_grid().primitives) {
            assert!((p.center - a.transform_point3(q.center)).length() < 1e-5);
        }
        let rebuilt = PrimitiveGrid::build(&[&mm], 8, 4, &cfg).unwrap();
        assert_grids_match(&placed, &rebuilt, 1e-5);
    }

    #[test]
    fn two_hands_take_their_own_slots_and_a_foreign_mesh_is_refused() {
        let m = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 16, 32);
        let t = HandTemplate::new(&m, &rigid(&m), 8, 4, &GridConfig::default()).unwrap();
        let other = moved_mesh(&m, Affine3A::from_translation(Vec3::new(0.2, 0.0, 0.0)));
        let g = HandTemplate::place(&[&t, &t], &[&m, &other]).unwrap();
        assert_eq!(g.len(), 2 * t.bind_grid().len());
        assert_eq!(g.layout.hands, 2);
        let s3 = 64;
        for (k, p) in g.primitives.iter().enumerate() {
            let h = p.hand as usize;
            assert_eq!(p.slot as usize / 64, h, "hand h's slots follow hand h − 1's");
            assert!(g.voxel_hand[k * s3..(k + 1) * s3].iter().all(|&v| v as usize == h));
            assert!((p.center.x > 0.1) == (h == 1));
        }
        let coarse = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 8, 16);
        let err = HandTemplate::place(&[&t], &[&coarse]).unwrap_err().to_string();
        assert!(err.contains("meshes[0]") && err.contains("bind mesh"), "{err}");
        assert!(HandTemplate::place(&[&t, &t], &[&m]).is_err());
    }
}
