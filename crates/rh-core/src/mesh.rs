//! Triangle meshes with face-varying UVs.
//!
//! Positions and normals are per vertex and triangles index them, so a closed surface is closed
//! in its indices (every edge shared by exactly two triangles). UVs are face-varying, as in OBJ:
//! `uv_triangles[i]` indexes `uvs` for the corners of `triangles[i]`, so an atlas can cut the
//! surface into charts without duplicating vertices.

use std::collections::HashMap;

use glam::{Vec2, Vec3};
use rayon::prelude::*;

use crate::{Aabb, CoreError, Result};

/// A triangle mesh; counter-clockwise triangles seen from outside (normals point out).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions in metres.
    pub positions: Vec<Vec3>,
    /// Unit vertex normals (same length as `positions`).
    pub normals: Vec<Vec3>,
    /// Vertex indices per triangle.
    pub triangles: Vec<[u32; 3]>,
    /// UV coordinates in [0, 1]² (v down the atlas image: v = 0 is the top row).
    pub uvs: Vec<Vec2>,
    /// UV indices per triangle, parallel to `triangles` (empty when the mesh has no UVs).
    pub uv_triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// Checks index ranges, lengths and finiteness.
    pub fn validate(&self) -> Result<()> {
        let nv = self.positions.len() as u32;
        if self.normals.len() != self.positions.len() {
            return Err(CoreError::Mismatch {
                what: format!("mesh has {} normals for {} positions", self.normals.len(), nv),
            });
        }
        if let Some((i, _)) = self.positions.iter().enumerate().find(|(_, p)| !p.is_finite()) {
            return Err(CoreError::invalid(format!("mesh.positions[{i}]"), "not finite"));
        }
        if let Some((i, t)) = self.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&v| v >= nv)) {
            return Err(CoreError::invalid(
                format!("mesh.triangles[{i}]"),
                format!("{t:?} indexes past {nv} vertices"),
            ));
        }
        if !self.uv_triangles.is_empty() {
            if self.uv_triangles.len() != self.triangles.len() {
                return Err(CoreError::Mismatch { what: "uv_triangles and triangles differ in length".into() });
            }
            let nuv = self.uvs.len() as u32;
            if let Some((i, _)) = self.uv_triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&v| v >= nuv)) {
                return Err(CoreError::invalid(format!("mesh.uv_triangles[{i}]"), format!("indexes past {nuv} uvs")));
            }
        }
        Ok(())
    }

    pub fn bounds(&self) -> Aabb {
        Aabb::from_points(&self.positions)
    }

    /// The three corner positions of triangle `i`.
    pub fn corners(&self, i: usize) -> [Vec3; 3] {
        let [a, b, c] = self.triangles[i];
        [self.positions[a as usize], self.positions[b as usize], self.positions[c as usize]]
    }

    /// The three corner UVs of triangle `i` (requires UVs).
    pub fn uv_corners(&self, i: usize) -> [Vec2; 3] {
        let [a, b, c] = self.uv_triangles[i];
        [self.uvs[a as usize], self.uvs[b as usize], self.uvs[c as usize]]
    }

    /// Recomputes vertex normals as the angle-weighted mean of the adjacent face normals.
    pub fn recompute_normals(&mut self) {
        // Each triangle's three weighted corner normals (the square roots and arccosines, most
        // of the cost) in parallel, then summed into the vertices in triangle order on one
        // thread: the same additions in the same order as the serial loop, so the same bits.
        const CHUNK: usize = 1024;
        let mut corners: Vec<Option<[Vec3; 3]>> = vec![None; self.triangles.len()];
        corners.par_chunks_mut(CHUNK).zip(self.triangles.par_chunks(CHUNK)).for_each(|(out, tris)| {
            for (o, t) in out.iter_mut().zip(tris) {
                *o = corner_normals([0, 1, 2].map(|k| self.positions[t[k] as usize]));
            }
        });
        let mut n = vec![Vec3::ZERO; self.positions.len()];
        for (t, c) in self.triangles.iter().zip(&corners) {
            let Some(c) = c else { continue };
            for k in 0..3 {
                n[t[k] as usize] += c[k];
            }
        }
        self.normals = n.into_iter().map(|v| v.normalize_or(Vec3::Z)).collect();
    }

    /// [`TriMesh::recompute_normals`] as one serial loop: the reference it is tested against.
    pub fn recompute_normals_reference(&mut self) {
        let mut n = vec![Vec3::ZERO; self.positions.len()];
        for t in &self.triangles {
            let p = [0, 1, 2].map(|k| self.positions[t[k] as usize]);
            let face = (p[1] - p[0]).cross(p[2] - p[0]);
            if face.length_squared() == 0.0 {
                continue;
            }
            let face = face.normalize();
            for k in 0..3 {
                let e1 = (p[(k + 1) % 3] - p[k]).normalize_or_zero();
                let e2 = (p[(k + 2) % 3] - p[k]).normalize_or_zero();
                let angle = e1.dot(e2).clamp(-1.0, 1.0).acos();
                n[t[k] as usize] += face * angle;
            }
        }
        self.normals = n.into_iter().map(|v| v.normalize_or(Vec3::Z)).collect();
    }

    /// Total surface area in m².
    pub fn area(&self) -> f32 {
        (0..self.triangles.len())
            .map(|i| {
                let [a, b, c] = self.corners(i);
                0.5 * (b - a).cross(c - a).length()
            })
            .sum()
    }

    /// Enclosed volume in m³ (divergence theorem; positive for outward-facing triangles).
    pub fn signed_volume(&self) -> f32 {
        (0..self.triangles.len())
            .map(|i| {
                let [a, b, c] = self.corners(i);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Edges (by vertex index, smaller first) that are not shared by exactly two triangles with
    /// opposite orientation; empty for a closed, consistently oriented 2-manifold.
    pub fn non_manifold_edges(&self) -> Vec<(u32, u32)> {
        let mut count: HashMap<(u32, u32), (i32, i32)> = HashMap::new();
        for t in &self.triangles {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                let e = count.entry((a.min(b), a.max(b))).or_default();
                e.0 += 1;
                e.1 += if a < b { 1 } else { -1 };
            }
        }
        let mut bad: Vec<_> = count.into_iter().filter(|(_, (n, o))| *n != 2 || *o != 0).map(|(e, _)| e).collect();
        bad.sort_unstable();
        bad
    }

    /// Whether the mesh bounds solids: closed, consistently oriented ([`TriMesh::non_manifold_edges`]
    /// empty) with outward-facing triangles (positive [`TriMesh::signed_volume`]), what
    /// [`crate::bvh::TriangleBvh::set_closed`] asks of a tree's triangles.
    pub fn bounds_solids(&self) -> bool {
        self.non_manifold_edges().is_empty() && self.signed_volume() > 0.0
    }

    /// Appends another mesh (used for two-hand scenes).
    pub fn append(&mut self, other: &TriMesh) {
        let nv = self.positions.len() as u32;
        let nuv = self.uvs.len() as u32;
        self.positions.extend_from_slice(&other.positions);
        self.normals.extend_from_slice(&other.normals);
        self.triangles.extend(other.triangles.iter().map(|t| t.map(|v| v + nv)));
        self.uvs.extend_from_slice(&other.uvs);
        self.uv_triangles.extend(other.uv_triangles.iter().map(|t| t.map(|v| v + nuv)));
    }

    /// A UV sphere (latitude-longitude tessellation), closed and outward facing, with
    /// equirectangular UVs. `rings` ≥ 2, `segments` ≥ 3.
    pub fn uv_sphere(center: Vec3, radius: f32, rings: u32, segments: u32) -> TriMesh {
        let rings = rings.max(2);
        let segments = segments.max(3);
        let mut m = TriMesh::default();
        // Vertices: north pole, (rings - 1) rings of `segments`, south pole.
        m.positions.push(center + Vec3::Y * radius);
        for r in 1..rings {
            let theta = std::f32::consts::PI * r as f32 / rings as f32;
            for s in 0..segments {
                let phi = std::f32::consts::TAU * s as f32 / segments as f32;
                let d = Vec3::new(theta.sin() * phi.sin(), theta.cos(), theta.sin() * phi.cos());
                m.positions.push(center + d * radius);
            }
        }
        m.positions.push(center - Vec3::Y * radius);
        m.normals = m.positions.iter().map(|p| (*p - center).normalize()).collect();
        // UVs: a (segments + 1) × (rings + 1) grid, the seam column duplicated.
        for r in 0..=rings {
            for s in 0..=segments {
                m.uvs.push(Vec2::new(s as f32 / segments as f32, r as f32 / rings as f32));
            }
        }
        let vid = |r: u32, s: u32| -> u32 {
            if r == 0 {
                0
            } else if r == rings {
                1 + (rings - 1) * segments
            } else {
                1 + (r - 1) * segments + s % segments
            }
        };
        let uvid = |r: u32, s: u32| r * (segments + 1) + s;
        for r in 0..rings {
            for s in 0..segments {
                let (a, b, c, d) = ((r, s), (r + 1, s), (r + 1, s + 1), (r, s + 1));
                if r != 0 {
                    m.triangles.push([vid(a.0, a.1), vid(b.0, b.1), vid(d.0, d.1)]);
                    m.uv_triangles.push([uvid(a.0, a.1), uvid(b.0, b.1), uvid(d.0, d.1)]);
                }
                if r != rings - 1 {
                    m.triangles.push([vid(d.0, d.1), vid(b.0, b.1), vid(c.0, c.1)]);
                    m.uv_triangles.push([uvid(d.0, d.1), uvid(b.0, b.1), uvid(c.0, c.1)]);
                }
            }
        }
        m
    }
}

/// A triangle's unit face normal times its angle at each corner (the corners' shares of the
/// angle-weighted vertex normals); `None` for a triangle of zero area, which adds nothing.
fn corner_normals(p: [Vec3; 3]) -> Option<[Vec3; 3]> {
    let face = (p[1] - p[0]).cross(p[2] - p[0]);
    if face.length_squared() == 0.0 {
        return None;
    }
    let face = face.normalize();
    // The unit edge k → k + 1; the edge k → k + 2 is minus edge k + 2 → k. Negation is exact in
    // every step (the difference, its normalisation, the dot product), so each corner's cosine
    // has the bits of normalising both of its edges afresh.
    let u = [0, 1, 2].map(|k| (p[(k + 1) % 3] - p[k]).normalize_or_zero());
    Some([0, 1, 2].map(|k| face * (-u[k].dot(u[(k + 2) % 3])).clamp(-1.0, 1.0).acos()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The parallel normals are the serial loop's, bit for bit, on a mesh with a degenerate
    /// triangle.
    #[test]
    fn parallel_normals_equal_the_serial_loop() {
        let mut m = TriMesh::uv_sphere(Vec3::ZERO, 0.3, 48, 96);
        m.positions.iter_mut().enumerate().for_each(|(i, p)| *p *= 1.0 + 0.05 * ((i * 37 % 11) as f32 / 11.0));
        let t0 = m.triangles[0];
        m.triangles.push([t0[0], t0[0], t0[1]]);
        let mut reference = m.clone();
        m.recompute_normals();
        reference.recompute_normals_reference();
        assert!(m.triangles.len() > 4 * 1024, "several chunks");
        assert_eq!(m.normals, reference.normals);
    }

    #[test]
    fn sphere_is_closed_and_has_the_right_volume() {
        let m = TriMesh::uv_sphere(Vec3::new(0.1, 0.0, 0.0), 0.5, 64, 128);
        m.validate().unwrap();
        assert!(m.non_manifold_edges().is_empty());
        let exact = 4.0 / 3.0 * std::f32::consts::PI * 0.125;
        assert!((m.signed_volume() / exact - 1.0).abs() < 2e-3, "{}", m.signed_volume());
        let area = 4.0 * std::f32::consts::PI * 0.25;
        assert!((m.area() / area - 1.0).abs() < 2e-3);
    }

    #[test]
    fn open_mesh_is_reported() {
        let mut m = TriMesh::uv_sphere(Vec3::ZERO, 1.0, 8, 8);
        m.triangles.pop();
        m.uv_triangles.pop();
        assert!(!m.non_manifold_edges().is_empty());
        m.triangles.push([0, 1, 999]);
        m.uv_triangles.push([0, 0, 0]);
        assert!(m.validate().is_err());
    }
}
