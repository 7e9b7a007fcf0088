//! The joint table of the procedural hand's rig: indices, names and roles.
//!
//! Joint order: forearm (static root), wrist, thumb CMC/MCP/IP/tip, index MCP/PIP/DIP/tip,
//! middle MCP/PIP/DIP/tip, ring CMC/MCP/PIP/DIP/tip, pinky CMC/MCP/PIP/DIP/tip. Tip joints carry
//! no weight; they mark the fingertips for tests and scenes.

use crate::rig::JointRole;

pub(crate) const J_FOREARM: usize = 0;
pub(crate) const J_WRIST: usize = 1;
pub(crate) const J_THUMB_CMC: usize = 2;
pub(crate) const J_RING_CMC: usize = 14;
pub(crate) const J_PINKY_CMC: usize = 19;
pub(crate) const NUM_PROCEDURAL_JOINTS: usize = 24;

/// Base, second and third joint of digit `d` (0 thumb, 1 index, 2 middle, 3 ring, 4 pinky).
pub(crate) fn digit_joints(d: usize) -> [usize; 3] {
    match d {
        0 => [2, 3, 4],
        1 => [6, 7, 8],
        2 => [10, 11, 12],
        3 => [15, 16, 17],
        _ => [20, 21, 22],
    }
}

/// Tip joints: thumb, index, middle, ring, pinky.
pub(crate) const PROCEDURAL_TIPS: [usize; 5] = [5, 9, 13, 18, 23];

/// Joint names, by index.
pub(crate) const NAMES: [&str; NUM_PROCEDURAL_JOINTS] = [
    "forearm",
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
    "index_mcp",
    "index_pip",
    "index_dip",
    "index_tip",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "middle_tip",
    "ring_cmc",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "ring_tip",
    "pinky_cmc",
    "pinky_mcp",
    "pinky_pip",
    "pinky_dip",
    "pinky_tip",
];

/// Role of procedural joint `i`.
pub(crate) fn role_of(i: usize) -> JointRole {
    match i {
        J_FOREARM | J_WRIST => JointRole::Root,
        J_RING_CMC | J_PINKY_CMC => JointRole::Palm,
        _ => {
            for (d, &tip) in PROCEDURAL_TIPS.iter().enumerate() {
                if let Some(k) = digit_joints(d).iter().position(|&j| j == i) {
                    return JointRole::Digit { digit: d as u8, segment: k as u8 };
                }
                if tip == i {
                    return JointRole::Tip { digit: d as u8 };
                }
            }
            JointRole::Palm
        }
    }
}
