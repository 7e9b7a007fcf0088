//! Errors of training, checkpoints, samples and evaluation; each names the file or field.

use std::path::PathBuf;

pub type Result<T> = std::result::Result<T, TrainError>;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {what}")]
    Checkpoint { path: PathBuf, what: String },
    #[error("{0}")]
    Torch(#[from] tch::TchError),
    /// A non-finite or exploding loss; nothing was saved for this step, so `last_good` (the newest
    /// checkpoint, or "none") is intact.
    #[error("training diverged at step {step}: loss {loss} ({why}); last good checkpoint: {last_good}{after}")]
    Diverged { step: u64, loss: f64, why: String, last_good: String, after: String },
    /// A run's `config.toml` (or a config value) is malformed; `what` names the field.
    #[error("{path}: {what}")]
    Config { path: PathBuf, what: String },
    /// An invalid argument or a capture the trainer cannot use (`field` names it).
    #[error("invalid {field}: {what}")]
    Invalid { field: String, what: String },
    /// Reading the capture failed (the stage error names the file).
    #[error(transparent)]
    Stage(#[from] rh_stage::StageError),
    /// Building primitives, plans, shadows or features failed.
    #[error(transparent)]
    Volume(#[from] rh_volume::VolumeError),
    /// Loading a run or rendering with it failed (the error names the file or field).
    #[error(transparent)]
    Infer(#[from] rh_infer::InferError),
    /// Image I/O or metrics failed (the core error names the file or field).
    #[error(transparent)]
    Core(#[from] rh_core::CoreError),
}

impl TrainError {
    pub fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        TrainError::Invalid { field: field.into(), what: what.into() }
    }
    pub fn config(path: impl Into<PathBuf>, what: impl Into<String>) -> Self {
        TrainError::Config { path: path.into(), what: what.into() }
    }
}
