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
//! built ones. Cost per frame: the w² anchors and a copy of the voxel arrays (about 1 ms).

use crate::grid::{Anchor, SurfaceParts, VoxelAnchor, occupancy, primitive_at, voxel_local};
use crate::uvmap::{SurfacePoint, surface_point, tangent_frame};
use crate::{GridConfig, Primitive, PrimitiveGrid, Result, SlabLayout, VolumeError};
use glam::{Mat3, Vec3};
use rayon::prelude::*;
use rh_core::{TriMesh, TriangleBvh};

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
        })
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
            if mesh.positions.len() != t.vertices
                || mesh.triangles.len() != t.triangles
                || mesh.normals.len() != t.vertices
            {
                return Err(VolumeError::invalid(
                    format!("meshes[{h}]"),
                    format!(
                        "{} vertices, {} triangles: the hand's bind mesh has {} and {} (pose the same mesh)",
                        mesh.positions.len(),
                        mesh.triangles.len(),
                        t.vertices,
                        t.triangles
                    ),
                ));
            }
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
        let g = &self.grid;
        let s = g.s();
        let s3 = s * s * s;
        let spacing = g.step / self.config.step_voxels;
        let offset = self.config.surface_offset_voxels * spacing;
        let radius = g.shell + g.ramp + offset + 2.0 * spacing;
        let sampled = !g.field.is_empty();
        let per_prim: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = primitives
            .par_iter()
            .enumerate()
            // Jobs of at most 16 boxes: rayon only splits a job further when it is stolen, so
            // the few large jobs it starts with leave a thread idle behind an uneven one.
            .with_max_len(16)
            .map(|(k, p)| {
                let (mut a, mut d, mut f) = (Vec::with_capacity(s3), Vec::with_capacity(s3), Vec::new());
                for l in 0..s3 {
                    let i = k * s3 + l;
                    let (tri, w) = self.voxel_anchors[i];
                    if tri == u32::MAX || g.voxel_sdf[i].is_nan() {
                        a.push(g.opacity[i]);
                        d.push(g.voxel_sdf[i]);
                        if sampled {
                            f.push(g.field[i]);
                        }
                        continue;
                    }
                    let x = p.world(voxel_local(l, s));
                    let sp = surface_point(mesh, tri, w);
                    let [t, b, n] = tangent_frame(&sp);
                    let to = x - sp.position;
                    let m = (Vec3::new(to.dot(t), to.dot(b), to.dot(n)) - self.voxel_offsets[i]).length();
                    let d0 = g.voxel_sdf[i];
                    let dist = d0 + m.copysign(d0);
                    let norm = if sampled { g.norm[i] } else { 1.0 };
                    if dist.abs() <= radius {
                        let dd = dist + offset;
                        a.push(g.density * occupancy(dd, g.shell, g.ramp) * norm);
                        d.push(dist);
                        if sampled {
                            f.push(dd.clamp(-radius, radius));
                        }
                    } else {
                        a.push(0.0);
                        d.push(f32::NAN);
                        if sampled {
                            f.push(radius.copysign(dist));
                        }
                    }
                }
                (a, d, f)
            })
            .collect();
        let (mut a, mut d, mut f) = (Vec::with_capacity(primitives.len() * s3), Vec::new(), Vec::new());
        for (pa, pd, pf) in per_prim {
            a.extend(pa);
            d.extend(pd);
            f.extend(pf);
        }
        (a, d, f)
    }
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
