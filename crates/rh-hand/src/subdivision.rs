//! Catmull–Clark subdivision of a closed quad cage, carrying per-vertex attributes (skin
//! weights) with the same stencils and tracking, for every refined quad, the cage face it came
//! from and its corner coordinates in that face's unit square (the ptex-like atlas parameter).
//!
//! Stencils (closed meshes only): face point = mean of the corners; edge point = (v₀ + v₁ + f₀ +
//! f₁) / 4; vertex point = (F + 2R + (n − 3)P) / n with F the mean of adjacent face points, R the
//! mean of adjacent edge midpoints, n the valence. All coefficients are non-negative and sum to
//! 1, so skin weights stay non-negative and keep summing to 1.

use std::collections::HashMap;

use glam::{Vec2, Vec3};

use crate::error::{HandError, Result};

/// A quad mesh with attributes and atlas parameters.
#[derive(Clone, Debug, Default)]
pub struct QuadMesh {
    pub positions: Vec<Vec3>,
    /// Attribute rows, `stride` values per vertex (skin weights over the rig's joints).
    pub attrs: Vec<f32>,
    pub stride: usize,
    /// Counter-clockwise quads seen from outside.
    pub quads: Vec<[u32; 4]>,
    /// The cage face each quad came from.
    pub patch: Vec<u32>,
    /// Corner coordinates of each quad in its patch's unit square.
    pub params: Vec<[Vec2; 4]>,
}

impl QuadMesh {
    /// A cage: every quad is its own patch with corners (0,0), (1,0), (1,1), (0,1).
    pub fn cage(positions: Vec<Vec3>, attrs: Vec<f32>, stride: usize, quads: Vec<[u32; 4]>) -> QuadMesh {
        let n = quads.len();
        let unit = [Vec2::new(0.0, 0.0), Vec2::new(1.0, 0.0), Vec2::new(1.0, 1.0), Vec2::new(0.0, 1.0)];
        QuadMesh { positions, attrs, stride, quads, patch: (0..n as u32).collect(), params: vec![unit; n] }
    }

    /// Attribute row of vertex `v`.
    pub fn attr(&self, v: usize) -> &[f32] {
        &self.attrs[v * self.stride..(v + 1) * self.stride]
    }

