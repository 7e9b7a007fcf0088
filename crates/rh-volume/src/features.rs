//! Per-voxel teacher features for one (pose, camera, light), and the joint-angle tiling.
//!
//! Teacher input (`docs/ARCHITECTURE.md`, "The teacher"), one `Vec<f32>` of shape `[7S][H][W]` (channels-first, slab
//! layout of [`crate::slab`], H = w·S, W = hands·w·S):
//! - channels `0 .. 3S`: unit direction toward the light in the primitive's local frame, `Rᵀ·ω`,
//!   channel `z·3 + c` = component c (tangent, bitangent, normal) of depth slice z;
//! - channels `3S .. 6S`: unit direction toward the camera, `Rᵀ·v`, channel `3S + z·3 + c`;
//! - channels `6S .. 7S`: `1 − T` from the deep shadow map, channel `6S + z`.
//!
//! Directions are taken at each voxel centre (a point light's direction varies across the
//! hand). Invalid slots are zero. The joint tiling repeats each hand's θ (25 values) over an
//! `R × R` block: shape `[25][R][hands·R]`, hand h in columns `h·R .. (h + 1)·R`, matching the
//! slab's side-by-side hands.

use glam::Vec3;
use rayon::prelude::*;
use rh_light::Light;

use crate::{DeepShadow, PrimitiveGrid, Result, VolumeError};

/// Number of joint angles per hand (rh-hand's `POSE_DIM`).
pub const POSE_DIM: usize = 25;

/// Number of feature channels per depth slice (light 3, view 3, shadow 1).
pub const TEACHER_CHANNELS_PER_SLICE: usize = 7;

/// Teacher features `[7S][H][W]` for a camera centred at `camera_origin` (world, metres).
pub fn teacher_features(
    grid: &PrimitiveGrid,
    camera_origin: Vec3,
    light: &Light,
    shadow: &DeepShadow,
) -> Result<Vec<f32>> {
    let l = grid.layout;
    if shadow.layout != l || shadow.transmittance.len() != l.voxels() {
        return Err(VolumeError::mismatch("deep shadow map and primitive grid have different slab layouts"));
    }
    if !camera_origin.is_finite() {
        return Err(VolumeError::invalid("camera origin", format!("{camera_origin} is not finite")));
    }
    let (s, hw) = (l.s, l.height() * l.width());
    let s3 = s * s * s;
    let mut out = vec![0.0f32; TEACHER_CHANNELS_PER_SLICE * s * hw];
    // Per primitive: (slab voxel, light dir, view dir) for each of its voxels, then scatter.
    let per_prim: Vec<Vec<(usize, Vec3, Vec3)>> = (0..grid.len())
        .into_par_iter()
        .map(|k| {
            let rt = grid.primitives[k].rotation.transpose();
            (0..s3)
                .map(|vl| {
                    let x = grid.voxel_position(k, vl);
                    let inc = light.incident(x);
                    let view = (camera_origin - x).normalize_or(Vec3::Z);
                    (grid.slab_voxel(k, vl), (rt * inc.dir).normalize_or_zero(), (rt * view).normalize_or_zero())
                })
                .collect()
        })
        .collect();
    for voxels in per_prim {
        for (v, ld, vd) in voxels {
            let (z, yx) = (v / hw, v % hw);
            for c in 0..3 {
                out[(z * 3 + c) * hw + yx] = ld[c];
                out[(3 * s + z * 3 + c) * hw + yx] = vd[c];
            }
            out[(6 * s + z) * hw + yx] = 1.0 - shadow.transmittance[v];
        }
    }
    Ok(out)
}

/// Joint-angle tiling `[25][r][hands·r]` of one θ per hand.
pub fn joint_tiling(thetas: &[&[f32]], r: usize) -> Result<Vec<f32>> {
    if r == 0 || thetas.is_empty() {
        return Err(VolumeError::invalid("joint tiling", "needs r ≥ 1 and at least one hand"));
    }
    for (h, t) in thetas.iter().enumerate() {
        if t.len() != POSE_DIM {
            return Err(VolumeError::invalid(
                format!("theta[{h}]"),
                format!("{} values, expected {POSE_DIM}", t.len()),
            ));
        }
        if let Some(i) = t.iter().position(|v| !v.is_finite()) {
            return Err(VolumeError::invalid(format!("theta[{h}][{i}]"), "not finite"));
        }
    }
    let width = thetas.len() * r;
    let mut out = vec![0.0f32; POSE_DIM * r * width];
    for j in 0..POSE_DIM {
        for y in 0..r {
            for (h, t) in thetas.iter().enumerate() {
                let row = (j * r + y) * width + h * r;
                out[row..row + r].fill(t[j]);
            }
        }
    }
    Ok(out)
}
