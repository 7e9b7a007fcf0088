//! The ptex-like UV atlas: every cage quad owns one square tile of a grid of cells on [0, 1]², with
//! a small gutter inside each tile, so charts never overlap by construction. The default layout
//! aligns the tiles with every power-of-two texel grid ([`AtlasLayout::aligned`]).
//!
//! Conventions: u to the right, v down the atlas image (v = 0 is the top row, as in
//! [`rh_core::TriMesh`]). Tile `t` covers the square [`AtlasLayout::tile_rect`]; a patch parameter
//! `(s, t) ∈ [0, 1]²` maps to `origin + gutter + (s, t)·inner`. Triangles of a right hand have
//! positive signed UV area `(b − a) × (c − a) > 0`; a mirrored (left) hand keeps the same UVs
//! with flipped winding, so its signed UV areas are negative.

use std::collections::HashMap;

use glam::{Vec2, Vec3};
use rh_core::TriMesh;

use crate::subdivision::QuadMesh;

/// Gutter on each side of a tile, as a fraction of the tile size.
pub const TILE_GUTTER: f32 = 0.04;

/// Which layout a procedural hand's atlas uses (see [`AtlasLayout`]). Captures record it, so that
/// the data sets and runs made with the uniform layout keep their hand.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum AtlasKind {
    /// One cell per tile on the smallest grid that holds them.
    Uniform,
    /// Cell-aligned tiles on a power-of-two grid, the largest 2 × 2 cells.
    #[default]
    Aligned,
}

impl AtlasKind {
    /// The name captures record.
    pub fn name(self) -> &'static str {
        match self {
            AtlasKind::Uniform => "uniform",
            AtlasKind::Aligned => "aligned",
        }
    }

    /// The kind of a recorded name.
    pub fn from_name(name: &str) -> Option<AtlasKind> {
        [AtlasKind::Uniform, AtlasKind::Aligned].into_iter().find(|k| k.name() == name)
    }

    /// [`AtlasKind::from_name`], or the message that says which names exist.
    pub fn parse(name: &str) -> Result<AtlasKind, String> {
        Self::from_name(name).ok_or_else(|| format!("{name:?} is not \"uniform\" or \"aligned\""))
    }
}

/// Square tiles on a square grid of cells.
///
/// Two layouts exist. The **uniform** one ([`AtlasLayout::for_tiles`]) gives every tile one cell of
/// the smallest grid that holds them all, row-major. The **cell-aligned** one
/// ([`AtlasLayout::aligned`]) uses a power-of-two grid, so that the cells' borders are borders of
/// every power-of-two texel grid at least as fine (the primitives' UV grid of every preset), and
/// gives the largest tiles 2 × 2 cells: every tile then holds a whole number of texels on a side,
/// the same number across its whole row, and primitives sit on the surface at a density that
/// follows the tiles' areas instead of beating against the texel grid.
#[derive(Clone, Debug, PartialEq)]
pub struct AtlasLayout {
    /// Cells per side.
    pub grid: u32,
    /// Number of tiles in use.
    pub tiles: u32,
    /// Gutter per side as a fraction of the tile size.
    pub gutter: f32,
    /// Cell-aligned layout: per tile its first cell (column, row) and its side in cells; empty for
    /// the uniform layout (tile `t` at column `t % grid`, row `t / grid`, one cell).
    cells: Vec<[u32; 3]>,
}

impl AtlasLayout {
    /// The uniform layout: the smallest square grid holding `tiles` one-cell tiles.
    pub fn for_tiles(tiles: usize) -> AtlasLayout {
        let grid = (tiles as f64).sqrt().ceil().max(1.0) as u32;
        AtlasLayout { grid, tiles: tiles as u32, gutter: TILE_GUTTER, cells: Vec::new() }
    }

