//! The posed hands of one frame as the networks see them: posed meshes, θ, the primitives placed
//! from each hand model's template (built once per model at its bind pose, `docs/ARCHITECTURE.md`,
//! "Placed primitives"), and the meshes' triangle BVH.

use glam::Quat;
use rh_core::{TriMesh, TriangleBvh};
use rh_hand::{HandModel, Pose, RootTransform, Side};
use rh_volume::pixel_shadow::{DEFAULT_SUBSAMPLES, PixelHits};
use rh_volume::uvfeatures::TexelAnchors;
use rh_volume::{GridConfig, HandTemplate, PrimitiveGrid, SurfaceParts};
use std::sync::Arc;
use tch::{Device, Tensor};

use crate::config::{Method, TrainConfig};
use crate::error::{InferError, Result};

/// The posed hands of one frame, as the networks see them.
pub struct HandsFrame {
    pub meshes: Vec<TriMesh>,
    /// Side and root rotation per hand (DRAM's hand-local map).
    pub roots: Vec<(Side, Quat)>,
    /// θ `[hands, 25]`.
    pub theta: Tensor,
    pub grid: PrimitiveGrid,
    /// Triangle BVH over the meshes in order (the templates' bind-pose trees refitted).
    pub mesh_bvh: TriangleBvh,
    /// Per hand: its atlas's texel map at the config's student UV resolution (student runs; empty
    /// otherwise), kept by the hand's template.
    pub texels: Vec<Arc<TexelAnchors>>,
}

/// A hand model's primitives at its bind pose (`w × w` of `s³` voxels), to be placed on each
/// posed mesh of that model ([`HandTemplate::place`]): built once per model, as MVP's primitives
/// carry their opacity with them. Every frame the networks see (training samples, distillation,
/// evaluation, relighting, the benchmark) is placed from these.
pub fn hand_template(model: &HandModel, w: usize, s: usize) -> Result<HandTemplate> {
    let bind = model.pose(&Pose::rest(), &RootTransform::default());
    HandTemplate::new(&bind, &surface_parts(model), w, s, &GridConfig::default())
        .map_err(|e| InferError::invalid(format!("hand model {} ({:?})", model.name(), model.side()), e.to_string()))
}

/// Each triangle's part: the joint with the largest skinning weight summed over its corners; parts
/// are related along the rig's parent links.
pub fn surface_parts(model: &HandModel) -> SurfaceParts {
    let (mesh, weights) = (model.bind_mesh(), model.skin_weights());
    let joints = model.rig().joints();
    let label = mesh
        .triangles
        .iter()
        .map(|tri| {
            let mut sum = vec![0.0f32; joints.len()];
            for &v in tri {
                for (&j, &wt) in weights.joints[v as usize].iter().zip(&weights.weights[v as usize]) {
                    if let Some(s) = sum.get_mut(j as usize) {
                        *s += wt;
                    }
                }
            }
            (0..sum.len()).max_by(|&a, &b| sum[a].total_cmp(&sum[b])).unwrap_or(0) as u16
        })
        .collect();
    SurfaceParts { label, parent: joints.iter().map(|j| j.parent.map(|p| p as u16)).collect() }
}

impl HandsFrame {
    /// The first hits of `camera`'s stratified pixel rays on the posed meshes, for a traced
    /// teacher's pixel visibility (`rh_volume::pixel_shadow`).
    pub fn pixel_hits(&self, camera: &rh_core::Camera) -> Result<PixelHits> {
        PixelHits::trace(&self.mesh_bvh, camera, DEFAULT_SUBSAMPLES)
            .map_err(|e| InferError::invalid("pixel visibility", e.to_string()))
    }

    /// From posed meshes, each hand's θ (25 values), root and primitive template (built by
    /// [`hand_template`] at the sizes of `cfg`).
    pub fn new(
        meshes: Vec<TriMesh>,
        thetas: &[Vec<f32>],
        roots: Vec<(Side, Quat)>,
        templates: &[&HandTemplate],
        cfg: &TrainConfig,
        device: Device,
    ) -> Result<HandsFrame> {
        if meshes.is_empty() || meshes.len() != thetas.len() || meshes.len() != roots.len() {
            return Err(InferError::invalid("hands", "need one θ and one root per posed hand mesh"));
        }
        let mut flat = Vec::new();
        for (h, t) in thetas.iter().enumerate() {
            if t.len() != rh_volume::features::POSE_DIM || t.iter().any(|v| !v.is_finite()) {
                return Err(InferError::invalid(format!("hands[{h}].theta"), "need 25 finite joint angles"));
            }
            flat.extend_from_slice(t);
        }
        if let Some(t) = templates.iter().find(|t| t.size() != (cfg.w, cfg.s)) {
            return Err(InferError::invalid(
                "hands",
                format!("a primitive template of {:?} (w, s), the config asks for ({}, {})", t.size(), cfg.w, cfg.s),
            ));
        }
        let refs: Vec<&TriMesh> = meshes.iter().collect();
        // The placement (parallel over boxes) and the mesh BVH's refit (one thread) are
        // independent: the refit runs beside the placement's jobs instead of after them.
        let (grid, mesh_bvh) =
            rayon::join(|| HandTemplate::place(templates, &refs), || HandTemplate::mesh_bvh(templates, &refs));
        let (grid, mesh_bvh) = (grid?, mesh_bvh?);
        let texels = match &cfg.env {
            Some(e) if cfg.method == Method::Student => templates
                .iter()
                .zip(&meshes)
                .enumerate()
                .map(|(h, (t, m))| {
                    t.texel_anchors(m, e.uv).map_err(|e| InferError::invalid(format!("hands[{h}]"), e.to_string()))
                })
                .collect::<Result<_>>()?,
            _ => Vec::new(),
        };
        let theta = Tensor::from_slice(&flat).view([meshes.len() as i64, 25]).to_device(device);
        Ok(HandsFrame { meshes, roots, theta, grid, mesh_bvh, texels })
    }
}
