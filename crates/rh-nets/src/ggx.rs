//! GGX microfacet shading on tensors (`docs/ARCHITECTURE.md`, "GGX baseline"), for the GGX
//! baseline.
//!
//! Walter et al. 2007 with **α used as given** (a network that predicts a perceptual roughness
//! `r` maps it to α = r² before calling these functions):
//! `D(h) = α² / (π cos⁴θh (α² + tan²θh)²)`, separable Smith `G = G1(l)·G1(v)` with
//! `G1 = 2 / (1 + √(1 + α² tan²θ))`, Schlick `F = f0 + (1 − f0)(1 − l·h)⁵`, and
//! `f = F·G·D / (4 |n·l| |n·v|) + albedo/π`. Inputs are unit vectors along dimension `dim`
//! (any broadcastable shapes); the result is the BRDF value per colour channel where `albedo` has
//! the colour channels. Where n·l ≤ 0 or n·v ≤ 0 the BRDF is 0.

use std::f64::consts::PI;

use tch::{Kind, Tensor};

fn dot(a: &Tensor, b: &Tensor, dim: i64) -> Tensor {
    (a * b).sum_dim_intlist(&[dim][..], true, a.kind())
}

/// tan²θ from cos θ (clamped away from 0).
fn tan2(cos: &Tensor) -> Tensor {
    let c2 = (cos * cos).clamp(1e-8, 1.0);
    (-&c2 + 1.0) / c2
}

/// GGX normal distribution D(h) for cos θh = n·h.
pub fn distribution(n_dot_h: &Tensor, alpha: &Tensor) -> Tensor {
    let a2 = alpha * alpha;
    let c2 = (n_dot_h * n_dot_h).clamp(1e-8, 1.0);
    let denom = (&a2 + tan2(n_dot_h)).pow_tensor_scalar(2) * (&c2 * &c2) * PI;
    (a2 / denom) * n_dot_h.gt(0.0).to_kind(n_dot_h.kind())
}

/// Smith G1 for cos θ = n·ω.
pub fn smith_g1(n_dot_w: &Tensor, alpha: &Tensor) -> Tensor {
    let g = (((alpha * alpha) * tan2(n_dot_w) + 1.0).sqrt() + 1.0).reciprocal() * 2.0;
    g * n_dot_w.gt(0.0).to_kind(n_dot_w.kind())
}

/// Schlick Fresnel for cos = l·h.
pub fn schlick(l_dot_h: &Tensor, f0: &Tensor) -> Tensor {
    let k = (-l_dot_h.clamp(0.0, 1.0) + 1.0).pow_tensor_scalar(5);
    f0 + (-f0 + 1.0) * k
}

/// The full BRDF `F·G·D / (4 |n·l| |n·v|) + albedo/π` (0 below either horizon).
pub fn brdf(n: &Tensor, l: &Tensor, v: &Tensor, alpha: &Tensor, f0: &Tensor, albedo: &Tensor, dim: i64) -> Tensor {
    let h = l + v;
    let h = &h / dot(&h, &h, dim).sqrt().clamp_min(1e-12);
    let (nl, nv, nh, lh) = (dot(n, l, dim), dot(n, v, dim), dot(n, &h, dim), dot(l, &h, dim));
    let above = (nl.gt(0.0).to_kind(nl.kind())) * (nv.gt(0.0).to_kind(nv.kind()));
    let spec = schlick(&lh, f0) * smith_g1(&nl, alpha) * smith_g1(&nv, alpha) * distribution(&nh, alpha)
        / (nl.abs() * nv.abs() * 4.0).clamp_min(1e-8);
    (spec + albedo / PI) * above
}

/// Cosine-weighted BRDF value `f · max(0, n·l)` (what multiplies irradiance).
pub fn shade(n: &Tensor, l: &Tensor, v: &Tensor, alpha: &Tensor, f0: &Tensor, albedo: &Tensor, dim: i64) -> Tensor {
    brdf(n, l, v, alpha, f0, albedo, dim) * dot(n, l, dim).clamp_min(0.0)
}

