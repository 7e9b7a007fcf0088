//! Signed distance to a set of triangle meshes within a cut-off radius, for the frozen opacity.
//!
//! A triangle BVH (median split) is searched branch-and-bound, nearer child first, with the
//! radius as the initial bound. The sign comes from the interpolated vertex normal at the closest point (positive
//! outside), which is robust for the smooth closed meshes of a hand. Points farther than the
//! radius from every surface get `None`: their opacity is zero whatever the exact distance.

use glam::{Vec2, Vec3};
use rh_core::{Aabb, TriMesh};

use crate::bvh::{Node, build_median_split};

/// The closest surface point to a query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Closest {
    /// Signed distance in metres (positive outside).
    pub distance: f32,
    /// Which mesh (hand) and triangle.
    pub mesh: u16,
    pub triangle: u32,
    /// Barycentric weights of the closest point in the triangle.
    pub bary: [f32; 3],
    /// Closest point, its interpolated unit normal and UV (zero when the mesh has no UVs).
    pub point: Vec3,
    pub normal: Vec3,
    pub uv: Vec2,
}

/// Closest-point queries against several meshes: a triangle BVH searched branch-and-bound (a
/// node farther than the best distance so far, or than the radius, is skipped).
pub struct SurfaceDistance<'a> {
    meshes: Vec<&'a TriMesh>,
    /// (mesh, triangle) per stored triangle, in leaf order.
    owner: Vec<(u16, u32)>,
    corners: Vec<[Vec3; 3]>,
    nodes: Vec<Node>,
    radius: f32,
}

const LEAF: usize = 4;

/// Squared distance from `p` to the box (0 inside).
fn box_dist2(b: &Aabb, p: Vec3) -> f32 {
    let d = (b.min - p).max(p - b.max).max(Vec3::ZERO);
    d.length_squared()
}

/// Closest point of triangle `(a, b, c)` to `p` as barycentrics (Ericson, Real-Time Collision
/// Detection §5.1.5).
pub fn closest_on_triangle(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> [f32; 3] {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return [1.0, 0.0, 0.0];
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return [0.0, 1.0, 0.0];
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return [1.0 - v, v, 0.0];
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return [0.0, 0.0, 1.0];
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return [1.0 - w, 0.0, w];
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return [0.0, 1.0 - w, w];
    }
    let denom = 1.0 / (va + vb + vc);
    let (v, w) = (vb * denom, vc * denom);
    [1.0 - v - w, v, w]
}

