//! The ptex-like UV atlas: every cage quad owns one square tile of a g×g grid on [0, 1]², with a
//! small gutter inside each tile, so charts never overlap by construction.
//!
//! Conventions: u to the right, v down the atlas image (v = 0 is the top row, as in
//! [`rh_core::TriMesh`]). Tile `t` sits at column `t % g`, row `t / g`; a patch parameter
//! `(s, t) ∈ [0, 1]²` maps to `origin + gutter + (s, t)·inner`. Triangles of a right hand have
//! positive signed UV area `(b − a) × (c − a) > 0`; a mirrored (left) hand keeps the same UVs
//! with flipped winding, so its signed UV areas are negative.

use std::collections::HashMap;

use glam::{Vec2, Vec3};
use rh_core::TriMesh;

use crate::subdivision::QuadMesh;

/// Gutter on each side of a tile, as a fraction of the tile size.
pub const TILE_GUTTER: f32 = 0.04;

/// A square grid of square tiles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AtlasLayout {
    /// Tiles per side.
    pub grid: u32,
    /// Number of tiles in use (the first `tiles` cells in row-major order).
    pub tiles: u32,
    /// Gutter per side as a fraction of the tile size.
    pub gutter: f32,
}

impl AtlasLayout {
    /// The smallest square grid holding `tiles` tiles.
    pub fn for_tiles(tiles: usize) -> AtlasLayout {
        let grid = (tiles as f64).sqrt().ceil().max(1.0) as u32;
        AtlasLayout { grid, tiles: tiles as u32, gutter: TILE_GUTTER }
    }

    /// Size of one tile in UV units.
    pub fn tile_size(&self) -> f32 {
        1.0 / self.grid as f32
    }

    /// UV of patch parameter `p` in tile `tile`.
    pub fn uv(&self, tile: u32, p: Vec2) -> Vec2 {
        let size = self.tile_size();
        let origin = Vec2::new((tile % self.grid) as f32, (tile / self.grid) as f32) * size;
        origin + Vec2::splat(self.gutter * size) + p * (size * (1.0 - 2.0 * self.gutter))
    }

    /// Fraction of [0, 1]² covered by the inner parts of the used tiles.
    pub fn coverage(&self) -> f32 {
        let inner = 1.0 - 2.0 * self.gutter;
        self.tiles as f32 * inner * inner / (self.grid * self.grid) as f32
    }
}

/// Triangulates a refined quad mesh (two triangles per quad) with face-varying atlas UVs; UVs
/// are shared between triangles of the same tile. Normals are recomputed.
pub fn to_trimesh(mesh: &QuadMesh, layout: &AtlasLayout, level: u32) -> TriMesh {
    let res = (1u32 << level) as f32;
    let mut uv_index: HashMap<(u32, i32, i32), u32> = HashMap::new();
    let mut out = TriMesh {
        positions: mesh.positions.clone(),
        normals: vec![Vec3::Z; mesh.positions.len()],
        ..Default::default()
    };
    for (f, q) in mesh.quads.iter().enumerate() {
        let patch = mesh.patch[f];
        let uv: [u32; 4] = std::array::from_fn(|k| {
            let p = mesh.params[f][k];
            let key = (patch, (p.x * res).round() as i32, (p.y * res).round() as i32);
            *uv_index.entry(key).or_insert_with(|| {
                out.uvs.push(layout.uv(patch, p));
                (out.uvs.len() - 1) as u32
            })
        });
        out.triangles.push([q[0], q[1], q[2]]);
        out.uv_triangles.push([uv[0], uv[1], uv[2]]);
        out.triangles.push([q[0], q[2], q[3]]);
        out.uv_triangles.push([uv[0], uv[2], uv[3]]);
    }
    out.recompute_normals();
    out
}

/// Signed area of a UV triangle ((b − a) × (c − a) / 2).
pub fn signed_uv_area(t: [Vec2; 3]) -> f32 {
    0.5 * (t[1] - t[0]).perp_dot(t[2] - t[0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_are_disjoint_and_inside_the_unit_square() {
        let l = AtlasLayout::for_tiles(450);
        assert_eq!(l.grid, 22);
        let size = l.tile_size();
        for t in 0..l.tiles {
            let a = l.uv(t, Vec2::ZERO);
            let b = l.uv(t, Vec2::ONE);
            assert!(a.min_element() > 0.0 && b.max_element() < 1.0);
            // The tile interior stays inside its own cell.
            let cell = Vec2::new((t % l.grid) as f32, (t / l.grid) as f32) * size;
            assert!(a.cmpgt(cell).all() && b.cmplt(cell + Vec2::splat(size)).all());
        }
        assert!(l.coverage() > 0.75, "{}", l.coverage());
    }
}
