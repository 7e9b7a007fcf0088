//! rh-volume: the geometry half of RelightableHands. A mixture of volumetric primitives on the
//! posed mesh's UV atlas ([`PrimitiveGrid`]; built once per hand at its bind pose and re-placed on
//! every posed mesh by [`HandTemplate`], or built exactly from a posed mesh as the reference), a BVH over their boxes, the MVP ray marcher
//! written out as a sparse linear [`RenderPlan`] (`image = W · slab`, opacity frozen) or marched
//! straight through one lit slab ([`DirectMarch`]), deep shadow
//! maps ([`DeepShadow`]), per-voxel teacher features and the student's UV features.
//!
//! Plain Rust data only (no tensors): slabs and features are `Vec<f32>` in the layout documented
//! in [`slab`]. Nothing here shares a code path with the light stage beyond `rh-core`.

pub mod bake;
pub mod bvh;
pub mod coverage;
pub mod direct;
pub mod error;
pub mod export;
pub mod features;
pub mod grid;
pub mod march;
pub mod pixel_shadow;
pub mod plan;
pub mod primitive;
pub mod reference;
pub mod sdf;
pub mod shadow;
pub mod slab;
pub mod template;
pub mod uvfeatures;
pub mod uvmap;

pub use direct::DirectMarch;
pub use error::{Result, VolumeError};
pub use grid::{GridConfig, PrimitiveGrid, SurfaceParts};
pub use plan::RenderPlan;
pub use primitive::Primitive;
pub use shadow::DeepShadow;
pub use slab::SlabLayout;
pub use template::HandTemplate;
