//! The joint hierarchy: rest frames, degrees of freedom and forward kinematics.
//!
//! A rig is always stored as a **right hand** in the canonical frame (metres; wrist at the
//! origin, middle finger along +y, palm facing +z, thumb towards +x); a left hand is the same rig
//! conjugated by the mirror `x ↦ −x` (see [`mirror_affine`]). Each joint has a rest frame
//! (`rest`: joint-local → canonical, rotation columns = the local axes) and a list of degrees of
//! freedom, each a θ index and a local rotation axis. The local rotation of a joint is the product
//! of its DOF rotations in list order; the posed global frame is
//! `G_j = G_parent · (B_parent⁻¹ · B_j) · R_j`, and the skinning matrix is `G_j · B_j⁻¹`, so the
//! zero pose gives identities.

use glam::{Affine3A, Mat3, Quat, Vec3, Vec3A};

use crate::error::{HandError, Result};
use crate::pose::{POSE_DIM, Pose};

/// One rotational degree of freedom: `θ[theta]` radians about `axis` (unit, joint-local).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dof {
    pub theta: usize,
    pub axis: Vec3,
}

/// What a joint is anatomically (used for skin regions and fingertip queries).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum JointRole {
    /// Forearm or wrist.
    Root,
    /// A joint inside the palm (metacarpals).
    Palm,
    /// A finger joint: digit 0 thumb … 4 pinky; segment 0 the base joint (MCP, thumb CMC),
    /// 1 the middle joint (PIP, thumb MCP), 2 the distal joint (DIP, thumb IP).
    Digit { digit: u8, segment: u8 },
    /// The fingertip marker of a digit (no skin weight).
    Tip { digit: u8 },
}

/// A joint of the rig.
#[derive(Clone, Debug, PartialEq)]
pub struct Joint {
    pub name: String,
    pub role: JointRole,
    /// Parent joint index (always smaller than this joint's index), `None` for the root.
    pub parent: Option<usize>,
    /// Rest (bind) frame: joint-local → canonical right-hand frame; rigid.
    pub rest: Affine3A,
    /// Degrees of freedom applied in this order.
    pub dofs: Vec<Dof>,
}

impl Joint {
    /// Rest position of the joint in the canonical frame.
    pub fn position(&self) -> Vec3 {
        self.rest.translation.into()
    }
}

/// A joint hierarchy in the canonical right-hand frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Rig {
    joints: Vec<Joint>,
    rest_inverse: Vec<Affine3A>,
}

/// The mirror `x ↦ −x` as an affine map.
pub fn mirror_affine() -> Affine3A {
    Affine3A::from_mat3(Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0)))
}

/// `M · a · M` with `M` the mirror `x ↦ −x`: the same motion seen in a mirror.
pub fn mirror_conjugate(a: &Affine3A) -> Affine3A {
    let m = mirror_affine();
    m * *a * m
}

/// A rigid frame from an origin, a bone direction (local +y) and an approximate volar direction
/// (local +z); local x = y × z. Fails when the directions are degenerate or parallel.
pub fn frame_from(origin: Vec3, bone: Vec3, volar: Vec3) -> Option<Affine3A> {
    let y = bone.try_normalize()?;
    let z = (volar - y * volar.dot(y)).try_normalize()?;
    let x = y.cross(z);
    Some(Affine3A::from_mat3_translation(Mat3::from_cols(x, y, z), origin))
}

/// Degrees of freedom of a thumb CMC joint with rest frame `rest` (anatomical axes, independent
/// of the pad direction): abduction about `bone × palm normal` (lifts the thumb out of the palm
/// plane, towards +z), flexion about the palm normal +z (sweeps it across the palm towards the
/// pinky), twist about the bone. Applied as `R_abduction · R_flexion · R_twist`.
pub fn thumb_cmc_dofs(rest: &Affine3A, flexion: usize, abduction: usize, twist: usize) -> Vec<Dof> {
    let to_local = rest.matrix3.transpose();
    let bone = Vec3::from(rest.matrix3.y_axis);
    let abd = bone.cross(Vec3::Z).try_normalize().unwrap_or(Vec3::X);
    vec![
        Dof { theta: abduction, axis: Vec3::from(to_local * Vec3A::from(abd)).normalize() },
        Dof { theta: flexion, axis: Vec3::from(to_local * Vec3A::Z).normalize() },
        Dof { theta: twist, axis: Vec3::Y },
    ]
}

impl Rig {
    /// Builds a rig; parents must precede children, DOF indices must be < 25, rest frames finite.
    pub fn new(joints: Vec<Joint>) -> Result<Rig> {
        for (i, j) in joints.iter().enumerate() {
            if let Some(p) = j.parent
                && p >= i
            {
                return Err(HandError::invalid(format!("rig.joints[{i}] ({})", j.name), "parent must precede child"));
            }
            if j.dofs.iter().any(|d| d.theta >= POSE_DIM || !d.axis.is_finite() || d.axis.length() < 0.5) {
                return Err(HandError::invalid(format!("rig.joints[{i}] ({})", j.name), "bad degree of freedom"));
            }
            if !j.rest.is_finite() || (j.rest.matrix3.determinant() - 1.0).abs() > 1e-3 {
                return Err(HandError::invalid(format!("rig.joints[{i}] ({})", j.name), "rest frame is not rigid"));
            }
        }
        let rest_inverse = joints.iter().map(|j| j.rest.inverse()).collect();
        Ok(Rig { joints, rest_inverse })
    }

