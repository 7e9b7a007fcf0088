//! rhands light stage: the physically based ground-truth renderer of posed triangle meshes
//! (`docs/ARCHITECTURE.md`, "The light stage") and the OLAT capture data sets built with it.
//!
//! It shares no code path with the MVP renderer beyond the mesh and maths of `rh-core`:
//! triangles are ray traced with `rh_core::TriangleBvh`, lights come from `rh-light`, skin maps
//! from `rh-hand`. Conventions: metres, OpenCV cameras, linear RGB, pixel (0, 0) top left.
//!
//! - [`brdf`]: Lambert and GGX (α as given, separable Smith G, Schlick F);
//! - [`material`]: `lambert`, `ggx`, `skin`;
//! - [`sss`]: the Christensen–Burley diffusion profile and its spatial-hash convolution;
//! - [`geometry`]: merged meshes, BVH, SSS point sets;
//! - [`render`]: primary rays, shading, shared per-light work ([`LitScene`]);
//! - [`scene`]: the scene JSON format ([`Scene::load`]) and [`render_unlit_albedo`];
//! - [`capture`]: OLAT capture writer and reader ([`Capture::open`]).

pub mod brdf;
pub mod capture;
pub mod dataset;
pub mod error;
pub mod geometry;
pub mod material;
pub mod obj;
pub mod render;
pub mod rng;
pub mod scene;
pub mod sss;

pub use capture::{CaptureConfig, CaptureSummary, capture};
pub use dataset::Capture;
pub use error::{Result, StageError};
pub use geometry::{StageGeometry, StageObject};
pub use material::{Material, SkinParams, SkinTextures};
pub use render::{GBuffer, LitScene, Rendered, ShadedPoints, render};
pub use scene::{PosedHand, Scene, SceneLight, SceneObject, render_unlit_albedo};
