//! rhands lighting: point and directional lights, the light-stage rig and environment maps.
//!
//! Units: a [`PointLight`]'s intensity is in W/sr per RGB channel, so the irradiance it gives a
//! surface at distance `r` whose normal makes angle θ with the light is `I·cos θ / r²`; a
//! [`DirectionalLight`]'s `irradiance` is measured on a plane facing the light and its `direction`
//! is the unit vector *toward* the light. Environment maps ([`EnvMap`]) hold radiance; their
//! direction ↔ texel convention is documented in [`envmap`].

pub mod envmap;
pub mod light;
pub mod rig;

pub use envmap::EnvMap;
pub use light::{DirectionalLight, Light, PointLight};
pub use rig::StageRig;

use std::path::PathBuf;

/// Errors of the lighting crate; each names the file or the field.
#[derive(Debug, thiserror::Error)]
pub enum LightError {
    /// Reading an image file failed (the core error names the file).
    #[error(transparent)]
    Image(#[from] rh_core::CoreError),
    /// A file was read but its content is not a usable environment map.
    #[error("{path}: {what}")]
    Format { path: PathBuf, what: String },
    /// A parameter is out of its domain.
    #[error("invalid {field}: {what}")]
    Invalid { field: String, what: String },
}

impl LightError {
    pub fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        LightError::Invalid { field: field.into(), what: what.into() }
    }
}

/// Result alias for the lighting crate.
pub type Result<T> = std::result::Result<T, LightError>;
