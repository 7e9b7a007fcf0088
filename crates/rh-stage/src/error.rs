//! Errors of the light stage: every variant names the file, the field and what was expected.

use std::path::PathBuf;

/// Result alias for the stage crate.
pub type Result<T> = std::result::Result<T, StageError>;

/// What can go wrong loading scenes, meshes and captures or rendering them.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// A file could not be opened, read, written or listed.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A scene, calibration or capture file is malformed (`what` names the field).
    #[error("{path}: {what}")]
    File { path: PathBuf, what: String },
    /// An OBJ file is malformed.
    #[error("{path}:{line}: {what}")]
    Obj { path: PathBuf, line: usize, what: String },
    /// A parameter is out of its domain.
    #[error("invalid {field}: {what}")]
    Invalid { field: String, what: String },
    /// Image I/O or core validation failed (the core error names the file or field).
    #[error(transparent)]
    Core(#[from] rh_core::CoreError),
    /// Lights or environment maps failed (the light error names the file or field).
    #[error(transparent)]
    Light(#[from] rh_light::LightError),
    /// The hand model failed (the hand error names the file or field).
    #[error(transparent)]
    Hand(#[from] rh_hand::HandError),
}

impl StageError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        StageError::Io { path: path.into(), source }
    }
    pub fn file(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        StageError::File { path: path.into(), what: what.into() }
    }
    pub fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        StageError::Invalid { field: field.into(), what: what.into() }
    }
}
