//! The light-stage rig: point lights on a sphere around the subject.
//!
//! Default ([`StageRig::default_rig`]): 64 lights on a Fibonacci sphere of radius 1 m centred on
//! the origin (light `i` at height `y = 1 − (2i + 1)/N`, azimuth `i·(3 − √5)·π`, so the whole
//! sphere is covered evenly, including from below as in a full light-stage dome), each of
//! intensity π W/sr, so a white Lambertian surface at the centre facing a light has radiance 1.
//! Held-out lights (never used for training): every light with `i % 8 == 3`.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::{LightError, PointLight, Result};

/// A light stage: `lights[i]` is OLAT light `i`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageRig {
    pub lights: Vec<PointLight>,
    /// Centre of the sphere (metres).
    pub center: Vec3,
    /// Radius of the sphere (metres).
    pub radius: f32,
    /// Sorted indices of the held-out lights.
    pub held_out: Vec<usize>,
}

impl StageRig {
    pub const DEFAULT_COUNT: usize = 64;
    pub const DEFAULT_RADIUS: f32 = 1.0;
    /// Every `HELD_OUT_PERIOD`-th light (starting at `HELD_OUT_OFFSET`) is held out.
    pub const HELD_OUT_PERIOD: usize = 8;
    pub const HELD_OUT_OFFSET: usize = 3;

    /// The default rig (see the module doc).
    pub fn default_rig() -> StageRig {
        // The constants are valid, so this cannot fail.
        StageRig::fibonacci(Self::DEFAULT_COUNT, Self::DEFAULT_RADIUS, Vec3::ZERO, Vec3::splat(std::f32::consts::PI))
            .expect("default rig parameters are valid")
    }

    /// `count` lights of equal `intensity` (W/sr) on a Fibonacci sphere; held-out lights as in
    /// the module doc (for `count < 4` none is held out).
    pub fn fibonacci(count: usize, radius: f32, center: Vec3, intensity: Vec3) -> Result<StageRig> {
        if count == 0 {
            return Err(LightError::invalid("stage.count", "need at least one light"));
        }
        if !(radius.is_finite() && radius > 0.0) {
            return Err(LightError::invalid("stage.radius", format!("{radius} is not a positive length")));
        }
        if !center.is_finite() {
            return Err(LightError::invalid("stage.center", "not finite"));
        }
        let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
        let lights = (0..count)
            .map(|i| {
                let y = 1.0 - (2 * i + 1) as f32 / count as f32;
                let s = (1.0 - y * y).max(0.0).sqrt();
                let phi = golden * i as f32;
                PointLight::new(center + radius * Vec3::new(s * phi.cos(), y, s * phi.sin()), intensity)
            })
            .collect::<Result<Vec<_>>>()?;
        let held_out = if count < 4 {
            Vec::new()
        } else {
            (0..count).filter(|i| i % Self::HELD_OUT_PERIOD == Self::HELD_OUT_OFFSET % count).collect()
        };
        Ok(StageRig { lights, center, radius, held_out })
    }

    pub fn len(&self) -> usize {
        self.lights.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lights.is_empty()
    }

    /// Indices of the lights used for training (all but the held-out ones).
    pub fn training_indices(&self) -> Vec<usize> {
        (0..self.lights.len()).filter(|i| self.held_out.binary_search(i).is_err()).collect()
    }

    pub fn held_out_indices(&self) -> &[usize] {
        &self.held_out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fibonacci_rig_is_even_on_the_sphere_and_splits_lights() {
        let rig = StageRig::default_rig();
        assert_eq!(rig.len(), 64);
        for l in &rig.lights {
            assert!(((l.position - rig.center).length() - 1.0).abs() < 1e-5);
        }
        // Even coverage: the centroid is near the centre, and lights are not clumped.
        let mean = rig.lights.iter().map(|l| l.position).sum::<Vec3>() / 64.0;
        assert!(mean.length() < 0.05, "{mean}");
        let min_dist = (0..64)
            .flat_map(|i| (0..i).map(move |j| (i, j)))
            .map(|(i, j)| (rig.lights[i].position - rig.lights[j].position).length())
            .fold(f32::INFINITY, f32::min);
        assert!(min_dist > 0.3, "{min_dist}");
        assert_eq!(rig.held_out, vec![3, 11, 19, 27, 35, 43, 51, 59]);
        assert_eq!(rig.training_indices().len() + rig.held_out.len(), 64);
        assert!(rig.training_indices().iter().all(|i| !rig.held_out.contains(i)));
        assert_eq!(StageRig::fibonacci(8, 1.0, Vec3::ZERO, Vec3::ONE).unwrap().held_out, vec![3]);
        assert!(StageRig::fibonacci(0, 1.0, Vec3::ZERO, Vec3::ONE).is_err());
        assert!(StageRig::fibonacci(4, -1.0, Vec3::ZERO, Vec3::ONE).is_err());
    }
}
