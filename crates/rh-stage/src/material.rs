//! Materials of the stage: `lambert`, `ggx` and `skin` (`docs/ARCHITECTURE.md`, "The light stage").
//!
//! - `lambert {albedo}`: f = albedo/π.
//! - `ggx {alpha, f0, specular, albedo}`: f = specular·F·G·D/(4|n·l||n·v|) + albedo/π
//!   (see [`crate::brdf`]; α used as given).
//! - `skin`: a dielectric GGX specular layer (f0 ≈ 0.028, α from the roughness map, which holds
//!   GGX α directly) over a diffuse layer. Off the nails the diffuse layer is subsurface
//!   scattering: exit radiance `albedo(x)·M(x)/π`, with `M` the irradiance convolved with a
//!   normalised Christensen–Burley profile ([`crate::sss`]); on the nails (nail map = 1; blended
//!   by its value) it is plain Lambert with the albedo texture, no scattering. No Fresnel
//!   transmission factor is applied to the diffuse layer (the specular layer reflects ≤ 3 %).

use std::sync::Arc;

use glam::{Vec2, Vec3};
use rh_core::{GrayImage, RgbImage};

/// Skin maps in UV space (u right, v down): linear diffuse albedo, GGX α, nail mask.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinTextures {
    pub albedo: RgbImage,
    pub roughness: GrayImage,
    pub nail: GrayImage,
}

impl SkinTextures {
    /// Default linear skin albedo for objects that are not hands (a light skin tone).
    pub const DEFAULT_ALBEDO: Vec3 = Vec3::new(0.56, 0.38, 0.30);
    /// Default GGX α of skin.
    pub const DEFAULT_ALPHA: f32 = 0.3;

    /// Constant maps (1×1).
    pub fn uniform(albedo: Vec3, alpha: f32) -> SkinTextures {
        SkinTextures {
            albedo: RgbImage::filled(1, 1, albedo),
            roughness: GrayImage::filled(1, 1, alpha),
            nail: GrayImage::filled(1, 1, 0.0),
        }
    }

    /// Mean albedo of the texture (sets the diffusion profile's shape).
    pub fn mean_albedo(&self) -> Vec3 {
        self.albedo.data.iter().copied().sum::<Vec3>() / self.albedo.data.len().max(1) as f32
    }
}

/// The `skin` material (see the module doc). Fields other than the textures come from the scene
/// file's optional overrides.
#[derive(Clone, Debug, PartialEq)]
pub struct SkinParams {
    pub textures: Arc<SkinTextures>,
    /// Replaces the albedo texture when set.
    pub albedo: Option<Vec3>,
    /// Replaces the roughness map (GGX α) when set.
    pub alpha: Option<f32>,
    /// Fresnel reflectance at normal incidence of the specular layer.
    pub f0: f32,
    /// Diffuse mean free path per channel, in millimetres (red travels furthest).
    pub mfp_mm: Vec3,
    /// Subsurface scattering on (`false`: the diffuse layer is Lambert everywhere).
    pub sss: bool,
    /// Target spacing of the irradiance points (mesh vertices after subdivision), millimetres.
    pub point_spacing_mm: f32,
}

impl SkinParams {
    /// Skin f0 (dielectric, index of refraction ≈ 1.4).
    pub const F0: f32 = 0.028;
    /// Jensen et al. 2001 "skin1" diffuse mean free paths (mm), as used by Christensen–Burley.
    pub const MFP_MM: Vec3 = Vec3::new(3.67, 1.37, 0.68);
    /// The default point spacing: the procedural hand's vertices (mean edge ≈ 2.8 mm) are used
    /// as they are; coarser meshes are subdivided.
    pub const POINT_SPACING_MM: f32 = 3.0;

    pub fn new(textures: Arc<SkinTextures>) -> SkinParams {
        SkinParams {
            textures,
            albedo: None,
            alpha: None,
            f0: Self::F0,
            mfp_mm: Self::MFP_MM,
            sss: true,
            point_spacing_mm: Self::POINT_SPACING_MM,
        }
    }

    #[inline]
    pub fn albedo_at(&self, uv: Vec2) -> Vec3 {
        self.albedo.unwrap_or_else(|| self.textures.albedo.sample_bilinear(uv))
    }
    #[inline]
    pub fn alpha_at(&self, uv: Vec2) -> f32 {
        self.alpha.unwrap_or_else(|| self.textures.roughness.sample_bilinear(uv)).max(1e-3)
    }
    #[inline]
    pub fn nail_at(&self, uv: Vec2) -> f32 {
        self.textures.nail.sample_bilinear(uv).clamp(0.0, 1.0)
    }
    /// The albedo that shapes the diffusion profile: the override or the texture mean.
    pub fn profile_albedo(&self) -> Vec3 {
        self.albedo.unwrap_or_else(|| self.textures.mean_albedo())
    }
}

/// A surface material.
#[derive(Clone, Debug, PartialEq)]
pub enum Material {
    Lambert { albedo: Vec3 },
    Ggx { alpha: f32, f0: f32, specular: Vec3, albedo: Vec3 },
    Skin(SkinParams),
}

impl Material {
    /// The diffuse albedo at `uv` (what `render_unlit_albedo` shows).
    pub fn albedo_at(&self, uv: Vec2) -> Vec3 {
        match self {
            Material::Lambert { albedo } | Material::Ggx { albedo, .. } => *albedo,
            Material::Skin(s) => s.albedo_at(uv),
        }
    }

    /// Whether the material needs the subsurface-scattering pass.
    pub fn has_sss(&self) -> bool {
        matches!(self, Material::Skin(s) if s.sss)
    }
}
