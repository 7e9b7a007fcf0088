//! rhands training: the AdamW optimiser with inspectable state, losses, and checkpoints that
//! resume exactly.

pub mod adamw;
pub mod checkpoint;
pub mod error;
pub mod loss;

pub use adamw::AdamW;
pub use checkpoint::Checkpoint;
pub use error::{Result, TrainError};
