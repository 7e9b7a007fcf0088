//! rhands training: the AdamW optimiser with inspectable state, losses, checkpoints that resume
//! exactly, training samples from light-stage captures with their cache, the training loop of the
//! OLAT teacher and the GGX baseline, and the run-folder layout.

pub mod adamw;
pub mod checkpoint;
pub mod config;
pub mod distill;
pub mod envset;
pub mod error;
pub mod eval;
pub mod eval_env;
pub mod eval_grids;
pub mod fixture;
pub mod grids;
pub mod infer;
pub mod loss;
pub mod model;
pub mod run;
pub mod sample;
pub mod trainer;

pub use adamw::AdamW;
pub use checkpoint::Checkpoint;
pub use config::{EnvConfig, Method, TrainConfig};
pub use error::{Result, TrainError};
pub use run::RunDir;
pub use sample::{Sample, SampleKey, SampleSource, Split};
pub use trainer::{StepStats, TrainSummary, Trainer};
