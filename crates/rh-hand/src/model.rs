//! `HandModel`: a skinned, articulated hand (rig + bind mesh + skin weights + skin maps) and
//! its posing: LBS in the canonical frame, then the root transform.
//!
//! Internally every model is a right hand (rig, weights, bind positions in the canonical
//! right-hand frame). A left model stores the mirrored bind mesh (x negated, winding flipped,
//! identical UVs) and conjugates each skinning matrix by the mirror, so the left hand at θ is
//! exactly the mirror image of the right hand at θ.

use std::path::Path;

use glam::{Affine3A, Vec3};
use rh_core::TriMesh;

use crate::atlas::{AtlasKind, AtlasLayout};
use crate::error::{HandError, Result};
use crate::gltf_import::load_gltf;
use crate::pose::{Pose, RootTransform, Side};
use crate::procedural::build_procedural;
use crate::rig::{Rig, mirror_conjugate};
use crate::skin_maps::{SKIN_MAP_SIZE, SkinMaps, generate};
use crate::skinning::{SkinWeights, skin_positions};
use crate::subject::SubjectParams;

/// A skinned, articulated hand: rig + bind mesh + skin weights + skin maps.
#[derive(Clone, Debug)]
pub struct HandModel {
    name: String,
    side: Side,
    rig: Rig,
    /// Bind mesh of this side, canonical frame.
    bind: TriMesh,
    weights: SkinWeights,
    skin: SkinMaps,
    tips: [usize; 5],
    atlas: Option<AtlasLayout>,
}

/// Mirrors a mesh in x: positions and normals negated in x, winding flipped, UVs kept.
pub fn mirror_mesh(m: &TriMesh) -> TriMesh {
    let flip = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
    TriMesh {
        positions: m.positions.iter().map(|&p| flip(p)).collect(),
        normals: m.normals.iter().map(|&n| flip(n)).collect(),
        triangles: m.triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
        uvs: m.uvs.clone(),
        uv_triangles: m.uv_triangles.iter().map(|t| [t[0], t[2], t[1]]).collect(),
    }
}

impl HandModel {
    /// Assembles a model from right-handed parts (rig, bind mesh and weights in the canonical
    /// right-hand frame). Checks the mesh, the weights and the tip joints.
    pub fn from_parts(
        name: impl Into<String>,
        side: Side,
        rig: Rig,
        bind_right: TriMesh,
        weights: SkinWeights,
        skin: SkinMaps,
    ) -> Result<HandModel> {
        bind_right.validate()?;
        weights.validate(bind_right.positions.len(), rig.len())?;
        let tips = rig.tips().ok_or_else(|| HandError::invalid("rig", "needs a tip joint for each of five digits"))?;
        let bind = match side {
            Side::Right => bind_right,
            Side::Left => mirror_mesh(&bind_right),
        };
        Ok(HandModel { name: name.into(), side, rig, bind, weights, skin, tips, atlas: None })
    }

    /// The built-in procedural hand of a subject, with the default (cell-aligned) atlas.
    pub fn procedural(params: &SubjectParams, side: Side) -> HandModel {
        Self::procedural_with(params, side, AtlasKind::default())
    }

    /// The built-in procedural hand of a subject with the given atlas layout.
    pub fn procedural_with(params: &SubjectParams, side: Side, atlas: AtlasKind) -> HandModel {
        match Self::try_procedural(params, side, atlas) {
            Ok(m) => m,
            // The builder's cage is closed and its rig valid for every clamped parameter set;
            // an error here is a bug in this crate, not bad input.
            Err(e) => panic!("procedural hand for {:?} failed: {e}", params.name),
        }
    }

    /// [`HandModel::procedural`] returning the (never expected) construction error.
    pub fn try_procedural(params: &SubjectParams, side: Side, atlas: AtlasKind) -> Result<HandModel> {
        let p = build_procedural(params, atlas)?;
        let skin = generate(&p.mesh, &p.weights, &p.rig, params.skin_tone, params.seed, SKIN_MAP_SIZE);
        let mut m = Self::from_parts(params.name.clone(), side, p.rig, p.mesh, p.weights, skin)?;
        m.atlas = Some(p.layout);
        Ok(m)
    }