    /// The cell-aligned layout for tiles of the given surface areas: the smallest power-of-two
    /// grid with a cell per tile; the spare cells go, three at a time, to the largest tiles, which
    /// become 2 × 2 cells (ties by index). 2 × 2 tiles fill pairs of rows from the top, then
    /// one-cell tiles take the free cells in row-major order.
    pub fn aligned(areas: &[f32]) -> AtlasLayout {
        let n = areas.len();
        let grid = ((n as f64).sqrt().ceil().max(1.0) as u32).next_power_of_two();
        let g = grid as usize;
        let doubles = ((g * g - n) / 3).min(n);
        let mut order: Vec<usize> = (0..n).collect();
        order.sort_by(|&a, &b| areas[b].total_cmp(&areas[a]).then(a.cmp(&b)));
        let mut big = vec![false; n];
        for &t in &order[..doubles] {
            big[t] = true;
        }
        let mut used = vec![false; g * g];
        let mut cells = vec![[0u32; 3]; n];
        for (next, t) in (0..n).filter(|&t| big[t]).enumerate() {
            let (x, y) = ((next % (g / 2)) * 2, (next / (g / 2)) * 2);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                used[(y + dy) * g + x + dx] = true;
            }
            cells[t] = [x as u32, y as u32, 2];
        }
        let mut free = (0..g * g).filter(|&c| !used[c]);
        for t in (0..n).filter(|&t| !big[t]) {
            // n + 3·doubles ≤ g², so a free cell is left for every one-cell tile.
            let c = free.next().unwrap_or(0);
            cells[t] = [(c % g) as u32, (c / g) as u32, 1];
        }
        AtlasLayout { grid, tiles: n as u32, gutter: TILE_GUTTER, cells }
    }

    /// Whether this is the cell-aligned layout.
    pub fn is_aligned(&self) -> bool {
        !self.cells.is_empty()
    }

    /// Size of one cell in UV units.
    pub fn cell_size(&self) -> f32 {
        1.0 / self.grid as f32
    }

    /// UV origin and side of tile `tile`.
    pub fn tile_rect(&self, tile: u32) -> (Vec2, f32) {
        let size = self.cell_size();
        match self.cells.get(tile as usize) {
            Some(&[x, y, k]) => (Vec2::new(x as f32, y as f32) * size, k as f32 * size),
            None => (Vec2::new((tile % self.grid) as f32, (tile / self.grid) as f32) * size, size),
        }
    }

    /// UV of patch parameter `p` in tile `tile`.
    pub fn uv(&self, tile: u32, p: Vec2) -> Vec2 {
        let (origin, size) = self.tile_rect(tile);
        origin + Vec2::splat(self.gutter * size) + p * (size * (1.0 - 2.0 * self.gutter))
    }

    /// Fraction of [0, 1]² covered by the inner parts of the used tiles.
    pub fn coverage(&self) -> f32 {
        let inner = 1.0 - 2.0 * self.gutter;
        (0..self.tiles).map(|t| (self.tile_rect(t).1 * inner).powi(2)).sum()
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
        let size = l.cell_size();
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

    #[test]
    fn aligned_tiles_hold_whole_texels_of_every_finer_power_of_two_grid() {
        // 514 tiles (the procedural cage's count) of varied areas: a 32-cell grid, 170 tiles of
        // 2 × 2 cells (the largest), every cell used.
        let areas: Vec<f32> = (0..514).map(|t| 1.0 + ((t * 37) % 101) as f32).collect();
        let l = AtlasLayout::aligned(&areas);
        assert!(l.is_aligned() && l.grid == 32 && l.tiles == 514);
        let sides: Vec<f32> = (0..l.tiles).map(|t| l.tile_rect(t).1 * l.grid as f32).collect();
        let big = sides.iter().filter(|&&k| k == 2.0).count();
        assert_eq!((big, sides.iter().filter(|&&k| k == 1.0).count()), (170, 344));
        let threshold = (0..514).filter(|&t| sides[t] == 2.0).map(|t| areas[t]).fold(f32::MAX, f32::min);
        assert!((0..514).all(|t| sides[t] == 2.0 || areas[t] <= threshold), "the largest tiles are the big ones");
        for w in [32usize, 64, 128] {
            // Every texel centre of the w-grid lies in the interior of at most one tile, and each
            // tile holds (k·w/grid)² of them, on whole rows and columns.
            let mut owner = vec![None; w * w];
            for t in 0..l.tiles {
                let (a, b) = (l.uv(t, Vec2::ZERO), l.uv(t, Vec2::ONE));
                assert!(a.min_element() > 0.0 && b.max_element() < 1.0);
                let mut n = 0;
                for (c, o) in owner.iter_mut().enumerate() {
                    let x = Vec2::new((c % w) as f32 + 0.5, (c / w) as f32 + 0.5) / w as f32;
                    if x.cmpgt(a).all() && x.cmplt(b).all() {
                        assert!(o.replace(t).is_none(), "texel {c} in two tiles");
                        n += 1;
                    }
                }
                let k = sides[t as usize] as usize * w / l.grid as usize;
                assert_eq!(n, k * k, "tile {t} at w = {w}");
            }
            assert!(owner.iter().all(|o| o.is_some()), "every texel has a tile at w = {w}");
        }
        // Fewer tiles than a power-of-two square: the spare cells still go to the largest; more
        // spare cells than three per tile: every tile is 2 × 2.
        let l = AtlasLayout::aligned(&[1.0; 10]);
        assert_eq!(l.grid, 4);
        assert_eq!((0..10).filter(|&t| l.tile_rect(t).1 * 4.0 == 2.0).count(), 2);
        let l = AtlasLayout::aligned(&[1.0; 5]);
        assert_eq!(l.grid, 4);
        assert_eq!((0..5).filter(|&t| l.tile_rect(t).1 * 4.0 == 2.0).count(), 3);
        assert_eq!(AtlasKind::from_name(AtlasKind::Uniform.name()), Some(AtlasKind::Uniform));
        assert_eq!(AtlasKind::from_name("aligned"), Some(AtlasKind::Aligned));
        assert_eq!(AtlasKind::from_name("ptex"), None);
        assert!(AtlasKind::parse("ptex").unwrap_err().contains("\"ptex\" is not"));
    }
}
