//! The built-in procedural hand: its rig (24 joints, in the order of `procedural_joints`) and the
//! assembly of cage → Catmull–Clark bind mesh → ptex-like atlas → skin weights.

use glam::Vec3;
use rh_core::TriMesh;

use crate::atlas::{AtlasKind, AtlasLayout, to_trimesh};
use crate::cage::build_cage;
use crate::error::{HandError, Result};
use crate::pose::{PINKY_ARCH, RING_ARCH, THUMB_BASE, WRIST_DEVIATION, WRIST_FLEXION, finger_base};
use crate::procedural_joints::{J_FOREARM, J_WRIST, NAMES, NUM_PROCEDURAL_JOINTS, role_of};
use crate::rig::{Dof, Joint, Rig, frame_from, thumb_cmc_dofs};
use crate::skinning::SkinWeights;
use crate::subject::{Anatomy, SubjectParams};

/// Catmull–Clark levels applied to the cage.
pub const SUBDIVISION_LEVELS: u32 = 2;

fn frame(origin: Vec3, bone: Vec3, volar: Vec3, name: &str) -> Result<glam::Affine3A> {
    frame_from(origin, bone, volar).ok_or_else(|| HandError::invalid(format!("rig joint {name}"), "degenerate frame"))
}

/// The procedural rig of a subject (right hand, canonical frame).
pub(crate) fn procedural_rig(a: &Anatomy) -> Result<Rig> {
    let mut joints: Vec<Joint> = Vec::with_capacity(NUM_PROCEDURAL_JOINTS);
    fn push(joints: &mut Vec<Joint>, parent: Option<usize>, rest: glam::Affine3A, dofs: Vec<Dof>) -> usize {
        let i = joints.len();
        let name = NAMES[i].to_string();
        let role = role_of(i);
        joints.push(Joint { name, role, parent, rest, dofs });
        joints.len() - 1
    }
    let dof = |theta, axis| Dof { theta, axis };
    push(&mut joints, None, glam::Affine3A::IDENTITY, vec![]);
    push(
        &mut joints,
        Some(J_FOREARM),
        glam::Affine3A::IDENTITY,
        vec![dof(WRIST_DEVIATION, Vec3::NEG_Z), dof(WRIST_FLEXION, Vec3::X)],
    );
    // Thumb: CMC (abduction · flexion · twist), MCP, IP, tip.
    let t = &a.digits[0];
    let tj = t.joints();
    let cmc = frame(tj[0], t.dirs[0], t.volar, "thumb_cmc")?;
    push(&mut joints, Some(J_WRIST), cmc, thumb_cmc_dofs(&cmc, THUMB_BASE, THUMB_BASE + 1, THUMB_BASE + 2));
    push(&mut joints, Some(2), frame(tj[1], t.dirs[1], t.volar, "thumb_mcp")?, vec![dof(THUMB_BASE + 3, Vec3::X)]);
    push(&mut joints, Some(3), frame(tj[2], t.dirs[2], t.volar, "thumb_ip")?, vec![dof(THUMB_BASE + 4, Vec3::X)]);
    push(&mut joints, Some(4), frame(tj[3], t.dirs[2], t.volar, "thumb_tip")?, vec![]);
    for f in 0..4 {
        let d = &a.digits[f + 1];
        let j = d.joints();
        let parent = match f {
            0 | 1 => J_WRIST,
            2 => {
                let bone = j[0] - a.ring_cmc;
                push(
                    &mut joints,
                    Some(J_WRIST),
                    frame(a.ring_cmc, bone, Vec3::Z, "ring_cmc")?,
                    vec![dof(RING_ARCH, arch_axis())],
                )
            }
            _ => {
                let bone = j[0] - a.pinky_cmc;
                push(
                    &mut joints,
                    Some(J_WRIST),
                    frame(a.pinky_cmc, bone, Vec3::Z, "pinky_cmc")?,
                    vec![dof(PINKY_ARCH, arch_axis())],
                )
            }
        };
        let b = finger_base(f);
        let abd_axis = if f < 2 { Vec3::NEG_Z } else { Vec3::Z };
        let mcp = push(
            &mut joints,
            Some(parent),
            frame(j[0], d.dirs[0], d.volar, "mcp")?,
            vec![dof(b, abd_axis), dof(b + 1, Vec3::X)],
        );
        push(&mut joints, Some(mcp), frame(j[1], d.dirs[1], d.volar, "pip")?, vec![dof(b + 2, Vec3::X)]);
        push(&mut joints, Some(mcp + 1), frame(j[2], d.dirs[2], d.volar, "dip")?, vec![dof(b + 3, Vec3::X)]);
        push(&mut joints, Some(mcp + 2), frame(j[3], d.dirs[2], d.volar, "tip")?, vec![]);
    }
    Rig::new(joints)
}

/// Palm-arch axis in the metacarpal's frame: flexion plus a roll of the ulnar side towards the
/// palm.
pub(crate) fn arch_axis() -> Vec3 {
    Vec3::new(1.0, 1.0, 0.0).normalize()
}

/// Everything the procedural builder produces.
pub(crate) struct Procedural {
    pub rig: Rig,
    pub mesh: TriMesh,
    pub weights: SkinWeights,
    pub layout: AtlasLayout,
}

/// Builds the procedural hand of a subject (right hand, canonical frame).
pub(crate) fn build_procedural(params: &SubjectParams, atlas: AtlasKind) -> Result<Procedural> {
    let anatomy = Anatomy::new(params);
    let rig = procedural_rig(&anatomy)?;
    let cage = build_cage(&anatomy)?;
    let tiles = cage.quads.len();
    let mut m = cage;
    for _ in 0..SUBDIVISION_LEVELS {
        m = m.subdivide()?;
    }
    let layout = match atlas {
        AtlasKind::Uniform => AtlasLayout::for_tiles(tiles),
        AtlasKind::Aligned => {
            // Each cage face's area on the refined surface.
            let mut areas = vec![0f32; tiles];
            for (q, &patch) in m.quads.iter().zip(&m.patch) {
                let [a, b, c, d] = q.map(|v| m.positions[v as usize]);
                areas[patch as usize] += 0.5 * ((b - a).cross(c - a).length() + (c - a).cross(d - a).length());
            }
            AtlasLayout::aligned(&areas)
        }
    };
    let mesh = to_trimesh(&m, &layout, SUBDIVISION_LEVELS);
    let rows: Vec<Vec<f32>> = (0..m.positions.len()).map(|v| m.attr(v).to_vec()).collect();
    let weights = SkinWeights::from_dense(&rows, J_WRIST as u16);
    weights.validate(mesh.positions.len(), rig.len())?;
    Ok(Procedural { rig, mesh, weights, layout })
}
