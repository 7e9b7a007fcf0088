//! Named scales (DESIGN §4): one config type, presets change sizes and never code paths.
//!
//! | preset | w | S | slab | student UV | image |
//! | --- | --- | --- | --- | --- | --- |
//! | `tiny` | 8 | 4 | 32² | 8² | 32² |
//! | `cpu` (default) | 32 | 4 | 128² | 32² | 128² |
//! | `paper` | 64 | 8 | 512² | 128² | 512² |
//!
//! The slab side is `w·S` for one hand (two hands sit side by side, see [`crate::SlabLayout`]).
//! The joint-angle tiling resolution is `slab / 8`: the teacher U-Net halves the slab three times
//! before its bottleneck, where the joint feature is concatenated (64 at the paper's 512² slab).

use serde::{Deserialize, Serialize};

use crate::{Result, VolumeError};

/// Sizes of one scale of the method.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preset {
    /// Preset name (`tiny`, `cpu`, `paper`).
    pub name: String,
    /// Primitives per side of one hand's UV grid.
    pub w: usize,
    /// Voxels per side of one primitive (S×S×S).
    pub s: usize,
    /// Slab side in voxels for one hand (`w·S`).
    pub slab: usize,
    /// Student UV feature resolution per side (per hand).
    pub student_uv: usize,
    /// Default image side in pixels (renders; also the deep-shadow map resolution of point lights).
    pub image: usize,
}

impl Preset {
    /// Names accepted by [`Preset::named`].
    pub const NAMES: [&'static str; 3] = ["tiny", "cpu", "paper"];

    pub fn tiny() -> Preset {
        // DESIGN §4 lists w = 4; with the SDF opacity field 4×4 boxes per hand cover almost
        // none of a 32² image (1 of 108 mask pixels on the training fixture), so tiny uses 8.
        Preset { name: "tiny".into(), w: 8, s: 4, slab: 32, student_uv: 8, image: 32 }
    }
    pub fn cpu() -> Preset {
        Preset { name: "cpu".into(), w: 32, s: 4, slab: 128, student_uv: 32, image: 128 }
    }
    pub fn paper() -> Preset {
        Preset { name: "paper".into(), w: 64, s: 8, slab: 512, student_uv: 128, image: 512 }
    }

    /// A preset by name.
    pub fn named(name: &str) -> Result<Preset> {
        match name {
            "tiny" => Ok(Preset::tiny()),
            "cpu" => Ok(Preset::cpu()),
            "paper" => Ok(Preset::paper()),
            other => {
                Err(VolumeError::invalid("preset", format!("unknown preset {other:?} (expected tiny, cpu or paper)")))
            }
        }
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
    fn presets_are_consistent_with_the_design_table() {
        for name in Preset::NAMES {
            let p = Preset::named(name).unwrap();
            assert_eq!(p.slab, p.w * p.s, "{name}");
        }
        assert_eq!(Preset::paper().joint_res(), 64);
        assert_eq!(Preset::cpu().student_uv, 32);
        assert!(Preset::named("huge").is_err());
    }
}