    /// One Catmull–Clark step. Fails on open or non-manifold cages.
    pub fn subdivide(&self) -> Result<QuadMesh> {
        let nv = self.positions.len();
        let nf = self.quads.len();
        let s = self.stride;
        let mut edge_index: HashMap<(u32, u32), usize> = HashMap::new();
        let mut edge_faces: Vec<[u32; 2]> = Vec::new();
        let mut edge_count: Vec<u8> = Vec::new();
        let mut edge_verts: Vec<(u32, u32)> = Vec::new();
        let mut face_edges = vec![[0usize; 4]; nf];
        for (f, q) in self.quads.iter().enumerate() {
            for k in 0..4 {
                let (a, b) = (q[k], q[(k + 1) % 4]);
                let key = (a.min(b), a.max(b));
                let e = *edge_index.entry(key).or_insert_with(|| {
                    edge_faces.push([u32::MAX; 2]);
                    edge_count.push(0);
                    edge_verts.push(key);
                    edge_faces.len() - 1
                });
                let c = edge_count[e] as usize;
                if c >= 2 {
                    return Err(HandError::invalid("cage", format!("edge {key:?} has more than two faces")));
                }
                edge_faces[e][c] = f as u32;
                edge_count[e] += 1;
                face_edges[f][k] = e;
            }
        }
        if let Some(e) = edge_count.iter().position(|&c| c != 2) {
            return Err(HandError::invalid("cage", format!("edge {:?} is on a boundary", edge_verts[e])));
        }
        let ne = edge_verts.len();
        // Face points.
        let mut fp = vec![Vec3::ZERO; nf];
        let mut fa = vec![0f32; nf * s];
        for (f, q) in self.quads.iter().enumerate() {
            for &v in q {
                fp[f] += self.positions[v as usize] * 0.25;
                for k in 0..s {
                    fa[f * s + k] += self.attrs[v as usize * s + k] * 0.25;
                }
            }
        }
        // Edge points.
        let mut ep = vec![Vec3::ZERO; ne];
        let mut ea = vec![0f32; ne * s];
        for e in 0..ne {
            let (a, b) = (edge_verts[e].0 as usize, edge_verts[e].1 as usize);
            let [f0, f1] = edge_faces[e].map(|f| f as usize);
            ep[e] = (self.positions[a] + self.positions[b] + fp[f0] + fp[f1]) * 0.25;
            for k in 0..s {
                ea[e * s + k] =
                    (self.attrs[a * s + k] + self.attrs[b * s + k] + fa[f0 * s + k] + fa[f1 * s + k]) * 0.25;
            }
        }
        // Vertex points.
        let mut fsum = vec![Vec3::ZERO; nv];
        let mut fasum = vec![0f32; nv * s];
        let mut valence = vec![0u32; nv];
        for (f, q) in self.quads.iter().enumerate() {
            for &v in q {
                let v = v as usize;
                fsum[v] += fp[f];
                valence[v] += 1;
                for k in 0..s {
                    fasum[v * s + k] += fa[f * s + k];
                }
            }
        }
        let mut rsum = vec![Vec3::ZERO; nv];
        let mut rasum = vec![0f32; nv * s];
        for &(a, b) in &edge_verts {
            let (a, b) = (a as usize, b as usize);
            let mid = (self.positions[a] + self.positions[b]) * 0.5;
            rsum[a] += mid;
            rsum[b] += mid;
            for k in 0..s {
                let m = (self.attrs[a * s + k] + self.attrs[b * s + k]) * 0.5;
                rasum[a * s + k] += m;
                rasum[b * s + k] += m;
            }
        }
        let total = nv + ne + nf;
        let mut positions = Vec::with_capacity(total);
        let mut attrs = Vec::with_capacity(total * s);
        for v in 0..nv {
            let n = valence[v] as f32;
            if valence[v] < 3 {
                return Err(HandError::invalid("cage", format!("vertex {v} has valence {}", valence[v])));
            }
            let p = self.positions[v];
            positions.push((fsum[v] / n + rsum[v] * (2.0 / n) + p * (n - 3.0)) / n);
            for k in 0..s {
                let a = self.attrs[v * s + k];
                attrs.push((fasum[v * s + k] / n + rasum[v * s + k] * (2.0 / n) + a * (n - 3.0)) / n);
            }
        }
        positions.extend_from_slice(&ep);
        attrs.extend_from_slice(&ea);
        positions.extend_from_slice(&fp);
        attrs.extend_from_slice(&fa);
        // Children.
        let mut quads = Vec::with_capacity(nf * 4);
        let mut patch = Vec::with_capacity(nf * 4);
        let mut params = Vec::with_capacity(nf * 4);
        for (f, q) in self.quads.iter().enumerate() {
            let e = face_edges[f].map(|e| (nv + e) as u32);
            let c = (nv + ne + f) as u32;
            let pr = self.params[f];
            let mid = |a: usize, b: usize| (pr[a] + pr[b]) * 0.5;
            let center = (pr[0] + pr[1] + pr[2] + pr[3]) * 0.25;
            for k in 0..4 {
                let prev = (k + 3) % 4;
                quads.push([q[k], e[k], c, e[prev]]);
                params.push([pr[k], mid(k, (k + 1) % 4), center, mid(prev, k)]);
                patch.push(self.patch[f]);
            }
        }
        Ok(QuadMesh { positions, attrs, stride: s, quads, patch, params })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit cube cage centred at the origin with outward quads.
    pub(crate) fn cube() -> QuadMesh {
        let p: Vec<Vec3> = (0..8)
            .map(|i| Vec3::new((i & 1) as f32 - 0.5, ((i >> 1) & 1) as f32 - 0.5, ((i >> 2) & 1) as f32 - 0.5))
            .collect();
        let quads = vec![[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
        let attrs: Vec<f32> = (0..8).flat_map(|i| [(i & 1) as f32, 1.0 - (i & 1) as f32]).collect();
        QuadMesh::cage(p, attrs, 2, quads)
    }

    #[test]
    fn cube_subdivides_to_a_closed_rounded_mesh() {
        let mut m = cube();
        for _ in 0..3 {
            m = m.subdivide().unwrap();
        }
        assert_eq!(m.quads.len(), 6 * 64);
        // Euler characteristic of a sphere: V - E + F = 2, with E = 2F for quads.
        assert_eq!(m.positions.len() as i64 - 2 * m.quads.len() as i64 + m.quads.len() as i64, 2);
        // Attributes stay a partition of unity.
        for v in 0..m.positions.len() {
            let a = m.attr(v);
            assert!((a[0] + a[1] - 1.0).abs() < 1e-5 && a[0] >= 0.0 && a[1] >= 0.0);
        }
        // Shrinks towards a sphere inside the cube, symmetric about the centre.
        let r: Vec<f32> = m.positions.iter().map(|p| p.length()).collect();
        let (lo, hi) = r.iter().fold((f32::MAX, 0.0f32), |(a, b), &x| (a.min(x), b.max(x)));
        assert!(lo > 0.3 && hi < 0.87 && hi / lo < 1.6, "{lo} {hi}");
        let c = m.positions.iter().copied().sum::<Vec3>() / m.positions.len() as f32;
        assert!(c.length() < 1e-5);
        // Every child quad's params lie in its patch's unit square.
        assert!(m.params.iter().flatten().all(|p| p.x >= 0.0 && p.x <= 1.0 && p.y >= 0.0 && p.y <= 1.0));
    }

    #[test]
    fn open_cage_is_an_error() {
        let mut m = cube();
        m.quads.pop();
        m.patch.pop();
        m.params.pop();
        assert!(m.subdivide().is_err());
    }
}
