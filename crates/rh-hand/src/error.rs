//! Errors of the hand crate. Every variant names the file (or the field) and what was expected,
//! so a caller can print it as one line.

use std::path::PathBuf;

/// What can go wrong building, loading or posing a hand.
#[derive(Debug, thiserror::Error)]
pub enum HandError {
    /// A file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// A file exists but does not hold what its format promises (truncated glTF, bad JSON, ...).
    #[error("{path}: {field}: {what}")]
    Format { path: PathBuf, field: String, what: String },
    /// A value given in code or on the command line is out of its domain.
    #[error("invalid {field}: {what}")]
    Invalid { field: String, what: String },
    /// A name (pose, subject, joint) that is not known.
    #[error("unknown {kind} {name:?} (expected one of: {expected})")]
    Unknown { kind: String, name: String, expected: String },
    /// An error from rh-core (image or mesh I/O).
    #[error(transparent)]
    Core(#[from] rh_core::CoreError),
}

impl HandError {
    pub(crate) fn format(path: impl Into<PathBuf>, field: impl Into<String>, what: impl Into<String>) -> Self {
        HandError::Format { path: path.into(), field: field.into(), what: what.into() }
    }
    pub(crate) fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        HandError::Invalid { field: field.into(), what: what.into() }
    }
    pub(crate) fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        HandError::Io { path: path.into(), source }
    }
}

/// Result alias for the hand crate.
pub type Result<T> = std::result::Result<T, HandError>;
