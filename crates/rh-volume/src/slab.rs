//! The voxel slab layout shared by the grid, the render plan, the bake and the features.
//!
//! One hand's primitives form a w×w grid in UV (column `i` along u, row `j` along v, v down);
//! primitive `(i, j)` owns slab pixels `x ∈ [i·S, i·S + S)`, `y ∈ [j·S, j·S + S)`. With several
//! hands the slabs sit **side by side**: hand `h` is shifted by `h·w·S` in x, so the slab is
//! `W × H = (hands·w·S) × (w·S)`. Inside a primitive, voxel `(ix, iy, iz)` lies along the local
//! tangent (≈ +u), bitangent (≈ +v) and normal (outward) axes.
//!
//! Indices (all row-major, C order):
//! - primitive index `p = (h·w + j)·w + i`;
//! - spatial voxel index `v = (z·H + y)·W + x` (what a [`crate::RenderPlan`] stores);
//! - per-slice vector features are **depth-slice major**: an RGB slab is `[S][3][H][W]`, index
//!   `((z·3 + c)·H + y)·W + x`, i.e. `3S` channels where channel `z·3 + c` is component `c` of
//!   depth slice `z` (the teacher's per-slice channel grouping). A scalar per voxel is `[S][H][W]`.

use crate::{Result, VolumeError};

/// Sizes of a slab: number of hands, primitives per side `w`, voxels per side `S`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SlabLayout {
    pub hands: usize,
    pub w: usize,
    pub s: usize,
}

impl SlabLayout {
    pub fn new(hands: usize, w: usize, s: usize) -> Result<SlabLayout> {
        if hands == 0 || w == 0 || s < 2 {
            return Err(VolumeError::invalid("slab layout", format!("hands {hands}, w {w}, S {s}: need ≥1, ≥1, ≥2")));
        }
        Ok(SlabLayout { hands, w, s })
    }
    /// Slab width in voxels (`hands·w·S`).
    pub fn width(&self) -> usize {
        self.hands * self.w * self.s
    }
    /// Slab height in voxels (`w·S`).
    pub fn height(&self) -> usize {
        self.w * self.s
    }
    /// Number of primitive slots (valid or not): `hands·w·w`.
    pub fn primitive_slots(&self) -> usize {
        self.hands * self.w * self.w
    }
    /// Number of voxels (`S·H·W`).
    pub fn voxels(&self) -> usize {
        self.s * self.height() * self.width()
    }
    /// Length of an RGB slab (`3·S·H·W`).
    pub fn rgb_len(&self) -> usize {
        3 * self.voxels()
    }
    /// Primitive index of hand `h`, column `i`, row `j`.
    pub fn primitive_index(&self, h: usize, i: usize, j: usize) -> usize {
        (h * self.w + j) * self.w + i
    }
    /// (hand, column, row) of a primitive index.
    pub fn primitive_coords(&self, p: usize) -> (usize, usize, usize) {
        let i = p % self.w;
        let j = (p / self.w) % self.w;
        (p / (self.w * self.w), i, j)
    }
    /// Slab pixel of the primitive's voxel (0, 0).
    pub fn primitive_origin(&self, p: usize) -> (usize, usize) {
        let (h, i, j) = self.primitive_coords(p);
        ((h * self.w + i) * self.s, j * self.s)
    }
    /// Spatial voxel index of voxel `(ix, iy, iz)` of primitive `p`.
    pub fn voxel_index(&self, p: usize, ix: usize, iy: usize, iz: usize) -> usize {
        let (x0, y0) = self.primitive_origin(p);
        (iz * self.height() + y0 + iy) * self.width() + x0 + ix
    }
    /// Index of component `c` (of `n`) of spatial voxel `v` in a depth-slice-major `[S][n][H][W]`
    /// array.
    pub fn component_index(&self, v: usize, c: usize, n: usize) -> usize {
        let hw = self.height() * self.width();
        let (z, yx) = (v / hw, v % hw);
        (z * n + c) * hw + yx
    }
    /// Index into an RGB slab `[S][3][H][W]`.
    pub fn rgb_index(&self, v: usize, c: usize) -> usize {
        self.component_index(v, c, 3)
    }
    /// Index into a channels-last RGB slab `[H][W][3S]` (channel `z·3 + c`), the memory order
    /// of a channels-last `[1, 3S, H, W]` tensor.
    pub fn channels_last_rgb_index(&self, v: usize, c: usize) -> usize {
        let hw = self.height() * self.width();
        let (z, yx) = (v / hw, v % hw);
        yx * 3 * self.s + z * 3 + c
    }
    /// An RGB slab `[S][3][H][W]` rewritten channels-last, `[H][W][3S]`.
    pub fn rgb_channels_last(&self, planar: &[f32]) -> Vec<f32> {
        let mut out = vec![0.0; planar.len()];
        for v in 0..self.voxels() {
            for c in 0..3 {
                out[self.channels_last_rgb_index(v, c)] = planar[self.rgb_index(v, c)];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn voxel_indices_are_a_bijection() {
        let l = SlabLayout::new(2, 3, 4).unwrap();
        let mut seen = vec![false; l.voxels()];
        for p in 0..l.primitive_slots() {
            for iz in 0..4 {
                for iy in 0..4 {
                    for ix in 0..4 {
                        let v = l.voxel_index(p, ix, iy, iz);
                        assert!(!seen[v]);
                        seen[v] = true;
                    }
                }
            }
        }
        assert!(seen.iter().all(|s| *s));
        let mut rgb = vec![false; l.rgb_len()];
        for v in 0..l.voxels() {
            for c in 0..3 {
                let k = l.rgb_index(v, c);
                assert!(!rgb[k]);
                rgb[k] = true;
            }
        }
        let mut hwc = vec![false; l.rgb_len()];
        for v in 0..l.voxels() {
            for c in 0..3 {
                let k = l.channels_last_rgb_index(v, c);
                assert!(!hwc[k]);
                hwc[k] = true;
            }
        }
        assert_eq!(l.channels_last_rgb_index(l.height() * l.width() + 5, 2), 5 * 3 * l.s + 3 + 2);
        assert_eq!(l.primitive_coords(l.primitive_index(1, 2, 0)), (1, 2, 0));
    }
}
