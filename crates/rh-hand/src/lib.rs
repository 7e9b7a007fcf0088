//! rhands hand: the pose space, rig, linear blend skinning, the built-in procedural hand, glTF
//! import, skin maps, named poses and sequences, mesh export and a preview renderer.
//!
//! Canonical frame (every scene uses it): metres; the wrist joint of a hand with an identity
//! root at the origin, the middle finger along +y, the palm facing +z (a camera on +z sees the
//! palm), the right thumb towards +x. The root transform moves the hand from there. The left
//! hand is the right hand mirrored in x (triangle winding flipped so normals still point out).
//!
//! Data flow: [`Pose`] (θ ∈ R²⁵, see [`pose`]) + [`RootTransform`] → [`HandModel::pose`]
//! (forward kinematics in [`rig`], LBS in [`skinning`], then the root) → a posed
//! [`rh_core::TriMesh`] with the same topology and face-varying UV atlas as the bind mesh.
//! Models come from [`HandModel::procedural`] (cage in `cage`, [`subdivision`], [`atlas`],
//! [`procedural`], [`subject`]) or [`HandModel::from_gltf`] ([`gltf_import`]); both carry
//! [`SkinMaps`]. [`poses`] and [`mod@sequence`] make evaluation poses; [`export`] writes
//! OBJ/PLY/GLB; [`preview`] renders a quick shaded image.

pub mod atlas;
mod cage;
pub mod error;
pub mod export;
pub mod gltf_import;
pub mod model;
pub mod pose;
pub mod poses;
pub mod preview;
pub mod procedural;
mod procedural_joints;
pub mod rig;
pub mod sequence;
pub mod skin_maps;
pub mod skinning;
pub mod subdivision;
pub mod subject;

pub use atlas::AtlasKind;
pub use error::{HandError, Result};
pub use export::write_mesh;
pub use model::HandModel;
pub use pose::{POSE_DIM, Pose, RootTransform, Side};
pub use poses::{pose_names, random_pose};
pub use preview::{PreviewItem, framing_camera, render_preview, write_preview};
pub use sequence::{Frame, HandInstance, SequenceKind, sequence};
pub use skin_maps::SkinMaps;
pub use subject::SubjectParams;
