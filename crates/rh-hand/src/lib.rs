//! rhands hand: the pose space, rig, linear blend skinning, the built-in procedural hand, glTF
//! import, skin maps, named poses and sequences, mesh export and a preview renderer.
//!
//! Canonical frame (every scene uses it): metres; the wrist joint of a hand with an identity
//! root at the origin, the middle finger along +y, the palm facing +z (a camera on +z sees the
//! palm), the right thumb towards +x. The root transform moves the hand from there. The left
//! hand is the right hand mirrored in x (triangle winding flipped so normals still point out).

pub mod atlas;
mod cage;
pub mod error;
pub mod gltf_import;
pub mod model;
pub mod pose;
pub mod poses;
pub mod preview;
pub mod procedural;
pub mod rig;
pub mod skin_maps;
pub mod skinning;
pub mod subdivision;
pub mod subject;

pub use error::{HandError, Result};
pub use pose::{POSE_DIM, Pose, RootTransform, Side};
pub use poses::{pose_names, random_pose};
pub use subject::SubjectParams;
pub use model::HandModel;
pub use skin_maps::SkinMaps;
