//! From UV to the surface: which triangle of a mesh's atlas covers a UV point, and the surface
//! point, normal and UV Jacobian there.
//!
//! A uniform grid over [0, 1]² lists the triangles whose UV bounding box overlaps each cell, so a
//! lookup tests a handful of triangles. A point that no triangle contains (atlas gutters, chart
//! borders) may be **snapped** to the closest triangle within `snap` (in UV units): texels whose
//! centre falls just outside a chart still get a primitive, so chart borders leave no holes.

use glam::{Vec2, Vec3};
use rh_core::TriMesh;

use crate::{Result, VolumeError};

/// A point on the mesh found from a UV coordinate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    pub triangle: u32,
    /// Barycentric weights of the triangle's corners.
    pub bary: [f32; 3],
    /// UV of the point (the query, or its snapped position).
    pub uv: Vec2,
    /// World position (metres).
    pub position: Vec3,
    /// Unit interpolated vertex normal (the face normal where that degenerates).
    pub normal: Vec3,
    /// Surface Jacobian of the UV map: metres per unit u and per unit v.
    pub dpdu: Vec3,
    pub dpdv: Vec3,
}

/// UV-space acceleration grid of one mesh.
pub struct UvLocator {
    cells: usize,
    start: Vec<u32>,
    tris: Vec<u32>,
}

/// Barycentrics of `p` in the 2D triangle `(a, b, c)`; `None` when it is degenerate.
fn bary2(p: Vec2, a: Vec2, b: Vec2, c: Vec2) -> Option<[f32; 3]> {
    let (e1, e2, d) = (b - a, c - a, p - a);
    let det = e1.perp_dot(e2);
    if det.abs() < 1e-14 {
        return None;
    }
    let l1 = d.perp_dot(e2) / det;
    let l2 = e1.perp_dot(d) / det;
    Some([1.0 - l1 - l2, l1, l2])
}

/// Closest point of triangle `(a, b, c)` to `p` in 2D, as barycentrics, by clamping to the edges.
fn closest_bary2(p: Vec2, a: Vec2, b: Vec2, c: Vec2) -> Option<[f32; 3]> {
    let bc = bary2(p, a, b, c)?;
    if bc.iter().all(|&x| x >= 0.0) {
        return Some(bc);
    }
    let seg = |p: Vec2, a: Vec2, b: Vec2| -> f32 {
        let ab = b - a;
        ((p - a).dot(ab) / ab.length_squared().max(1e-20)).clamp(0.0, 1.0)
    };
    let cands = [
        {
            let s = seg(p, a, b);
            [1.0 - s, s, 0.0]
        },
        {
            let s = seg(p, b, c);
            [0.0, 1.0 - s, s]
        },
        {
            let s = seg(p, a, c);
            [1.0 - s, 0.0, s]
        },
    ];
    let at = |w: &[f32; 3]| a * w[0] + b * w[1] + c * w[2];
    cands.into_iter().min_by(|x, y| (at(x) - p).length_squared().total_cmp(&(at(y) - p).length_squared()))
}

impl UvLocator {
    /// Builds the grid; fails when the mesh has no UVs or is invalid.
    pub fn new(mesh: &TriMesh) -> Result<UvLocator> {
        mesh.validate()?;
        if mesh.uv_triangles.len() != mesh.triangles.len() || mesh.triangles.is_empty() {
            return Err(VolumeError::invalid(
                "mesh.uv_triangles",
                "the mesh needs a UV atlas (one UV triangle per triangle)",
            ));
        }
        let n = mesh.triangles.len();
        let cells = ((n as f32 / 2.0).sqrt().ceil() as usize).clamp(8, 1024);
        let cell_range = |uv: [Vec2; 3]| {
            let lo = uv[0].min(uv[1]).min(uv[2]);
            let hi = uv[0].max(uv[1]).max(uv[2]);
            let f = |x: f32| ((x * cells as f32).floor() as i64).clamp(0, cells as i64 - 1) as usize;
            (f(lo.x), f(hi.x), f(lo.y), f(hi.y))
        };
        let mut count = vec![0u32; cells * cells + 1];
        for t in 0..n {
            let (x0, x1, y0, y1) = cell_range(mesh.uv_corners(t));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    count[y * cells + x + 1] += 1;
                }
            }
        }
        for k in 1..count.len() {
            count[k] += count[k - 1];
        }
        let start = count.clone();
        let mut fill = count;
        let mut tris = vec![0u32; start[cells * cells] as usize];
        for t in 0..n {
            let (x0, x1, y0, y1) = cell_range(mesh.uv_corners(t));
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let c = y * cells + x;
                    tris[fill[c] as usize] = t as u32;
                    fill[c] += 1;
                }
            }
        }
        Ok(UvLocator { cells, start, tris })
    }

    fn cell_tris(&self, x: usize, y: usize) -> &[u32] {
        let c = y * self.cells + x;
        &self.tris[self.start[c] as usize..self.start[c + 1] as usize]
    }

    /// The surface point at `uv`: the triangle containing it, else (when `snap > 0`) the closest
    /// triangle within `snap` UV units. `None` when nothing covers it.
    pub fn locate(&self, mesh: &TriMesh, uv: Vec2, snap: f32) -> Option<SurfacePoint> {
        let cf = |x: f32| ((x * self.cells as f32).floor() as i64).clamp(0, self.cells as i64 - 1) as usize;
        let (cx, cy) = (cf(uv.x), cf(uv.y));
        for &t in self.cell_tris(cx, cy) {
            let [a, b, c] = mesh.uv_corners(t as usize);
            if let Some(w) = bary2(uv, a, b, c)
                && w.iter().all(|&x| x >= -1e-6)
            {
                return Some(self.point(mesh, t, w));
            }
        }
        if snap <= 0.0 {
            return None;
        }
        let mut best: Option<(f32, u32, [f32; 3])> = None;
        for y in cf(uv.y - snap)..=cf(uv.y + snap) {
            for x in cf(uv.x - snap)..=cf(uv.x + snap) {
                for &t in self.cell_tris(x, y) {
                    let [a, b, c] = mesh.uv_corners(t as usize);
                    if let Some(w) = closest_bary2(uv, a, b, c) {
                        let d = (a * w[0] + b * w[1] + c * w[2] - uv).abs().max_element();
                        if d <= snap && best.is_none_or(|(bd, _, _)| d < bd) {
                            best = Some((d, t, w));
                        }
                    }
                }
            }
        }
        best.map(|(_, t, w)| self.point(mesh, t, w))
    }

    fn point(&self, mesh: &TriMesh, t: u32, w: [f32; 3]) -> SurfacePoint {
        surface_point(mesh, t, w)
    }
}

