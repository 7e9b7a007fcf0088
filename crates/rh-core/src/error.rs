//! Errors of the core crate: every variant names the file (or field) and what was expected.

use std::path::PathBuf;

/// Result alias for the core crate.
pub type Result<T> = std::result::Result<T, CoreError>;

/// What can go wrong reading, writing or validating core data.
#[derive(Debug, thiserror::Error)]
pub enum CoreError {
    /// The file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file exists but its content is not what its format promises.
    #[error("{path}: {what}")]
    Format { path: PathBuf, what: String },
    /// The file's extension names no format this function handles.
    #[error("{path}: unsupported file type (expected one of {expected})")]
    UnsupportedFormat { path: PathBuf, expected: String },
    /// Two inputs that must agree do not (sizes, lengths).
    #[error("{what}")]
    Mismatch { what: String },
    /// A value is out of its domain (NaN, negative size, ...).
    #[error("invalid {field}: {what}")]
    Invalid { field: String, what: String },
}

impl CoreError {
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        CoreError::Io { path: path.into(), source }
    }
    pub fn format(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        CoreError::Format { path: path.into(), what: what.into() }
    }
    pub fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        CoreError::Invalid { field: field.into(), what: what.into() }
    }
}
