//! Pixel jitter randomness: rh-core's SplitMix64, one stream per pixel, so renders are
//! reproducible for a seed on any machine and any thread count.

pub use rh_core::rng::SplitMix64 as Rng;