/// Kind used by tests and reference checks.
pub const REFERENCE_KIND: Kind = Kind::Double;

#[cfg(test)]
mod tests {
    use super::*;

    fn vec3(x: f64, y: f64, z: f64) -> Tensor {
        let n = (x * x + y * y + z * z).sqrt();
        Tensor::from_slice(&[x / n, y / n, z / n]).view([3, 1])
    }

    /// The formulas of the module doc written out in plain f64.
    fn reference(n: [f64; 3], l: [f64; 3], v: [f64; 3], a: f64, f0: f64, albedo: f64) -> f64 {
        let norm = |x: [f64; 3]| {
            let s = (x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt();
            [x[0] / s, x[1] / s, x[2] / s]
        };
        let (n, l, v) = (norm(n), norm(l), norm(v));
        let d = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let h = norm([l[0] + v[0], l[1] + v[1], l[2] + v[2]]);
        let (nl, nv, nh, lh) = (d(n, l), d(n, v), d(n, h), d(l, h));
        if nl <= 0.0 || nv <= 0.0 {
            return 0.0;
        }
        let t2 = |c: f64| (1.0 - c * c) / (c * c);
        let dd = a * a / (PI * nh.powi(4) * (a * a + t2(nh)).powi(2));
        let g1 = |c: f64| 2.0 / (1.0 + (1.0 + a * a * t2(c)).sqrt());
        let f = f0 + (1.0 - f0) * (1.0 - lh).powi(5);
        f * g1(nl) * g1(nv) * dd / (4.0 * nl * nv) + albedo / PI
    }

    #[test]
    fn brdf_matches_the_formula_and_is_reciprocal() {
        let cases = [
            ([0.0, 0.0, 1.0], [0.3, 0.1, 1.0], [-0.2, 0.4, 0.8], 0.3, 0.04, 0.5),
            ([0.1, 0.2, 1.0], [0.9, 0.0, 0.3], [-0.5, -0.5, 0.6], 0.05, 1.0, 0.0),
            ([0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0], 0.8, 0.028, 0.2),
            ([0.0, 0.0, 1.0], [0.5, 0.0, -0.2], [0.0, 0.3, 1.0], 0.4, 0.04, 0.5),
        ];
        for (n, l, v, a, f0, alb) in cases {
            let t = |x: [f64; 3]| vec3(x[0], x[1], x[2]);
            let s = |x: f64| Tensor::from_slice(&[x]).view([1, 1]);
            let got = brdf(&t(n), &t(l), &t(v), &s(a), &s(f0), &s(alb), 0).double_value(&[0, 0]);
            let swapped = brdf(&t(n), &t(v), &t(l), &s(a), &s(f0), &s(alb), 0).double_value(&[0, 0]);
            let want = reference(n, l, v, a, f0, alb);
            assert!((got - want).abs() < 1e-9 * (1.0 + want.abs()), "{got} vs {want}");
            assert!((got - swapped).abs() < 1e-9 * (1.0 + got.abs()), "reciprocity");
        }
    }

    #[test]
    fn distribution_is_normalised() {
        // ∫ D(h) cos θh dω = 1 over the hemisphere, for several α.
        for a in [0.1f64, 0.3, 0.7] {
            let n = 20000;
            let t = (Tensor::arange(n, (Kind::Double, tch::Device::Cpu)) + 0.5) * (PI / 2.0 / n as f64);
            let d = distribution(&t.cos(), &Tensor::from_slice(&[a]));
            let sum = (d * t.cos() * t.sin()).sum(Kind::Double).double_value(&[]) * (PI / 2.0 / n as f64) * 2.0 * PI;
            assert!((sum - 1.0).abs() < 2e-3, "alpha {a}: {sum}");
        }
    }
}
