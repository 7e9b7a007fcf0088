//! The stage's geometry: the objects of a scene merged into one ray-traced mesh, plus the
//! per-object irradiance point sets for subsurface scattering.
//!
//! Everything here depends only on geometry (the posed meshes), never on lights or cameras, so a
//! capture builds it once per frame. Objects with a scattering material are refined by midpoint
//! subdivision (each triangle into four, positions on the flat facets, normals and face-varying
//! UVs interpolated) until their mean edge is at most the material's point spacing; their
//! vertices are then the SSS points, with area `a_j` = a third of the adjacent triangles' area.

use std::collections::HashMap;
use std::ops::Range;

use glam::{Vec2, Vec3};
use rh_core::{TriMesh, TriangleBvh};

use crate::material::Material;
use crate::sss::{BurleyProfile, SssSurface};
use crate::{Result, StageError};

/// Most triangles subdivision may produce for one object.
const MAX_SUBDIVIDED_TRIANGLES: usize = 1 << 21;

/// One renderable object: a world-space mesh and its material.
#[derive(Clone, Debug)]
pub struct StageObject {
    /// Where the object came from, for messages (e.g. "objects[2] (hand)").
    pub name: String,
    pub mesh: TriMesh,
    pub material: Material,
}

/// Ray-tracing and scattering data of a set of objects.
pub struct StageGeometry {
    /// The objects as rendered (scattering objects subdivided).
    pub objects: Vec<StageObject>,
    /// All objects merged (vertex and triangle ranges per object below).
    pub mesh: TriMesh,
    pub vertex_ranges: Vec<Range<usize>>,
    pub triangle_ranges: Vec<Range<usize>>,
    /// Object index of every merged triangle.
    pub triangle_object: Vec<u32>,
    /// Whether each object has UVs.
    pub has_uv: Vec<bool>,
    pub bvh: TriangleBvh,
    /// Per object: its SSS point set (the object's vertices, same order), if it scatters.
    pub sss: Vec<Option<SssSurface>>,
    /// Per merged vertex: the SSS self fraction `s_i` ([`SssSurface::self_fractions`]; zero on
    /// objects that do not scatter).
    pub sss_self: Vec<Vec3>,
    /// Offset for secondary rays (metres), relative to the scene size.
    pub ray_eps: f32,
}

/// Mean edge length of a mesh (metres).
pub fn mean_edge(mesh: &TriMesh) -> f32 {
    if mesh.triangles.is_empty() {
        return 0.0;
    }
    let mut s = 0.0f64;
    for i in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.corners(i);
        s += ((b - a).length() + (c - b).length() + (a - c).length()) as f64;
    }
    (s / (3 * mesh.triangles.len()) as f64) as f32
}

/// Splits every triangle into four at its edge midpoints (flat: the surface does not move).
pub fn subdivide_midpoint(mesh: &TriMesh) -> TriMesh {
    let mut out = TriMesh {
        positions: mesh.positions.clone(),
        normals: mesh.normals.clone(),
        uvs: mesh.uvs.clone(),
        ..TriMesh::default()
    };
    let mut mid: HashMap<(u32, u32), u32> = HashMap::new();
    let mut mid_uv: HashMap<(u32, u32), u32> = HashMap::new();
    let has_uv = !mesh.uv_triangles.is_empty();
    for (ti, t) in mesh.triangles.iter().enumerate() {
        let mut m = [0u32; 3];
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            m[k] = *mid.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let (pa, pb) = (out.positions[a as usize], out.positions[b as usize]);
                let n = (out.normals[a as usize] + out.normals[b as usize]).normalize_or(Vec3::Z);
                out.positions.push((pa + pb) * 0.5);
                out.normals.push(n);
                (out.positions.len() - 1) as u32
            });
        }
        out.triangles.extend([[t[0], m[0], m[2]], [m[0], t[1], m[1]], [m[2], m[1], t[2]], [m[0], m[1], m[2]]]);
        if has_uv {
            let u = mesh.uv_triangles[ti];
            let mut mu = [0u32; 3];
            for k in 0..3 {
                let (a, b) = (u[k], u[(k + 1) % 3]);
                mu[k] = *mid_uv.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let uv: Vec2 = (out.uvs[a as usize] + out.uvs[b as usize]) * 0.5;
                    out.uvs.push(uv);
                    (out.uvs.len() - 1) as u32
                });
            }
            out.uv_triangles.extend([
                [u[0], mu[0], mu[2]],
                [mu[0], u[1], mu[1]],
                [mu[2], mu[1], u[2]],
                [mu[0], mu[1], mu[2]],
            ]);
        }
    }
    out
}

