//! Linear blend skinning: per-vertex weights over at most four joints, and the posing kernel.
//!
//! `x' = Σ_k w_k · S_{j_k} · x` with `S_j = G_j · B_j⁻¹` the skinning matrices of the rig (see
//! [`crate::rig`]); weights are non-negative and sum to 1 per vertex. The kernel is parallel over
//! vertices (rayon) and has a plain serial twin that tests compare it to.

use glam::{Affine3A, Vec3, Vec3A};
use rayon::prelude::*;

use crate::error::{HandError, Result};

/// Influences per vertex.
pub const MAX_INFLUENCES: usize = 4;

/// Skin weights: up to four (joint, weight) pairs per vertex; unused slots have weight 0.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct SkinWeights {
    pub joints: Vec<[u16; MAX_INFLUENCES]>,
    pub weights: Vec<[f32; MAX_INFLUENCES]>,
}

impl SkinWeights {
    pub fn len(&self) -> usize {
        self.joints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Builds per-vertex weights from dense rows (one weight per joint): keeps the four largest
    /// and renormalises. A row with no positive weight gets `fallback` with weight 1.
    pub fn from_dense(rows: &[Vec<f32>], fallback: u16) -> SkinWeights {
        let mut out = SkinWeights::default();
        for row in rows {
            let mut idx: Vec<usize> = (0..row.len()).filter(|&j| row[j] > 0.0).collect();
            idx.sort_by(|&a, &b| row[b].total_cmp(&row[a]).then(a.cmp(&b)));
            idx.truncate(MAX_INFLUENCES);
            out.push_normalized(idx.iter().map(|&j| (j as u16, row[j])), fallback);
        }
        out
    }

    /// Appends one vertex; weights are renormalised to sum to 1.
    pub fn push_normalized(&mut self, pairs: impl IntoIterator<Item = (u16, f32)>, fallback: u16) {
        let mut j = [0u16; MAX_INFLUENCES];
        let mut w = [0f32; MAX_INFLUENCES];
        let mut n = 0;
        for (jj, ww) in pairs {
            if n < MAX_INFLUENCES && ww > 0.0 && ww.is_finite() {
                j[n] = jj;
                w[n] = ww;
                n += 1;
            }
        }
        let sum: f32 = w.iter().sum();
        if sum > 0.0 {
            w.iter_mut().for_each(|v| *v /= sum);
        } else {
            j = [fallback, 0, 0, 0];
            w = [1.0, 0.0, 0.0, 0.0];
        }
        self.joints.push(j);
        self.weights.push(w);
    }

    /// Checks lengths, joint ranges and that every vertex's weights sum to 1 (to 1e-4).
    pub fn validate(&self, vertices: usize, joints: usize) -> Result<()> {
        if self.joints.len() != vertices || self.weights.len() != vertices {
            return Err(HandError::invalid("skin weights", format!("{} rows for {vertices} vertices", self.len())));
        }
        for (v, (j, w)) in self.joints.iter().zip(&self.weights).enumerate() {
            let sum: f32 = w.iter().sum();
            if (sum - 1.0).abs() > 1e-4 || w.iter().any(|x| *x < 0.0 || !x.is_finite()) {
                return Err(HandError::invalid(format!("skin weights[{v}]"), format!("{w:?} do not sum to 1")));
            }
            if j.iter().zip(w).any(|(jj, ww)| *ww > 0.0 && *jj as usize >= joints) {
                return Err(HandError::invalid(format!("skin weights[{v}]"), format!("joint past {joints}")));
            }
        }
        Ok(())
    }

    /// Weight of joint `joint` at vertex `v`.
    pub fn weight_of(&self, v: usize, joint: usize) -> f32 {
        self.joints[v].iter().zip(&self.weights[v]).filter(|(j, _)| **j as usize == joint).map(|(_, w)| *w).sum()
    }

    /// The joint with the largest weight at vertex `v`.
    pub fn dominant(&self, v: usize) -> usize {
        let w = &self.weights[v];
        let k = (0..MAX_INFLUENCES).max_by(|&a, &b| w[a].total_cmp(&w[b])).unwrap_or(0);
        self.joints[v][k] as usize
    }
}

fn blend(matrices: &[Affine3A], j: &[u16; MAX_INFLUENCES], w: &[f32; MAX_INFLUENCES], p: Vec3A) -> Vec3A {
    let mut acc = Vec3A::ZERO;
    for k in 0..MAX_INFLUENCES {
        if w[k] != 0.0 {
            acc += matrices[j[k] as usize].transform_point3a(p) * w[k];
        }
    }
    acc
}

/// Skins `positions` with `matrices` (parallel over vertices). Joint indices must be in range
/// (guaranteed by [`SkinWeights::validate`], which every model runs when it is built).
pub fn skin_positions(positions: &[Vec3], weights: &SkinWeights, matrices: &[Affine3A]) -> Vec<Vec3> {
    const CHUNK: usize = 1024;
    let mut out = vec![Vec3::ZERO; positions.len()];
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, chunk)| {
        let base = c * CHUNK;
        for (k, o) in chunk.iter_mut().enumerate() {
            let v = base + k;
            *o = blend(matrices, &weights.joints[v], &weights.weights[v], Vec3A::from(positions[v])).into();
        }
    });
    out
}

/// Serial reference of [`skin_positions`] written as the plain sum over all joints.
pub fn skin_positions_reference(positions: &[Vec3], weights: &SkinWeights, matrices: &[Affine3A]) -> Vec<Vec3> {
    positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let mut acc = Vec3::ZERO;
            for (j, m) in matrices.iter().enumerate() {
                let w = weights.weight_of(v, j);
                acc += m.transform_point3(*p) * w;
            }
            acc
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Quat;

    #[test]
    fn from_dense_keeps_four_and_normalises() {
        let rows = vec![vec![0.1, 0.2, 0.3, 0.4, 0.05], vec![0.0; 5]];
        let w = SkinWeights::from_dense(&rows, 2);
        w.validate(2, 5).unwrap();
        assert_eq!(w.weight_of(0, 4), 0.0);
        assert!((w.weight_of(0, 3) - 0.4).abs() < 1e-6);
        assert_eq!(w.dominant(1), 2);
    }

    #[test]
    fn parallel_kernel_matches_reference() {
        let n = 3000;
        let positions: Vec<Vec3> = (0..n).map(|i| Vec3::new(i as f32 * 0.001, (i % 7) as f32, 0.5)).collect();
        let rows: Vec<Vec<f32>> = (0..n).map(|i| vec![(i % 3) as f32, 1.0, (i % 5) as f32 * 0.3]).collect();
        let w = SkinWeights::from_dense(&rows, 0);
        let m = vec![
            Affine3A::IDENTITY,
            Affine3A::from_rotation_translation(Quat::from_rotation_x(0.7), Vec3::X),
            Affine3A::from_rotation_translation(Quat::from_rotation_z(-0.2), Vec3::Y * 0.3),
        ];
        let a = skin_positions(&positions, &w, &m);
        let b = skin_positions_reference(&positions, &w, &m);
        let err = a.iter().zip(&b).map(|(x, y)| (*x - *y).length()).fold(0.0, f32::max);
        assert!(err < 1e-5, "{err}");
    }

    #[test]
    fn validate_catches_bad_sums() {
        let w = SkinWeights { joints: vec![[0, 1, 0, 0]], weights: vec![[0.5, 0.4, 0.0, 0.0]] };
        assert!(w.validate(1, 2).is_err());
        assert!(w.validate(2, 2).is_err());
    }
}
