//! rhands core: the maths, cameras, meshes and images every other crate shares.
//!
//! Conventions used everywhere in rhands:
//! - lengths in metres, angles in radians unless a name ends in `_deg`;
//! - images are linear RGB `f32`, row-major, pixel (0, 0) at the top left, pixel centres at
//!   integer + 0.5;
//! - cameras follow OpenCV: x right, y down, z forward, intrinsics `K` and a world-to-camera
//!   rigid transform `[R|t]` (`x_cam = R·x_world + t`).
//!
//! Nothing here knows about tensors.

pub mod alloc;
pub mod assets;
pub mod bvh;
pub mod camera;
pub mod error;
pub mod geometry;
pub mod image;
pub mod io;
pub mod mesh;
pub mod metrics;
pub mod openmp;
pub mod preset;
pub mod process;
pub mod rng;
pub mod tonemap;

pub use bvh::{Hit, TriangleBvh};
pub use camera::{Camera, Framing};
pub use error::{CoreError, Result};
pub use geometry::{Aabb, Ray};
pub use glam::{Affine3A, Mat3, Mat4, Quat, Vec2, Vec3, Vec4};
pub use image::{GrayImage, RgbImage};
pub use mesh::TriMesh;
pub use preset::Preset;