    /// Loads a skinned glTF 2.0 hand (.glb or .gltf) of the given side (see
    /// [`crate::gltf_import`]).
    pub fn from_gltf(path: &Path, side: Side) -> Result<HandModel> {
        let g = load_gltf(path)?;
        // The parts' own checks (mesh, weights, rig) name a field; say which file it is in.
        Self::from_parts(g.name, side, g.rig, g.mesh, g.weights, g.skin).map_err(|e| match e {
            HandError::Invalid { field, what } => HandError::Format { path: path.to_path_buf(), field, what },
            HandError::Core(e) => {
                HandError::Format { path: path.to_path_buf(), field: "mesh".into(), what: e.to_string() }
            }
            other => other,
        })
    }

    /// "procedural" (subject 0), "procedural:N" (preset N) or a path to a .glb/.gltf file; a
    /// procedural hand gets the default atlas.
    pub fn load(subject: &str, side: Side) -> Result<HandModel> {
        Self::load_with(subject, side, AtlasKind::default())
    }

    /// [`HandModel::load`] with the atlas layout of a procedural hand (a glTF hand keeps its own
    /// UVs).
    pub fn load_with(subject: &str, side: Side, atlas: AtlasKind) -> Result<HandModel> {
        if subject == "procedural" {
            return Ok(Self::procedural_with(&SubjectParams::default_subject(), side, atlas));
        }
        if let Some(n) = subject.strip_prefix("procedural:") {
            let i: usize = n.parse().map_err(|_| {
                HandError::invalid("subject", format!("{subject:?}: expected procedural:N with N a preset number"))
            })?;
            return Ok(Self::procedural_with(&SubjectParams::preset(i), side, atlas));
        }
        let path = Path::new(subject);
        match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
            Some("glb") | Some("gltf") => Self::from_gltf(path, side),
            _ => Err(HandError::Unknown {
                kind: "subject".into(),
                name: subject.into(),
                expected: "procedural, procedural:N, FILE.glb, FILE.gltf".into(),
            }),
        }
    }

    /// Subject name.
    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn side(&self) -> Side {
        self.side
    }

    /// Bind mesh of this side in the canonical frame: closed manifold, face-varying UV atlas.
    pub fn bind_mesh(&self) -> &TriMesh {
        &self.bind
    }

    pub fn skin(&self) -> &SkinMaps {
        &self.skin
    }

    /// The rig (always stored as a right hand; see the module doc).
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    pub fn skin_weights(&self) -> &SkinWeights {
        &self.weights
    }

    /// Skinning matrices of this side with the root applied (bind canonical → world).
    pub fn skinning_matrices(&self, pose: &Pose, root: &RootTransform) -> Vec<Affine3A> {
        let r = root.to_affine();
        self.rig
            .skinning_matrices(pose)
            .into_iter()
            .map(|m| match self.side {
                Side::Right => r * m,
                Side::Left => r * mirror_conjugate(&m),
            })
            .collect()
    }

    /// Posed mesh in world space: LBS of the bind mesh, then the root transform. Same topology
    /// for every pose; normals recomputed. `Pose::rest()` + identity reproduces the bind mesh.
    pub fn pose(&self, pose: &Pose, root: &RootTransform) -> TriMesh {
        let mats = self.skinning_matrices(pose, root);
        let positions = skin_positions(&self.bind.positions, &self.weights, &mats);
        let mut m = TriMesh {
            positions,
            normals: Vec::new(),
            triangles: self.bind.triangles.clone(),
            uvs: self.bind.uvs.clone(),
            uv_triangles: self.bind.uv_triangles.clone(),
        };
        m.recompute_normals();
        m
    }

    /// Posed joint positions in world space (this side).
    pub fn joint_positions(&self, pose: &Pose, root: &RootTransform) -> Vec<Vec3> {
        let flip = |v: Vec3| match self.side {
            Side::Right => v,
            Side::Left => Vec3::new(-v.x, v.y, v.z),
        };
        self.rig.joint_positions(pose).into_iter().map(|p| root.apply(flip(p))).collect()
    }

    /// Posed fingertip positions in world space: thumb, index, middle, ring, pinky.
    pub fn fingertips(&self, pose: &Pose, root: &RootTransform) -> [Vec3; 5] {
        let j = self.joint_positions(pose, root);
        self.tips.map(|t| j[t])
    }

    /// The tile layout of the UV atlas (procedural hands; `None` for imported meshes).
    pub fn atlas(&self) -> Option<&AtlasLayout> {
        self.atlas.as_ref()
    }

    /// Tip joint indices (thumb … pinky).
    pub fn tip_joints(&self) -> [usize; 5] {
        self.tips
    }
}
