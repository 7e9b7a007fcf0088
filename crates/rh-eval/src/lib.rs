//! rhands evaluation: trained runs scored against the light stage on held-out data, and the
//! figures that show them.
//!
//! - [`olat_eval`]: held-out poses × cameras × held-out lights of a capture, the paper's Table 1
//!   analog (`docs/ARCHITECTURE.md`, "Evaluation protocol");
//! - [`env_eval`]: held-out environment maps against the stage's true ground truth;
//! - [`olat_figures`]: the qualitative OLAT figure grids (directional and near-field lights);
//! - [`figure`]: composing images into labelled figure grids, error maps, environment-map
//!   thumbnails;
//! - [`regions`]: where a method's error lives (silhouette band, highlights, shadow boundaries,
//!   interior).
//!
//! Layers, each using only those above it: `figure`, `regions` → `olat_figures` → `olat_eval` →
//! `env_eval`.

pub mod env_eval;
pub mod figure;
pub mod olat_eval;
pub mod olat_figures;
pub mod regions;

pub use env_eval::{EnvEvalOptions, evaluate_env};
pub use olat_eval::{EvalReport, SeqMetrics, evaluate, table};
