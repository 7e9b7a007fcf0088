//! Filling an RGB slab from a function of UV: every voxel takes the value at the UV of its
//! closest surface point (`grid.voxel_uv`, in the atlas of hand `grid.voxel_hand`), e.g. a
//! subject's albedo texture, so the MVP render can be compared with a mesh render of the same
//! texture. Output layout `[S][3][H][W]` ([`crate::slab`]); invalid slots are zero.

use glam::{Vec2, Vec3};
use rayon::prelude::*;

use crate::PrimitiveGrid;

/// An RGB slab with `f(hand, uv)` at every voxel of every valid primitive.
pub fn bake_rgb(grid: &PrimitiveGrid, f: impl Fn(usize, Vec2) -> Vec3 + Sync) -> Vec<f32> {
    let l = grid.layout;
    let s3 = l.s.pow(3);
    let values: Vec<Vec3> =
        (0..grid.len() * s3).into_par_iter().map(|i| f(grid.voxel_hand[i] as usize, grid.voxel_uv[i])).collect();
    let mut slab = vec![0.0f32; l.rgb_len()];
    for (i, c) in values.iter().enumerate() {
        let v = grid.slab_voxel(i / s3, i % s3);
        for k in 0..3 {
            slab[l.rgb_index(v, k)] = c[k];
        }
    }
    slab
}

/// A scalar per voxel (`[S][H][W]`) averaged over depth: `[H][W]`, e.g. to look at 1 − T.
pub fn mean_over_depth(layout: &crate::SlabLayout, per_voxel: &[f32]) -> Vec<f32> {
    let hw = layout.height() * layout.width();
    let s = layout.s;
    (0..hw).map(|yx| (0..s).map(|z| per_voxel[z * hw + yx]).sum::<f32>() / s as f32).collect()
}
