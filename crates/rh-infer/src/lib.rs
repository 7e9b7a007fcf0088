//! rhands inference: what rendering a trained hand needs and nothing of training or of the light
//! stage. A run folder's config and weights ([`load_run`], no optimiser), the four models behind
//! one interface ([`Model`]), the posed hands of a frame ([`HandsFrame`]), the per-light inputs of
//! the teacher and GGX ([`light`], [`olat`]), environment-map lighting for the student and DRAM
//! ([`env`]), and the [`Renderer`], which times its stages ([`InferTimes`]).
//!
//! Layers, each using only those above it: `error`, `config` → `checkpoint` → `run` → `model` →
//! `loaded`; `times`, `frame` → `light` → `env` → `olat` → `renderer`.

pub mod checkpoint;
pub mod config;
pub mod env;
pub mod error;
pub mod frame;
pub mod light;
pub mod loaded;
pub mod model;
pub mod olat;
pub mod renderer;
pub mod run;
pub mod times;

pub use config::{AdamWConfig, Decoder, EnvConfig, Method, TrainConfig, Visibility};
pub use error::{InferError, Result};
pub use frame::HandsFrame;
pub use loaded::{LoadedRun, load_run};
pub use model::Model;
pub use renderer::{Lighting, Renderer};
pub use run::RunDir;
pub use times::InferTimes;