/// The surface point of triangle `t` at barycentrics `w` (position, normal, UV and the UV
/// Jacobian). Indices must be in range (the caller's mesh has the triangle).
pub fn surface_point(mesh: &TriMesh, t: u32, w: [f32; 3]) -> SurfacePoint {
    let tri = mesh.triangles[t as usize];
    let [p0, p1, p2] = mesh.corners(t as usize);
    let [u0, u1, u2] = mesh.uv_corners(t as usize);
    let position = p0 * w[0] + p1 * w[1] + p2 * w[2];
    let face = (p1 - p0).cross(p2 - p0).normalize_or(Vec3::Z);
    let n = tri.iter().zip(w).map(|(&v, wk)| mesh.normals[v as usize] * wk).sum::<Vec3>();
    let normal = if n.length_squared() > 1e-12 { n.normalize() } else { face };
    let (e1, e2) = (p1 - p0, p2 - p0);
    let (d1, d2) = (u1 - u0, u2 - u0);
    let det = d1.perp_dot(d2);
    let (dpdu, dpdv) = if det.abs() > 1e-14 {
        ((e1 * d2.y - e2 * d1.y) / det, (e2 * d1.x - e1 * d2.x) / det)
    } else {
        (Vec3::ZERO, Vec3::ZERO)
    };
    SurfacePoint { triangle: t, bary: w, uv: u0 * w[0] + u1 * w[1] + u2 * w[2], position, normal, dpdu, dpdv }
}

/// An orthonormal frame `(t, b, n)` at a surface point: `n` the normal, `t` the u direction made
/// orthogonal to `n`, `b` the v direction made orthogonal to both (Gram–Schmidt). `b` follows +v,
/// so the frame is left-handed where the atlas is mirrored (a left hand); `b = n × t` where the
/// Jacobian degenerates.
pub fn tangent_frame(sp: &SurfacePoint) -> [Vec3; 3] {
    let n = sp.normal;
    let mut t = sp.dpdu - n * n.dot(sp.dpdu);
    if t.length_squared() < 1e-16 {
        t = n.any_orthonormal_vector();
    }
    let t = t.normalize();
    let b = sp.dpdv - n * n.dot(sp.dpdv) - t * t.dot(sp.dpdv);
    let b = if b.length_squared() > 1e-16 { b.normalize() } else { n.cross(t) };
    [t, b, n]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sphere_uv_lookup_inverts_the_parameterisation() {
        let m = TriMesh::uv_sphere(Vec3::ZERO, 1.0, 24, 48);
        let loc = UvLocator::new(&m).unwrap();
        for &(u, v) in &[(0.1f32, 0.3f32), (0.55, 0.5), (0.9, 0.8)] {
            let sp = loc.locate(&m, Vec2::new(u, v), 0.0).unwrap();
            let theta = std::f32::consts::PI * v;
            let phi = std::f32::consts::TAU * u;
            let exact = Vec3::new(theta.sin() * phi.sin(), theta.cos(), theta.sin() * phi.cos());
            assert!((sp.position - exact).length() < 0.01, "{u},{v}: {} vs {exact}", sp.position);
            // d/du of the parameterisation: 2π sinθ (cos φ, 0, −sin φ).
            let dpdu = std::f32::consts::TAU * theta.sin() * Vec3::new(phi.cos(), 0.0, -phi.sin());
            assert!((sp.dpdu - dpdu).length() / dpdu.length() < 0.1, "flat triangles: chord, not tangent");
            let [t, b, n] = tangent_frame(&sp);
            assert!(t.dot(b).abs() < 1e-5 && t.dot(n).abs() < 1e-5 && b.dot(n).abs() < 1e-5);
            assert!(t.dot(dpdu) > 0.0 && b.dot(sp.dpdv) > 0.0);
        }
        assert!(loc.locate(&m, Vec2::new(1.5, 0.5), 0.1).is_none());
        assert!(loc.locate(&m, Vec2::new(1.01, 0.5), 0.05).is_some(), "snapping reaches the chart");
    }
}
