//! Errors of loading runs and rendering with them; each names the file or field.

use std::path::PathBuf;

pub type Result<T> = std::result::Result<T, InferError>;

#[derive(Debug, thiserror::Error)]
pub enum InferError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A checkpoint folder or one of its files is missing or malformed.
    #[error("{path}: {what}")]
    Checkpoint { path: PathBuf, what: String },
    #[error("{0}")]
    Torch(#[from] tch::TchError),
    /// A run's `config.toml` (or a config value) is malformed; `what` names the field.
    #[error("{path}: {what}")]
    Config { path: PathBuf, what: String },
    /// An invalid argument (`field` names it).
    #[error("invalid {field}: {what}")]
    Invalid { field: String, what: String },
    /// Building primitives, plans, shadows or features failed.
    #[error(transparent)]
    Volume(#[from] rh_volume::VolumeError),
    /// Images, presets or geometry failed (the core error names the file or field).
    #[error(transparent)]
    Core(#[from] rh_core::CoreError),
}

impl InferError {
    pub fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        InferError::Invalid { field: field.into(), what: what.into() }
    }
    pub fn config(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        InferError::Config { path: path.into(), what: what.into() }
    }
}
