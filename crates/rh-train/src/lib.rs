//! rhands training: the AdamW optimiser with inspectable state, losses, checkpoints that resume
//! exactly, training samples from light-stage captures with their cache, environment-map sets,
//! the distillation sets of the student and DRAM, and the training loop. What rendering with a
//! trained run needs (its config, weights, models and renderer) is `rh_infer`'s.
//!
//! Layers, each using only those above it: `error` → `adamw`, `loss` → `checkpoint` → `envset`
//! → `sample` → `distill` → `trainer`; `fixture` builds a tiny capture for tests.

pub mod adamw;
pub mod checkpoint;
pub mod distill;
pub mod envset;
pub mod error;
pub mod fixture;
pub mod loss;
pub mod sample;
pub mod trainer;

pub use adamw::AdamW;
pub use checkpoint::Checkpoint;
pub use error::{Result, TrainError};
pub use rh_infer::{Decoder, EnvConfig, Method, RunDir, TrainConfig};
pub use sample::{Sample, SampleKey, SampleSource, Split};
pub use trainer::{StepStats, TrainSummary, Trainer};
