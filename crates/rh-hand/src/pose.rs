//! The pose space θ ∈ R²⁵ (joint angles in radians), the root transform and the hand side.
//!
//! Angles are relative to the bind pose (θ = 0: flat hand, fingers together, thumb relaxed at
//! the side of the palm). Every angle turns a joint about an axis of that joint's rest frame;
//! joint frames have local +y along the bone (towards the fingertip), local +z out of the palm
//! side (volar) and local +x = y × z (towards the thumb side for the four fingers of a right hand).
//! The left hand uses the same θ and moves as the exact mirror image of the right hand.
//!
//! | index | joint | meaning (positive direction) | min | max |
//! | ---: | --- | --- | ---: | ---: |
//! | 0 | index MCP | abduction (spread away from the middle finger) | −0.30 | 0.40 |
//! | 1 | index MCP | flexion (curl towards the palm) | −0.35 | 1.60 |
//! | 2 | index PIP | flexion | −0.05 | 1.90 |
//! | 3 | index DIP | flexion | −0.10 | 1.40 |
//! | 4 | middle MCP | abduction (towards the thumb side) | −0.30 | 0.30 |
//! | 5 | middle MCP | flexion | −0.35 | 1.60 |
//! | 6 | middle PIP | flexion | −0.05 | 1.90 |
//! | 7 | middle DIP | flexion | −0.10 | 1.40 |
//! | 8 | ring MCP | abduction (spread away from the middle finger) | −0.30 | 0.35 |
//! | 9 | ring MCP | flexion | −0.35 | 1.60 |
//! | 10 | ring PIP | flexion | −0.05 | 1.90 |
//! | 11 | ring DIP | flexion | −0.10 | 1.40 |
//! | 12 | pinky MCP | abduction (spread away from the middle finger) | −0.30 | 0.50 |
//! | 13 | pinky MCP | flexion | −0.35 | 1.60 |
//! | 14 | pinky PIP | flexion | −0.05 | 1.90 |
//! | 15 | pinky DIP | flexion | −0.10 | 1.40 |
//! | 16 | thumb CMC | flexion (across the palm, towards the pinky) | −0.40 | 1.20 |
//! | 17 | thumb CMC | abduction (out of the palm plane, towards +z) | −0.50 | 1.00 |
//! | 18 | thumb CMC | twist / opposition (pronation of the thumb about its metacarpal) | −0.50 | 0.90 |
//! | 19 | thumb MCP | flexion | −0.20 | 1.20 |
//! | 20 | thumb IP | flexion | −0.30 | 1.50 |
//! | 21 | wrist | flexion (palm towards the forearm's front, +z) | −1.00 | 1.20 |
//! | 22 | wrist | deviation (radial, towards the thumb side) | −0.50 | 0.35 |
//! | 23 | ring CMC | palm arch: ring metacarpal cups towards the palm | 0.00 | 0.25 |
//! | 24 | pinky CMC | palm arch: pinky metacarpal cups towards the palm | 0.00 | 0.45 |
//!
//! At the two-DOF finger MCPs the local rotation is `R = R_abduction · R_flexion` (flexion
//! about local x, then abduction about the rest-frame palm normal, local z). The thumb CMC uses
//! anatomical axes fixed in the canonical frame rather than the pad direction: flexion about the
//! palm normal +z (sweeps the thumb across the palm), abduction about `bone × z` (lifts it out
//! of the palm plane towards +z), twist about the metacarpal; `R = R_abd · R_flex · R_twist`.
//! Thumb MCP and IP flex about local x, curling towards the pad. Wrist: `R = R_dev · R_flex`
//! about the canonical z and x axes at the wrist joint (the forearm stump stays put).

use std::path::Path;

use glam::{Affine3A, Quat, Vec3};
use serde::{Deserialize, Serialize};

use crate::error::{HandError, Result};

/// Number of joint angles in θ.
pub const POSE_DIM: usize = 25;

/// Index of the first θ entry of finger `f` (0 index, 1 middle, 2 ring, 3 pinky); the entries are
/// abduction, MCP, PIP and DIP flexion.
pub const fn finger_base(f: usize) -> usize {
    4 * f
}
/// θ index of the thumb CMC flexion; CMC abduction, CMC twist, MCP and IP flexion follow.
pub const THUMB_BASE: usize = 16;
/// θ index of the wrist flexion.
pub const WRIST_FLEXION: usize = 21;
/// θ index of the wrist (radial) deviation.
pub const WRIST_DEVIATION: usize = 22;
/// θ index of the ring metacarpal arch.
pub const RING_ARCH: usize = 23;
/// θ index of the pinky metacarpal arch.
pub const PINKY_ARCH: usize = 24;