impl<'a> SurfaceDistance<'a> {
    /// Indexes the meshes for queries up to `radius` metres.
    pub fn new(meshes: &[&'a TriMesh], radius: f32) -> SurfaceDistance<'a> {
        let mut owner = Vec::new();
        let mut corners = Vec::new();
        for (k, m) in meshes.iter().enumerate() {
            for t in 0..m.triangles.len() {
                owner.push((k as u16, t as u32));
                corners.push(m.corners(t));
            }
        }
        let centroid = |c: &[Vec3; 3]| (c[0] + c[1] + c[2]) / 3.0;
        let bounds: Vec<Aabb> = corners.iter().map(Aabb::from_points).collect();
        let centers: Vec<Vec3> = corners.iter().map(centroid).collect();
        let (nodes, order) = build_median_split(&bounds, &centers, LEAF);
        let owner = order.iter().map(|&i| owner[i as usize]).collect();
        let corners = order.iter().map(|&i| corners[i as usize]).collect();
        SurfaceDistance { meshes: meshes.to_vec(), owner, corners, nodes, radius: radius.max(1e-6) }
    }

    /// The query radius in metres.
    pub fn radius(&self) -> f32 {
        self.radius
    }

    /// The closest surface point within the radius, or `None`.
    pub fn query(&self, p: Vec3) -> Option<Closest> {
        if self.corners.is_empty() {
            return None;
        }
        let mut best2 = self.radius * self.radius;
        let mut best: Option<(usize, [f32; 3])> = None;
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let node = self.nodes[stack[sp] as usize];
            if box_dist2(&node.bounds, p) > best2 {
                continue;
            }
            if node.count > 0 {
                for t in node.first as usize..(node.first + node.count) as usize {
                    let [a, b, c] = self.corners[t];
                    let w = closest_on_triangle(p, a, b, c);
                    let d2 = (a * w[0] + b * w[1] + c * w[2] - p).length_squared();
                    if d2 < best2 || (best.is_none() && d2 <= best2) {
                        best2 = d2;
                        best = Some((t, w));
                    }
                }
            } else if sp + 2 <= stack.len() {
                let (l, r) = (node.first, node.first + 1);
                let (dl, dr) =
                    (box_dist2(&self.nodes[l as usize].bounds, p), box_dist2(&self.nodes[r as usize].bounds, p));
                // The nearer child is pushed last, so it is visited first.
                let (near, far) = if dl <= dr { (l, r) } else { (r, l) };
                stack[sp] = far;
                stack[sp + 1] = near;
                sp += 2;
            }
        }
        let (t, w) = best?;
        let (m, tri) = self.owner[t];
        Some(closest_point(self.meshes[m as usize], m, tri, w, p, best2))
    }
}

/// The [`Closest`] record of triangle `tri` of `mesh` (mesh index `m`) at barycentrics `w`, for
/// query `p` at squared distance `d2`: sign from the interpolated normal.
fn closest_point(mesh: &TriMesh, m: u16, tri: u32, w: [f32; 3], p: Vec3, d2: f32) -> Closest {
    let [a, b, cc] = mesh.corners(tri as usize);
    let point = a * w[0] + b * w[1] + cc * w[2];
    let vi = mesh.triangles[tri as usize];
    let n: Vec3 = (0..3).map(|k| mesh.normals[vi[k] as usize] * w[k]).sum();
    let normal = n.try_normalize().unwrap_or_else(|| (b - a).cross(cc - a).normalize_or(Vec3::Z));
    let uv = if mesh.uv_triangles.len() == mesh.triangles.len() {
        let [u0, u1, u2] = mesh.uv_corners(tri as usize);
        u0 * w[0] + u1 * w[1] + u2 * w[2]
    } else {
        Vec2::ZERO
    };
    let sign = if (p - point).dot(normal) >= 0.0 { 1.0 } else { -1.0 };
    Closest { distance: sign * d2.sqrt(), mesh: m, triangle: tri, bary: w, point, normal, uv }
}

/// The closest point to `p` among triangles `tris` of `mesh` (mesh index `m`), brute force, at
/// any distance (`None` only for an empty set).
pub fn closest_among(mesh: &TriMesh, m: u16, tris: &[u32], p: Vec3) -> Option<Closest> {
    let mut best: Option<(f32, u32, [f32; 3])> = None;
    for &t in tris {
        let [a, b, c] = mesh.corners(t as usize);
        let w = closest_on_triangle(p, a, b, c);
        let d2 = (a * w[0] + b * w[1] + c * w[2] - p).length_squared();
        if best.is_none_or(|(bd, _, _)| d2 < bd) {
            best = Some((d2, t, w));
        }
    }
    best.map(|(d2, t, w)| closest_point(mesh, m, t, w, p, d2))
}

/// The triangles of `mesh` reachable from `start` through triangles sharing a vertex without
/// leaving the ball `(centre, radius)` (a triangle is in when its closest point to the centre is):
/// the surface a primitive at `start` may describe, without a neighbouring finger that only
/// happens to lie close in the bind pose. Only triangles with `keep` are entered.
/// `vertex_tris` lists each vertex's triangles.
pub fn connected_within(
    mesh: &TriMesh,
    vertex_tris: &[Vec<u32>],
    start: u32,
    centre: Vec3,
    radius: f32,
    keep: &dyn Fn(u32) -> bool,
) -> Vec<u32> {
    let inside = |t: u32| {
        let [a, b, c] = mesh.corners(t as usize);
        let w = closest_on_triangle(centre, a, b, c);
        (a * w[0] + b * w[1] + c * w[2] - centre).length_squared() <= radius * radius
    };
    let mut seen = std::collections::HashSet::from([start]);
    let mut out = vec![start];
    let mut i = 0;
    while i < out.len() {
        let t = out[i];
        i += 1;
        for &v in &mesh.triangles[t as usize] {
            for &n in &vertex_tris[v as usize] {
                if seen.insert(n) && keep(n) && inside(n) {
                    out.push(n);
                }
            }
        }
    }
    out
}

/// Each vertex's triangles.
pub fn vertex_triangles(mesh: &TriMesh) -> Vec<Vec<u32>> {
    let mut vt = vec![Vec::new(); mesh.positions.len()];
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for &v in tri {
            vt[v as usize].push(t as u32);
        }
    }
    vt
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_signed_distance_matches_the_analytic_one() {
        let m = TriMesh::uv_sphere(Vec3::new(0.1, 0.0, 0.0), 0.05, 48, 96);
        let sd = SurfaceDistance::new(&[&m], 0.01);
        for (k, off) in [-0.008f32, -0.002, 0.0005, 0.004, 0.0095].into_iter().enumerate() {
            let dir = Vec3::new(0.3 + k as f32, -0.5, 0.8).normalize();
            let p = Vec3::new(0.1, 0.0, 0.0) + dir * (0.05 + off);
            let c = sd.query(p).unwrap();
            assert!((c.distance - off).abs() < 4e-4, "{off}: {}", c.distance);
            assert!(c.normal.dot(dir) > 0.99);
        }
        assert!(sd.query(Vec3::new(0.1, 0.0, 0.0)).is_none(), "the centre is farther than the radius");
        assert!(sd.query(Vec3::new(0.3, 0.0, 0.0)).is_none());
    }
}