    pub fn joints(&self) -> &[Joint] {
        &self.joints
    }

    pub fn len(&self) -> usize {
        self.joints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.joints.is_empty()
    }

    /// Inverse rest frame of joint `j` (canonical → joint-local).
    pub fn rest_inverse(&self, j: usize) -> &Affine3A {
        &self.rest_inverse[j]
    }

    /// Index of the joint called `name`.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// The tip joints of the five digits (thumb, index, middle, ring, pinky), if all present.
    pub fn tips(&self) -> Option<[usize; 5]> {
        let mut out = [usize::MAX; 5];
        for (i, j) in self.joints.iter().enumerate() {
            if let JointRole::Tip { digit } = j.role
                && (digit as usize) < 5
            {
                out[digit as usize] = i;
            }
        }
        out.iter().all(|&i| i != usize::MAX).then_some(out)
    }

    /// Children of joint `j`.
    pub fn children(&self, j: usize) -> impl Iterator<Item = usize> + '_ {
        self.joints.iter().enumerate().filter(move |(_, c)| c.parent == Some(j)).map(|(i, _)| i)
    }

    /// Local rotation of joint `j` at pose θ.
    pub fn local_rotation(&self, j: usize, pose: &Pose) -> Quat {
        self.joints[j]
            .dofs
            .iter()
            .fold(Quat::IDENTITY, |q, d| q * Quat::from_axis_angle(d.axis.normalize(), pose.theta[d.theta]))
    }

    /// Posed global joint frames (joint-local → canonical right-hand frame), before any root.
    pub fn global_frames(&self, pose: &Pose) -> Vec<Affine3A> {
        let mut g: Vec<Affine3A> = Vec::with_capacity(self.joints.len());
        for (i, j) in self.joints.iter().enumerate() {
            let local = Affine3A::from_quat(self.local_rotation(i, pose));
            let frame = match j.parent {
                // Parent index < i (checked in `new`), so g[p] exists.
                Some(p) => g[p] * (self.rest_inverse[p] * j.rest) * local,
                None => j.rest * local,
            };
            g.push(frame);
        }
        g
    }

    /// Skinning matrices `G_j · B_j⁻¹` (canonical right-hand frame), before any root.
    pub fn skinning_matrices(&self, pose: &Pose) -> Vec<Affine3A> {
        self.global_frames(pose).iter().zip(&self.rest_inverse).map(|(g, bi)| *g * *bi).collect()
    }

    /// Posed joint positions in the canonical right-hand frame.
    pub fn joint_positions(&self, pose: &Pose) -> Vec<Vec3> {
        self.global_frames(pose).iter().map(|g| Vec3::from(g.transform_point3a(Vec3A::ZERO))).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain() -> Rig {
        let a = frame_from(Vec3::ZERO, Vec3::Y, Vec3::Z).unwrap();
        let b = frame_from(Vec3::new(0.0, 1.0, 0.0), Vec3::Y, Vec3::Z).unwrap();
        Rig::new(vec![
            Joint {
                name: "a".into(),
                role: JointRole::Root,
                parent: None,
                rest: a,
                dofs: vec![Dof { theta: 0, axis: Vec3::X }],
            },
            Joint {
                name: "b".into(),
                role: JointRole::Root,
                parent: Some(0),
                rest: b,
                dofs: vec![Dof { theta: 1, axis: Vec3::X }],
            },
        ])
        .unwrap()
    }

    #[test]
    fn zero_pose_gives_identity_skinning() {
        let rig = chain();
        for m in rig.skinning_matrices(&Pose::rest()) {
            assert!(m.abs_diff_eq(Affine3A::IDENTITY, 1e-6));
        }
    }

    #[test]
    fn flexion_about_x_curls_towards_z() {
        let rig = chain();
        let mut p = Pose::rest();
        p.theta[0] = std::f32::consts::FRAC_PI_2;
        let pos = rig.joint_positions(&p);
        assert!((pos[1] - Vec3::new(0.0, 0.0, 1.0)).length() < 1e-5, "{}", pos[1]);
        p.theta[1] = std::f32::consts::FRAC_PI_2;
        let m = rig.skinning_matrices(&p);
        // A point one unit beyond b along its bone ends up at z = 1, y = -1.
        let q = m[1].transform_point3(Vec3::new(0.0, 2.0, 0.0));
        assert!((q - Vec3::new(0.0, -1.0, 1.0)).length() < 1e-5, "{q}");
    }

    #[test]
    fn bad_rigs_are_rejected() {
        let a = Affine3A::IDENTITY;
        let j = |parent| Joint { name: "x".into(), role: JointRole::Root, parent, rest: a, dofs: vec![] };
        assert!(Rig::new(vec![j(Some(0))]).is_err());
        let mut k = j(None);
        k.dofs.push(Dof { theta: 25, axis: Vec3::X });
        assert!(Rig::new(vec![k]).is_err());
    }

    #[test]
    fn mirror_conjugate_mirrors_motion() {
        let r = Affine3A::from_rotation_translation(Quat::from_rotation_z(0.3), Vec3::new(0.1, 0.2, 0.3));
        let p = Vec3::new(0.3, -0.2, 0.5);
        let m = Vec3::new(-1.0, 1.0, 1.0);
        let a = mirror_conjugate(&r).transform_point3(p * m);
        let b = r.transform_point3(p) * m;
        assert!((a - b).length() < 1e-6);
    }
}