/// Lower limits of θ in radians (see the table in the module doc).
pub const POSE_MIN: [f32; POSE_DIM] = [
    -0.30, -0.35, -0.05, -0.10, //
    -0.30, -0.35, -0.05, -0.10, //
    -0.30, -0.35, -0.05, -0.10, //
    -0.30, -0.35, -0.05, -0.10, //
    -0.40, -0.50, -0.50, -0.20, -0.30, //
    -1.00, -0.50, 0.0, 0.0,
];
/// Upper limits of θ in radians (see the table in the module doc).
pub const POSE_MAX: [f32; POSE_DIM] = [
    0.40, 1.60, 1.90, 1.40, //
    0.30, 1.60, 1.90, 1.40, //
    0.35, 1.60, 1.90, 1.40, //
    0.50, 1.60, 1.90, 1.40, //
    1.20, 1.00, 0.90, 1.20, 1.50, //
    1.20, 0.35, 0.25, 0.45,
];

/// Short names of the θ entries (for logs, tables and error messages).
pub const POSE_NAMES: [&str; POSE_DIM] = [
    "index_mcp_abduction",
    "index_mcp_flexion",
    "index_pip_flexion",
    "index_dip_flexion",
    "middle_mcp_abduction",
    "middle_mcp_flexion",
    "middle_pip_flexion",
    "middle_dip_flexion",
    "ring_mcp_abduction",
    "ring_mcp_flexion",
    "ring_pip_flexion",
    "ring_dip_flexion",
    "pinky_mcp_abduction",
    "pinky_mcp_flexion",
    "pinky_pip_flexion",
    "pinky_dip_flexion",
    "thumb_cmc_flexion",
    "thumb_cmc_abduction",
    "thumb_cmc_twist",
    "thumb_mcp_flexion",
    "thumb_ip_flexion",
    "wrist_flexion",
    "wrist_deviation",
    "ring_cmc_arch",
    "pinky_cmc_arch",
];

/// θ ∈ R^25 joint angles in radians (meaning and limits in the module doc).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub theta: [f32; POSE_DIM],
}

impl Default for Pose {
    fn default() -> Self {
        Pose::rest()
    }
}

impl Pose {
    /// The bind pose: every angle zero.
    pub fn rest() -> Pose {
        Pose { theta: [0.0; POSE_DIM] }
    }

    /// θ from exactly 25 finite numbers (values outside the limits are kept; see [`Pose::clamped`]).
    pub fn from_slice(values: &[f64]) -> Result<Pose> {
        if values.len() != POSE_DIM {
            return Err(HandError::invalid("theta", format!("expected {POSE_DIM} numbers, got {}", values.len())));
        }
        let mut theta = [0.0f32; POSE_DIM];
        for (i, &v) in values.iter().enumerate() {
            if !v.is_finite() || !(v as f32).is_finite() {
                return Err(HandError::invalid(
                    format!("theta[{i}] ({})", POSE_NAMES[i]),
                    format!("{v} is not finite"),
                ));
            }
            theta[i] = v as f32;
        }
        Ok(Pose { theta })
    }

    /// θ from a JSON file holding an array of exactly 25 numbers.
    pub fn from_json_file(path: &Path) -> Result<Pose> {
        let text = std::fs::read_to_string(path).map_err(|e| HandError::io(path, e))?;
        Self::from_json_str(&text).map_err(|e| match e {
            HandError::Invalid { field, what } => HandError::format(path, field, what),
            other => other,
        })
    }

    /// θ from JSON text holding an array of exactly 25 numbers.
    pub fn from_json_str(text: &str) -> Result<Pose> {
        let value: serde_json::Value =
            serde_json::from_str(text).map_err(|e| HandError::invalid("theta", format!("not valid JSON: {e}")))?;
        let arr = value
            .as_array()
            .ok_or_else(|| HandError::invalid("theta", format!("expected a JSON array of {POSE_DIM} numbers")))?;
        let mut nums = Vec::with_capacity(arr.len());
        for (i, v) in arr.iter().enumerate() {
            let x =
                v.as_f64().ok_or_else(|| HandError::invalid(format!("theta[{i}]"), format!("{v} is not a number")))?;
            nums.push(x);
        }
        Self::from_slice(&nums)
    }

    /// θ clamped into [`POSE_MIN`], [`POSE_MAX`] (NaN becomes 0).
    pub fn clamped(&self) -> Pose {
        let mut theta = self.theta;
        for (i, t) in theta.iter_mut().enumerate() {
            *t = if t.is_nan() { 0.0 } else { t.clamp(POSE_MIN[i], POSE_MAX[i]) };
        }
        Pose { theta }
    }

    /// Whether every angle is finite and within its limits (with a tolerance of 1e-6 rad).
    pub fn is_within_limits(&self) -> bool {
        self.theta.iter().enumerate().all(|(i, &t)| t >= POSE_MIN[i] - 1e-6 && t <= POSE_MAX[i] + 1e-6)
    }

    /// Linear interpolation `(1 − s)·self + s·other`.
    pub fn lerp(&self, other: &Pose, s: f32) -> Pose {
        let mut theta = [0.0; POSE_DIM];
        for (i, t) in theta.iter_mut().enumerate() {
            *t = self.theta[i] + (other.theta[i] - self.theta[i]) * s;
        }
        Pose { theta }
    }
}

/// Root transform: canonical hand frame → world. `x_world = rotation · x + translation`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RootTransform {
    pub rotation: Quat,
    pub translation: Vec3,
}

