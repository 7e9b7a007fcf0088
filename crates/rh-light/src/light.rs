//! Point and directional lights, and what a surface point receives from them.
//!
//! Point: irradiance on a surface at `p` with unit normal `n` is `I·max(0, n·ωᵢ)/r²`, with
//! `ωᵢ = (position − p)/r`. Directional: `E·max(0, n·ω)` with `ω = direction` (toward the light).

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::{LightError, Result};

/// An isotropic point light (near field).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PointLight {
    /// World position in metres.
    pub position: Vec3,
    /// Radiant intensity in W/sr, per RGB channel.
    pub intensity: Vec3,
}

/// A light at infinity.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DirectionalLight {
    /// Unit vector from the scene toward the light.
    pub direction: Vec3,
    /// Irradiance on a plane facing the light (W/m²), per RGB channel.
    pub irradiance: Vec3,
}

/// Any light the stage renderer handles directly (environment maps become sets of directional
/// lights, see [`crate::EnvMap`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Light {
    Point(PointLight),
    Directional(DirectionalLight),
}

/// What a light delivers at a point: the unit direction toward it, the irradiance on a plane
/// facing it, and the distance to it (infinite for directional lights).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Incident {
    pub dir: Vec3,
    pub irradiance: Vec3,
    pub distance: f32,
}

impl PointLight {
    pub fn new(position: Vec3, intensity: Vec3) -> Result<Self> {
        check_vec("point.position", position, false)?;
        check_vec("point.intensity", intensity, true)?;
        Ok(PointLight { position, intensity })
    }
}

impl DirectionalLight {
    /// `direction` is normalised; it must be non-zero.
    pub fn new(direction: Vec3, irradiance: Vec3) -> Result<Self> {
        check_vec("directional.direction", direction, false)?;
        check_vec("directional.irradiance", irradiance, true)?;
        if direction.length() < 1e-12 {
            return Err(LightError::invalid("directional.direction", "must be non-zero"));
        }
        Ok(DirectionalLight { direction: direction.normalize(), irradiance })
    }
}

fn check_vec(field: &str, v: Vec3, non_negative: bool) -> Result<()> {
    if !v.is_finite() {
        return Err(LightError::invalid(field, format!("{v} is not finite")));
    }
    if non_negative && v.min_element() < 0.0 {
        return Err(LightError::invalid(field, format!("{v} has a negative component")));
    }
    Ok(())
}

impl Light {
    /// Direction, irradiance (facing the light) and distance at world point `p`. For a point
    /// light at `p` itself the irradiance is zero.
    #[inline]
    pub fn incident(&self, p: Vec3) -> Incident {
        match self {
            Light::Point(l) => {
                let d = l.position - p;
                let r2 = d.length_squared();
                if r2 <= 0.0 {
                    return Incident { dir: Vec3::Z, irradiance: Vec3::ZERO, distance: 0.0 };
                }
                let r = r2.sqrt();
                Incident { dir: d / r, irradiance: l.intensity / r2, distance: r }
            }
            Light::Directional(l) => Incident { dir: l.direction, irradiance: l.irradiance, distance: f32::INFINITY },
        }
    }

    /// The same light with its power multiplied by `s`.
    pub fn scaled(&self, s: f32) -> Light {
        match *self {
            Light::Point(l) => Light::Point(PointLight { intensity: l.intensity * s, ..l }),
            Light::Directional(l) => Light::Directional(DirectionalLight { irradiance: l.irradiance * s, ..l }),
        }
    }
}

impl From<PointLight> for Light {
    fn from(l: PointLight) -> Self {
        Light::Point(l)
    }
}

impl From<DirectionalLight> for Light {
    fn from(l: DirectionalLight) -> Self {
        Light::Directional(l)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_light_falls_off_with_the_square_of_distance() {
        let l = Light::from(PointLight::new(Vec3::new(0.0, 2.0, 0.0), Vec3::splat(8.0)).unwrap());
        let i = l.incident(Vec3::ZERO);
        assert!((i.irradiance - Vec3::splat(2.0)).length() < 1e-6);
        assert!((i.dir - Vec3::Y).length() < 1e-6 && (i.distance - 2.0).abs() < 1e-6);
        assert!(PointLight::new(Vec3::NAN, Vec3::ONE).is_err());
        assert!(PointLight::new(Vec3::ZERO, -Vec3::ONE).is_err());
        let d = DirectionalLight::new(Vec3::new(0.0, 3.0, 0.0), Vec3::ONE).unwrap();
        assert_eq!(d.direction, Vec3::Y);
        assert!(DirectionalLight::new(Vec3::ZERO, Vec3::ONE).is_err());
    }
}
