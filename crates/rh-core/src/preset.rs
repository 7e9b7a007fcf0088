//! The named scales of the method: one table, [`PRESETS`], with every size that a preset sets
//! (primitives, voxels, images, the light stage's capture, training steps, environment-map
//! settings). Presets change sizes and step counts, never code paths. An unknown name is an
//! error; nothing falls back to another preset. The reasoning behind the numbers is in
//! `docs/ARCHITECTURE.md`, "Presets".
//!
//! | preset | w | S | slab | student UV | image | capture (lights, cameras, poses, spp, held-out spp) | map lights |
//! | --- | --- | --- | --- | --- | --- | --- | --- |
//! | `tiny` | 8 | 4 | 32² | 8² | 32² | 8, 2, 3, 2, 8 | 4 × 8 |
//! | `cpu` (default) | 32 | 4 | 128² | 32² | 128² | 32, 6, 8, 4, 32 | 8 × 16 |
//! | `paper` | 64 | 8 | 512² | 128² | 512² | 64, 8, 16, 4, 32 | 16 × 32 |
//!
//! The slab side is `w·S` for one hand (two hands sit side by side). The joint-angle tiling
//! resolution is `slab / 8`: the teacher U-Net halves the slab three times before its
//! bottleneck, where the joint feature is concatenated (64 at the paper's 512² slab).

use crate::error::{CoreError, Result};

/// The light stage's capture at one scale.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CaptureSizes {
    /// Image side in pixels.
    pub image: u32,
    /// Stage lights on the sphere around the hand.
    pub lights: usize,
    /// Cameras of the capture ring.
    pub cameras: usize,
    /// Frames per sequence.
    pub poses: usize,
    /// Samples per pixel of the stage's training renders.
    pub samples_per_pixel: u32,
    /// Samples per pixel of the held-out (evaluation) images: enough that their own noise is
    /// negligible next to any model's error (the capture measures it against 4× as many).
    pub eval_samples_per_pixel: u32,
}

/// Step counts of training at one scale.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct TrainSizes {
    /// Optimiser steps of the teacher and GGX.
    pub olat_steps: u64,
    /// Steps during which the physical transmittance replaces the learned shadow.
    pub warmup_steps: u64,
    /// Optimiser steps of the student and DRAM.
    pub env_steps: u64,
    /// A checkpoint every this many steps.
    pub checkpoint_every: u64,
}

/// Environment-map settings of the student and DRAM at one scale.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct EnvSizes {
    /// Rows of the map's lat-long light grid (its columns are twice as many).
    pub rows: u32,
    /// Seeded (map, rotation) draws of the training maps.
    pub draws: usize,
    /// Seeded procedural training maps on top of the draws.
    pub procedural: usize,
    /// Cameras per training frame with per-light teacher images.
    pub cameras_per_frame: usize,
    /// Deep-shadow rays per side for the map's directional lights.
    pub shadow_resolution: usize,
    /// Lights per teacher batch when summing OLATs.
    pub light_chunk: usize,
}

/// Every size of one named scale.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Preset {
    /// `tiny`, `cpu` or `paper`.
    pub name: &'static str,
    /// Primitives per side of one hand's UV grid.
    pub w: usize,
    /// Voxels per side of one primitive (S×S×S).
    pub s: usize,
    /// Slab side in voxels for one hand (`w·S`).
    pub slab: usize,
    /// Student UV feature resolution per side (per hand).
    pub student_uv: usize,
    /// Default image side in pixels of renders; also the deep-shadow resolution of point lights.
    pub image: usize,
    pub capture: CaptureSizes,
    pub train: TrainSizes,
    pub env: EnvSizes,
}

/// The table. `tiny` uses w = 8: with the signed-distance opacity, 4 × 4 boxes per hand cover
/// almost none of a 32² image (1 of 108 mask pixels on the training fixture).
pub const PRESETS: [Preset; 3] = [
    Preset {
        name: "tiny",
        w: 8,
        s: 4,
        slab: 32,
        student_uv: 8,
        image: 32,
        capture: CaptureSizes {
            image: 32,
            lights: 8,
            cameras: 2,
            poses: 3,
            samples_per_pixel: 2,
            eval_samples_per_pixel: 8,
        },
        train: TrainSizes { olat_steps: 60, warmup_steps: 10, env_steps: 40, checkpoint_every: 20 },
        env: EnvSizes { rows: 4, draws: 8, procedural: 4, cameras_per_frame: 1, shadow_resolution: 32, light_chunk: 8 },
    },
    Preset {
        name: "cpu",
        w: 32,
        s: 4,
        slab: 128,
        student_uv: 32,
        image: 128,
        capture: CaptureSizes {
            image: 128,
            lights: 32,
            cameras: 6,
            poses: 8,
            samples_per_pixel: 4,
            eval_samples_per_pixel: 32,
        },
        train: TrainSizes { olat_steps: 4000, warmup_steps: 200, env_steps: 2000, checkpoint_every: 250 },
        env: EnvSizes {
            rows: 8,
            draws: 64,
            procedural: 64,
            cameras_per_frame: 3,
            shadow_resolution: 64,
            light_chunk: 8,
        },
    },
    Preset {
        name: "paper",
        w: 64,
        s: 8,
        slab: 512,
        student_uv: 128,
        image: 512,
        capture: CaptureSizes {
            image: 512,
            lights: 64,
            cameras: 8,
            poses: 16,
            samples_per_pixel: 4,
            eval_samples_per_pixel: 32,
        },
        train: TrainSizes { olat_steps: 100_000, warmup_steps: 1000, env_steps: 100_000, checkpoint_every: 1000 },
        env: EnvSizes {
            rows: 16,
            draws: 256,
            procedural: 256,
            cameras_per_frame: 8,
            shadow_resolution: 256,
            light_chunk: 16,
        },
    },
];

impl Preset {
    /// Names accepted by [`Preset::named`].
    pub const NAMES: [&'static str; 3] = ["tiny", "cpu", "paper"];

    /// The preset called `name`; an unknown name is an error naming the accepted ones.
    pub fn named(name: &str) -> Result<Preset> {
        PRESETS.iter().find(|p| p.name == name).cloned().ok_or_else(|| {
            CoreError::invalid("preset", format!("unknown preset {name:?} (expected tiny, cpu or paper)"))
        })
    }
    pub fn tiny() -> Preset {
        PRESETS[0].clone()
    }
    pub fn cpu() -> Preset {
        PRESETS[1].clone()
    }
    pub fn paper() -> Preset {
        PRESETS[2].clone()
    }

    /// Side of the joint-angle tiling (`slab / 8`, at least 1).
    pub fn joint_res(&self) -> usize {
        (self.slab / 8).max(1)
    }
}

impl Default for Preset {
    fn default() -> Self {
        Preset::cpu()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_consistent() {
        for (name, p) in Preset::NAMES.iter().zip(&PRESETS) {
            assert_eq!(*name, p.name);
            assert_eq!(Preset::named(name).unwrap(), *p);
            assert_eq!(p.slab, p.w * p.s, "{name}");
            // The slab must survive the U-Net's three halvings.
            assert_eq!(p.slab % 8, 0, "{name}");
            assert_eq!(p.capture.image as usize, p.image, "{name}");
            assert!(p.train.warmup_steps < p.train.olat_steps, "{name}");
        }
        assert_eq!(Preset::paper().joint_res(), 64);
        let e = Preset::named("huge").unwrap_err().to_string();
        assert!(e.contains("huge") && e.contains("tiny"), "{e}");
    }
}
