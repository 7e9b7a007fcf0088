//! Reflectance models (`docs/ARCHITECTURE.md`, "The light stage"): Lambert and the GGX microfacet BRDF.
//!
//! GGX (Walter et al. 2007), with α used **as given** (a "roughness" r would map to α = r²; the
//! stage never does that mapping itself):
//!
//! ```text
//! D(h)  = α² / (π cos⁴θh (α² + tan²θh)²)
//! G     = G1(l)·G1(v),   G1(ω) = 2 / (1 + √(1 + α² tan²θω))      (separable Smith)
//! F     = f0 + (1 − f0)(1 − l·h)⁵                                  (Schlick)
//! f     = specular · F·G·D / (4 |n·l| |n·v|) + albedo/π
//! ```
//!
//! f0 = 1 makes F = 1 (an ideal rough conductor tinted by `specular`). All functions return 0
//! for directions below the surface.

use std::f32::consts::PI;

use glam::Vec3;

/// GGX normal distribution for `cos θh = n·h`.
#[inline]
pub fn ggx_d(alpha: f32, cos_h: f32) -> f32 {
    if cos_h <= 0.0 {
        return 0.0;
    }
    let a2 = alpha * alpha;
    let c2 = cos_h * cos_h;
    let tan2 = (1.0 - c2).max(0.0) / c2;
    let denom = PI * c2 * c2 * (a2 + tan2) * (a2 + tan2);
    a2 / denom
}

/// Smith masking for one direction with `cos θ = n·ω`.
#[inline]
pub fn smith_g1(alpha: f32, cos: f32) -> f32 {
    if cos <= 0.0 {
        return 0.0;
    }
    let c2 = cos * cos;
    let tan2 = (1.0 - c2).max(0.0) / c2;
    2.0 / (1.0 + (1.0 + alpha * alpha * tan2).sqrt())
}

/// Schlick's Fresnel for `cos = l·h`.
#[inline]
pub fn schlick(f0: f32, cos: f32) -> f32 {
    let m = (1.0 - cos.clamp(0.0, 1.0)).powi(5);
    f0 + (1.0 - f0) * m
}

/// The specular GGX term `F·G·D / (4 |n·l| |n·v|)` (scalar; callers tint it).
#[inline]
pub fn ggx_specular(alpha: f32, f0: f32, n: Vec3, l: Vec3, v: Vec3) -> f32 {
    let (nl, nv) = (n.dot(l), n.dot(v));
    if nl <= 0.0 || nv <= 0.0 {
        return 0.0;
    }
    let h = (l + v).normalize_or_zero();
    if h == Vec3::ZERO {
        return 0.0;
    }
    let f = schlick(f0, l.dot(h));
    let g = smith_g1(alpha, nl) * smith_g1(alpha, nv);
    let d = ggx_d(alpha, n.dot(h));
    f * g * d / (4.0 * nl * nv)
}

/// The full scene-file GGX material `specular · F·G·D / (4 |n·l| |n·v|) + albedo/π`.
#[inline]
pub fn ggx_brdf(alpha: f32, f0: f32, specular: Vec3, albedo: Vec3, n: Vec3, l: Vec3, v: Vec3) -> Vec3 {
    if n.dot(l) <= 0.0 || n.dot(v) <= 0.0 {
        return Vec3::ZERO;
    }
    specular * ggx_specular(alpha, f0, n, l, v) + albedo / PI
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(theta: f32, phi: f32) -> Vec3 {
        Vec3::new(theta.sin() * phi.cos(), theta.sin() * phi.sin(), theta.cos())
    }

    #[test]
    fn ggx_is_reciprocal() {
        let n = Vec3::Z;
        for (a, b) in [((0.3, 0.1), (1.1, 2.0)), ((0.9, -1.0), (0.2, 0.5)), ((1.3, 0.0), (1.2, 3.0))] {
            let (l, v) = (dir(a.0, a.1), dir(b.0, b.1));
            for alpha in [0.05, 0.3, 0.8] {
                let f1 = ggx_brdf(alpha, 0.04, Vec3::ONE, Vec3::splat(0.2), n, l, v);
                let f2 = ggx_brdf(alpha, 0.04, Vec3::ONE, Vec3::splat(0.2), n, v, l);
                assert!((f1 - f2).abs().max_element() <= 1e-5 * f1.max_element(), "{f1} vs {f2}");
            }
        }
    }

    #[test]
    fn ggx_distribution_is_normalised_and_conductor_white_furnace_is_bounded() {
        // ∫ D(h) cos θh dω_h = 1 (numerically, midpoint rule in θ).
        for alpha in [0.1f32, 0.3, 0.7] {
            let n = 20000;
            let mut s = 0.0f64;
            for i in 0..n {
                let t = (i as f64 + 0.5) / n as f64 * std::f64::consts::FRAC_PI_2;
                let d = ggx_d(alpha, t.cos() as f32) as f64;
                s += d * t.cos() * t.sin() * 2.0 * std::f64::consts::PI * std::f64::consts::FRAC_PI_2 / n as f64;
            }
            assert!((s - 1.0).abs() < 2e-3, "alpha {alpha}: {s}");
        }
        // An f0 = 1 conductor reflects at most all the light (directional albedo ≤ 1; the
        // separable Smith G loses ~13 % at α = 0.3 through missing multiple scattering).
        let v = dir(0.5, 0.0);
        let (nt, np) = (400, 200);
        let mut albedo = 0.0f64;
        for i in 0..nt {
            for j in 0..np {
                let t = (i as f32 + 0.5) / nt as f32 * std::f32::consts::FRAC_PI_2;
                let p = (j as f32 + 0.5) / np as f32 * std::f32::consts::TAU;
                let l = dir(t, p);
                let dw = t.sin() * (std::f32::consts::FRAC_PI_2 / nt as f32) * (std::f32::consts::TAU / np as f32);
                albedo += (ggx_specular(0.3, 1.0, Vec3::Z, l, v) * l.z * dw) as f64;
            }
        }
        assert!(albedo < 1.0 && albedo > 0.8, "{albedo}");
    }
}
