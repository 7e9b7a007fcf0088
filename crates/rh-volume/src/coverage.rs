//! Hole repair: grow boxes until every point of the surface lies well inside some box.
//!
//! Texel centres need not cover every chart of an atlas: a ptex-like atlas whose tile grid does
//! not divide the primitive grid (the procedural hand's uniform layout, 23 tiles per side against
//! w = 32 at the cpu preset; any atlas with more tiles than texels, as at the tiny preset) leaves
//! whole tile rows and columns without a primitive, i.e. rings of quads that no box centred on
//! them reaches. The cell-aligned layout gives every tile whole texels, so there it grows nothing.
//! After the texel-footprint sizing, every mesh vertex and triangle centroid whose
//! summed alpha fade over the boxes containing it is below [`MIN_COVERAGE`] is assigned to the
//! primitive of its own hand, facing the same way (normals within 72°), that needs the least
//! relative growth to hold it, and that box's half-sizes are raised so the point sits at `|y_i| ≤` [`TARGET_LOCAL`] (capped at
//! `max_half_size`). A few passes, until nothing is uncovered.

#[cfg(test)]
use glam::Vec2;
use glam::Vec3;
use rayon::prelude::*;
use rh_core::TriMesh;

use crate::bvh::BoxBvh;
use crate::primitive::{Primitive, fade};

/// A surface point counts as covered when the boxes containing it sum to this much alpha fade.
pub const MIN_COVERAGE: f32 = 0.5;
/// Grown boxes hold their assigned points at most this far out in local coordinates.
pub const TARGET_LOCAL: f32 = 0.6;
const PASSES: usize = 3;

/// Summed alpha fade of the boxes containing `x`.
pub fn coverage(primitives: &[Primitive], bvh: &BoxBvh, x: Vec3) -> f32 {
    let mut c = 0.0;
    bvh.for_each_containing(x, |k| {
        let y = primitives[k as usize].local(x);
        if y.abs().max_element() < 1.0 {
            c += fade(y);
        }
    });
    c
}

/// Sample points (position, normal) of a mesh: its vertices and triangle centroids.
fn surface_points(mesh: &TriMesh) -> Vec<(Vec3, Vec3)> {
    let mut pts: Vec<(Vec3, Vec3)> = mesh.positions.iter().copied().zip(mesh.normals.iter().copied()).collect();
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.corners(t);
        let n = (b - a).cross(c - a);
        if n.length_squared() > 0.0 {
            pts.push(((a + b + c) / 3.0, n.normalize()));
        }
    }
    pts
}

/// Grows `primitives` so that every surface point of every mesh is covered; returns how many
/// uncovered points the last pass still had to grow a box for (0 when it converged). Points with
/// no primitive facing their way, or past `max_half_size`, stay uncovered.
pub fn cover_surface(primitives: &mut [Primitive], meshes: &[&TriMesh], max_half_size: f32) -> usize {
    let points: Vec<Vec<(Vec3, Vec3)>> = meshes.iter().map(|m| surface_points(m)).collect();
    let mut uncovered_total = 0;
    for _ in 0..PASSES {
        let boxes: Vec<_> = primitives.iter().map(|p| p.aabb()).collect();
        let bvh = BoxBvh::build(&boxes);
        let mut growth = vec![Vec3::ZERO; primitives.len()];
        uncovered_total = 0;
        for (h, pts) in points.iter().enumerate() {
            let own: Vec<usize> = (0..primitives.len()).filter(|&k| primitives[k].hand as usize == h).collect();
            let prims = &*primitives;
            let needs: Vec<(usize, Vec3)> = pts
                .par_iter()
                .filter(|(x, _)| coverage(prims, &bvh, *x) < MIN_COVERAGE)
                .filter_map(|(x, n)| {
                    // The box that needs the least relative growth to hold the point.
                    let cost = |k: usize| {
                        let local = prims[k].rotation.transpose() * (*x - prims[k].center);
                        (local.abs() / (TARGET_LOCAL * prims[k].half_size)).max_element()
                    };
                    let best = own
                        .iter()
                        .copied()
                        .filter(|&k| prims[k].rotation.z_axis.dot(*n) > 0.3)
                        .min_by(|&a, &b| cost(a).total_cmp(&cost(b)))?;
                    let local = prims[best].rotation.transpose() * (*x - prims[best].center);
                    Some((best, local.abs() / TARGET_LOCAL))
                })
                .collect();
            uncovered_total += needs.len();
            for (k, need) in needs {
                growth[k] = growth[k].max(need);
            }
        }
        if uncovered_total == 0 {
            break;
        }
        for (p, g) in primitives.iter_mut().zip(growth) {
            p.half_size = p.half_size.max(g).min(Vec3::splat(max_half_size));
        }
    }
    uncovered_total
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{GridConfig, PrimitiveGrid};

    #[test]
    fn grown_boxes_cover_every_surface_point() {
        // A coarse grid on a sphere whose atlas has gaps: the texel-footprint boxes leave holes.
        let mut m = TriMesh::uv_sphere(Vec3::ZERO, 0.05, 24, 48);
        for uv in &mut m.uvs {
            *uv = Vec2::new(0.1 + 0.6 * uv.x, 0.1 + 0.6 * uv.y);
        }
        let uncovered = |g: &PrimitiveGrid| {
            let boxes: Vec<_> = g.primitives.iter().map(|p| p.aabb()).collect();
            let bvh = BoxBvh::build(&boxes);
            surface_points(&m).iter().filter(|(x, _)| coverage(&g.primitives, &bvh, *x) < MIN_COVERAGE).count()
        };
        let plain =
            PrimitiveGrid::build(&[&m], 8, 4, &GridConfig { cover_surface: false, ..GridConfig::default() }).unwrap();
        assert!(uncovered(&plain) > 50, "the test scene has holes to repair");
        let grown = PrimitiveGrid::build(&[&m], 8, 4, &GridConfig::default()).unwrap();
        assert_eq!(uncovered(&grown), 0);
    }
}