/// Per-vertex area: a third of the area of every adjacent triangle.
pub fn vertex_areas(mesh: &TriMesh) -> Vec<f32> {
    let mut a = vec![0.0f32; mesh.positions.len()];
    for (i, t) in mesh.triangles.iter().enumerate() {
        let [p0, p1, p2] = mesh.corners(i);
        let area = 0.5 * (p1 - p0).cross(p2 - p0).length() / 3.0;
        for &v in t {
            a[v as usize] += area;
        }
    }
    a
}

impl StageGeometry {
    /// Validates the meshes, refines scattering objects, merges everything and builds the BVH
    /// and the SSS point sets.
    pub fn new(objects: Vec<StageObject>) -> Result<StageGeometry> {
        let mut objects = objects;
        for o in &mut objects {
            o.mesh.validate().map_err(|e| StageError::invalid(&o.name, e.to_string()))?;
            if let Material::Skin(s) = &o.material
                && s.sss
            {
                let target = s.point_spacing_mm * 1e-3;
                while mean_edge(&o.mesh) > target && o.mesh.triangles.len() * 4 <= MAX_SUBDIVIDED_TRIANGLES {
                    o.mesh = subdivide_midpoint(&o.mesh);
                }
            }
        }
        let mut mesh = TriMesh::default();
        let (mut vertex_ranges, mut triangle_ranges, mut triangle_object, mut has_uv) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (k, o) in objects.iter().enumerate() {
            let (v0, t0) = (mesh.positions.len(), mesh.triangles.len());
            let uv = !o.mesh.uv_triangles.is_empty();
            if uv {
                mesh.append(&o.mesh);
            } else {
                // Keep the merged mesh's face-varying UVs parallel to its triangles: objects
                // without UVs point every corner at one (0, 0) entry.
                let mut m = o.mesh.clone();
                m.uvs = vec![Vec2::ZERO];
                m.uv_triangles = vec![[0, 0, 0]; m.triangles.len()];
                mesh.append(&m);
            }
            vertex_ranges.push(v0..mesh.positions.len());
            triangle_ranges.push(t0..mesh.triangles.len());
            triangle_object.extend(std::iter::repeat_n(k as u32, o.mesh.triangles.len()));
            has_uv.push(uv);
        }
        let bvh = TriangleBvh::new(&mesh);
        let sss: Vec<Option<SssSurface>> = objects
            .iter()
            .map(|o| match &o.material {
                Material::Skin(s) if s.sss => {
                    let profile = BurleyProfile::from_mfp(s.mfp_mm * 1e-3, s.profile_albedo());
                    Some(SssSurface::new(o.mesh.positions.clone(), vertex_areas(&o.mesh), profile))
                }
                _ => None,
            })
            .collect();
        let mut sss_self = vec![Vec3::ZERO; mesh.positions.len()];
        for (k, s) in sss.iter().enumerate() {
            if let Some(s) = s {
                sss_self[vertex_ranges[k].clone()].copy_from_slice(&s.self_fractions());
            }
        }
        let diag = mesh.bounds().extent().length();
        let ray_eps = if diag.is_finite() { (diag * 2e-5).max(1e-7) } else { 1e-5 };
        Ok(StageGeometry {
            objects,
            mesh,
            vertex_ranges,
            triangle_ranges,
            triangle_object,
            has_uv,
            bvh,
            sss,
            sss_self,
            ray_eps,
        })
    }

    /// Number of SSS points over all objects.
    pub fn sss_point_count(&self) -> usize {
        self.sss.iter().flatten().map(|s| s.len()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn midpoint_subdivision_keeps_the_surface_and_closedness() {
        let m = TriMesh::uv_sphere(Vec3::ZERO, 1.0, 8, 16);
        let s = subdivide_midpoint(&m);
        s.validate().unwrap();
        assert_eq!(s.triangles.len(), 4 * m.triangles.len());
        assert!(s.non_manifold_edges().is_empty());
        assert!((s.area() - m.area()).abs() < 1e-4 * m.area());
        assert!((mean_edge(&s) - 0.5 * mean_edge(&m)).abs() < 0.01 * mean_edge(&m));
        let a: f32 = vertex_areas(&s).iter().sum();
        assert!((a - s.area()).abs() < 1e-4 * a);
        // UVs follow: the midpoint of a triangle's UV corners is the UV of its midpoint child.
        let uv = s.uv_corners(3);
        let parent = m.uv_corners(0);
        assert!((uv[0] - (parent[0] + parent[1]) * 0.5).length() < 1e-6);
    }
}
