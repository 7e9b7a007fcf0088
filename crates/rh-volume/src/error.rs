//! Errors of the volume crate: every variant names the field (or file) and what was expected.

use std::path::PathBuf;

/// Result alias for the volume crate.
pub type Result<T> = std::result::Result<T, VolumeError>;

/// What can go wrong building primitives, plans and features.
#[derive(Debug, thiserror::Error)]
pub enum VolumeError {
    /// A value is out of its domain (NaN, zero size, unknown preset, ...).
    #[error("invalid {field}: {what}")]
    Invalid { field: String, what: String },
    /// Two inputs that must agree do not (slab length versus layout, image size versus plan).
    #[error("{what}")]
    Mismatch { what: String },
    /// Reading or writing a file failed.
    #[error("{path}: {what}")]
    File { path: PathBuf, what: String },
    /// An error from the core crate (mesh validation, I/O).
    #[error(transparent)]
    Core(#[from] rh_core::CoreError),
}

impl VolumeError {
    pub fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        VolumeError::Invalid { field: field.into(), what: what.into() }
    }
    pub fn mismatch(what: impl Into<String>) -> Self {
        VolumeError::Mismatch { what: what.into() }
    }
}