impl Default for RootTransform {
    fn default() -> Self {
        RootTransform::IDENTITY
    }
}

impl RootTransform {
    pub const IDENTITY: RootTransform = RootTransform { rotation: Quat::IDENTITY, translation: Vec3::ZERO };

    /// XYZ Euler angles in degrees (applied x, then y, then z: R = Rz·Ry·Rx), translation in metres.
    pub fn from_euler_deg(rotation_deg: [f32; 3], translation: Vec3) -> RootTransform {
        let [x, y, z] = rotation_deg.map(f32::to_radians);
        let rotation = Quat::from_rotation_z(z) * Quat::from_rotation_y(y) * Quat::from_rotation_x(x);
        RootTransform { rotation, translation }
    }

    /// Maps a canonical-frame point to world space.
    pub fn apply(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// The same transform as an affine matrix.
    pub fn to_affine(&self) -> Affine3A {
        Affine3A::from_rotation_translation(self.rotation.normalize(), self.translation)
    }
}

/// Which hand.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Side {
    Right,
    Left,
}

impl Side {
    /// +1 for the right hand, −1 for the left (the sign of x in the canonical frame).
    pub fn sign(self) -> f32 {
        match self {
            Side::Right => 1.0,
            Side::Left => -1.0,
        }
    }
    /// The other hand.
    pub fn other(self) -> Side {
        match self {
            Side::Right => Side::Left,
            Side::Left => Side::Right,
        }
    }
    /// "right" or "left".
    pub fn name(self) -> &'static str {
        match self {
            Side::Right => "right",
            Side::Left => "left",
        }
    }
}

impl std::str::FromStr for Side {
    type Err = HandError;
    fn from_str(s: &str) -> Result<Side> {
        match s.to_ascii_lowercase().as_str() {
            "right" | "r" => Ok(Side::Right),
            "left" | "l" => Ok(Side::Left),
            _ => Err(HandError::Unknown { kind: "hand side".into(), name: s.into(), expected: "right, left".into() }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn limits_contain_zero_and_are_ordered() {
        for i in 0..POSE_DIM {
            assert!(POSE_MIN[i] <= 0.0 && 0.0 <= POSE_MAX[i] && POSE_MIN[i] < POSE_MAX[i], "{i}");
        }
    }

    #[test]
    fn from_slice_rejects_bad_input() {
        assert!(Pose::from_slice(&[0.0; 24]).is_err());
        assert!(Pose::from_slice(&[0.0; 26]).is_err());
        let mut v = [0.1f64; 25];
        v[7] = f64::NAN;
        let err = Pose::from_slice(&v).unwrap_err().to_string();
        assert!(err.contains("theta[7]"), "{err}");
        v[7] = 1e300; // overflows f32
        assert!(Pose::from_slice(&v).is_err());
        v[7] = 0.3;
        assert_eq!(Pose::from_slice(&v).unwrap().theta[7], 0.3);
    }

    #[test]
    fn json_parsing() {
        let ok = format!("[{}]", vec!["0.5"; 25].join(","));
        assert_eq!(Pose::from_json_str(&ok).unwrap().theta[3], 0.5);
        let bad = format!("[{},\"x\"]", vec!["0.5"; 24].join(","));
        assert!(Pose::from_json_str(&bad).unwrap_err().to_string().contains("theta[24]"));
        assert!(Pose::from_json_str("[1,2,3]").is_err());
        assert!(Pose::from_json_str("{\"a\": 1}").is_err());
        assert!(Pose::from_json_str("[1, 2").is_err());
        assert!(Pose::from_json_str(&format!("[{}, NaN]", vec!["0"; 24].join(","))).is_err());
        let dir = std::env::temp_dir().join(format!("rh_hand_pose_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("theta.json");
        std::fs::write(&f, &bad).unwrap();
        let e = Pose::from_json_file(&f).unwrap_err().to_string();
        assert!(e.contains("theta.json") && e.contains("theta[24]"), "{e}");
        assert!(Pose::from_json_file(&dir.join("missing.json")).is_err());
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn clamped_is_within_limits() {
        let p = Pose { theta: [10.0; POSE_DIM] }.clamped();
        assert!(p.is_within_limits());
        assert_eq!(p.theta, POSE_MAX);
        let mut q = Pose { theta: [-10.0; POSE_DIM] };
        q.theta[3] = f32::NAN;
        let q = q.clamped();
        assert!(q.is_within_limits());
        assert_eq!(q.theta[3], 0.0);
    }

    #[test]
    fn euler_order_is_z_y_x() {
        let r = RootTransform::from_euler_deg([90.0, 0.0, 90.0], Vec3::new(1.0, 2.0, 3.0));
        // x first: +y -> +z; then z: +z stays.
        assert!((r.apply(Vec3::Y) - Vec3::new(1.0, 2.0, 4.0)).length() < 1e-5);
        // +x: x-rotation keeps it, z-rotation takes it to +y.
        assert!((r.apply(Vec3::X) - Vec3::new(1.0, 3.0, 3.0)).length() < 1e-5);
    }
}
