//! Lat-long (equirectangular) environment maps of radiance, and their conversion to lights.
//!
//! **Convention.** Image row 0 is the top (+Y). A map-local continuous coordinate `(u, v)` in
//! [0, 1]² (u right, v down; texel `(x, y)` has its centre at `((x + ½)/W, (y + ½)/H)`) is the
//! direction
//!
//! ```text
//! θ = π·v  (polar angle from +Y),  φ = 2π·(u − ½)
//! d = (sin θ · sin φ,  cos θ,  −sin θ · cos φ)
//! ```
//!
//! so the image centre looks along −Z, u = ¾ is +X and u = ¼ is −X (the map seen from inside,
//! not mirrored). **Rotation** by `rotation_deg` = a turns the environment by `R_y(a)` (right
//! handed about +Y): world radiance is `L(d) = scale · L_map(R_y(−a)·d)`.
//!
//! **Solid angles.** Texel row `y` covers θ ∈ [πy/H, π(y+1)/H], so each texel subtends
//! `Δω = (2π/W)(cos θ₀ − cos θ₁)` (∝ sin θ), which sums to exactly 4π.
//!
//! **Lights.** [`EnvMap::to_directional_lights`] cuts the map into a `rows × cols` grid (the
//! paper's code uses 16×32) and makes one directional light per cell, at the cell's centre
//! direction, with irradiance `Σ_texels L·Δω` (the cell's mean radiance times its solid angle).
//! [`EnvMap::ground_truth_lights`] gives a much finer, adaptive set for ground truth: starting from
//! the whole map as one cell it repeatedly halves the cell with the largest (luminous power × angular size)
//! until it has the requested number of lights, down to single texels, and places each light at
//! its cell's luminance-weighted mean direction. Both conserve energy exactly: every texel's
//! `L·Δω` goes to exactly one light.
//!
//! **Clamping policy for very bright suns.** None by default: the built-in maps have texels up to
//! ~15000, and since the light set is a deterministic partition (not Monte Carlo samples) a sun
//! gives no fireflies; it ends up in a few texel-sized cells, i.e. a hard, correctly bright
//! shadow-casting light. Callers that want a tamer map (at the cost of changing the ground truth)
//! can use [`EnvMap::clamped`]. Negative texels (lossy-compression ringing) are clamped to 0 on
//! load; non-finite texels are an error.

use std::collections::BinaryHeap;
use std::path::Path;

use glam::{DVec3, Quat, Vec2, Vec3};
use rh_core::RgbImage;

use crate::{DirectionalLight, LightError, Result};

/// A lat-long environment map with a rotation about +Y and a radiance scale. The image is shared
/// between clones (a turned copy of a map, as a turntable or a viewer makes one per frame, copies
/// no pixels).
#[derive(Clone, Debug)]
pub struct EnvMap {
    image: std::sync::Arc<RgbImage>,
    rotation_deg: f32,
    scale: f32,
    rot: Quat,
}

/// Solid angle of one cell in row `row` of a `rows × cols` lat-long grid (all cells in a row are
/// equal). Sums to 4π over the grid.
pub fn lat_long_solid_angle(row: u32, rows: u32, cols: u32) -> f32 {
    let pi = std::f64::consts::PI;
    let t0 = pi * row as f64 / rows as f64;
    let t1 = pi * (row + 1) as f64 / rows as f64;
    (2.0 * pi / cols as f64 * (t0.cos() - t1.cos())) as f32
}

/// Map-local direction of continuous coordinates `(u, v)` (see the module doc).
pub fn uv_to_direction(uv: Vec2) -> Vec3 {
    let theta = std::f32::consts::PI * uv.y;
    let phi = std::f32::consts::TAU * (uv.x - 0.5);
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    Vec3::new(st * sp, ct, -st * cp)
}

/// Map-local `(u, v)` of a unit direction (inverse of [`uv_to_direction`]).
pub fn direction_to_uv(d: Vec3) -> Vec2 {
    let theta = d.y.clamp(-1.0, 1.0).acos();
    let phi = d.x.atan2(-d.z);
    Vec2::new(phi / std::f32::consts::TAU + 0.5, theta / std::f32::consts::PI)
}

/// Reads a map through `rh_core::io::read_rgb` (which also takes the `#?RGBE` signature).
fn read_map(path: &Path) -> Result<RgbImage> {
    Ok(rh_core::io::read_rgb(path)?)
}

fn luminance(c: DVec3) -> f64 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

impl EnvMap {
    /// The default number of lights of [`EnvMap::ground_truth_lights`] used for ground truth.
    pub const GROUND_TRUTH_LIGHTS: usize = 1024;

    /// Loads a `.hdr` or `.exr` lat-long map (linear radiance).
    pub fn load(path: &Path) -> Result<EnvMap> {
        let img = read_map(path)?;
        EnvMap::from_image(img).map_err(|e| match e {
            LightError::Invalid { what, .. } => LightError::Format { path: path.into(), what },
            e => e,
        })
    }

    /// Wraps a lat-long image (see [`EnvMap::load`] for the checks).
    pub fn from_image(mut image: RgbImage) -> Result<EnvMap> {
        if image.width < 2 || image.height < 1 {
            return Err(LightError::invalid(
                "envmap",
                format!("{}×{} is too small for a lat-long map", image.width, image.height),
            ));
        }
        if let Some(i) = image.first_non_finite() {
            let (x, y) = (i as u32 % image.width, i as u32 / image.width);
            return Err(LightError::invalid("envmap", format!("texel ({x}, {y}) is not finite")));
        }
        for p in &mut image.data {
            *p = p.max(Vec3::ZERO);
        }
        Ok(EnvMap { image: std::sync::Arc::new(image), rotation_deg: 0.0, scale: 1.0, rot: Quat::IDENTITY })
    }

    /// A map of constant radiance.
    pub fn constant(radiance: Vec3, width: u32, height: u32) -> Result<EnvMap> {
        EnvMap::from_image(RgbImage::filled(width, height, radiance))
    }

    /// The same map turned by `deg` degrees about +Y (replacing any previous rotation).
    pub fn with_rotation_deg(mut self, deg: f32) -> Result<EnvMap> {
        if !deg.is_finite() {
            return Err(LightError::invalid("env.rotation_deg", format!("{deg} is not finite")));
        }
        self.rotation_deg = deg;
        self.rot = Quat::from_rotation_y(deg.to_radians());
        Ok(self)
    }

    /// The same map with radiance multiplied by `scale` (replacing any previous scale).
    pub fn with_scale(mut self, scale: f32) -> Result<EnvMap> {
        if !(scale.is_finite() && scale >= 0.0) {
            return Err(LightError::invalid("env.scale", format!("{scale} is not a non-negative number")));
        }
        self.scale = scale;
        Ok(self)
    }

    /// The map with every texel clamped to at most `max_radiance` per channel (see the module
    /// doc: this changes the ground truth and is off unless a caller asks).
    pub fn clamped(&self, max_radiance: f32) -> EnvMap {
        let mut out = self.clone();
        for p in &mut std::sync::Arc::make_mut(&mut out.image).data {
            *p = p.min(Vec3::splat(max_radiance));
        }
        out
    }

    pub fn image(&self) -> &RgbImage {
        &self.image
    }
    pub fn rotation_deg(&self) -> f32 {
        self.rotation_deg
    }
    pub fn scale(&self) -> f32 {
        self.scale
    }

    /// World direction of map-local `(u, v)`, including the rotation.
    pub fn world_direction(&self, uv: Vec2) -> Vec3 {
        self.rot * uv_to_direction(uv)
    }

    /// Radiance arriving from world direction `dir` (unit): bilinear lookup, wrapping in u and
    /// clamped in v, times the scale.
    pub fn radiance(&self, dir: Vec3) -> Vec3 {
        let uv = direction_to_uv(self.rot.inverse() * dir);
        let (w, h) = (self.image.width, self.image.height);
        let x = uv.x * w as f32 - 0.5;
        let y = (uv.y * h as f32 - 0.5).clamp(0.0, (h - 1) as f32);
        let x0f = x.floor();
        let fx = x - x0f;
        let x0 = (x0f as i64).rem_euclid(w as i64) as u32;
        let x1 = (x0 + 1) % w;
        let y0 = y.floor() as u32;
        let y1 = (y0 + 1).min(h - 1);
        let fy = y - y0 as f32;
        let top = self.image.get(x0, y0) * (1.0 - fx) + self.image.get(x1, y0) * fx;
        let bottom = self.image.get(x0, y1) * (1.0 - fx) + self.image.get(x1, y1) * fx;
        (top * (1.0 - fy) + bottom * fy) * self.scale
    }

    /// Irradiance on a surface with unit normal `n` (no occlusion), summed over all texels.
    pub fn irradiance(&self, n: Vec3) -> Vec3 {
        let (w, h) = (self.image.width, self.image.height);
        let mut e = DVec3::ZERO;
        for y in 0..h {
            let dw = lat_long_solid_angle(y, h, w) as f64;
            for x in 0..w {
                let d = self.world_direction(Vec2::new((x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32));
                let c = n.dot(d).max(0.0) as f64;
                e += self.image.get(x, y).as_dvec3() * (dw * c);
            }
        }
        (e * self.scale as f64).as_vec3()
    }

    /// One directional light per cell of a `rows × cols` grid (see the module doc); cells of
    /// zero radiance give zero-irradiance lights, so the list always has `rows·cols` entries in
    /// row-major order.
    pub fn to_directional_lights(&self, rows: u32, cols: u32) -> Result<Vec<DirectionalLight>> {
        let (w, h) = (self.image.width, self.image.height);
        if rows == 0 || cols == 0 || rows > h || cols > w {
            return Err(LightError::invalid(
                "envmap lights",
                format!("a {rows}×{cols} grid does not fit a {w}×{h} map"),
            ));
        }
        // Only the power table: the directions' table costs a direction (trigonometry) per texel,
        // most of the time of a frame's lights otherwise.
        let sums = Sums::new(&self.image, false);
        let mut out = Vec::with_capacity((rows * cols) as usize);
        for r in 0..rows {
            let (y0, y1) = (r * h / rows, (r + 1) * h / rows);
            for c in 0..cols {
                let (x0, x1) = (c * w / cols, (c + 1) * w / cols);
                let uv = Vec2::new((x0 + x1) as f32 * 0.5 / w as f32, (y0 + y1) as f32 * 0.5 / h as f32);
                let power = sums.power(x0, x1, y0, y1);
                out.push(DirectionalLight {
                    direction: self.world_direction(uv).normalize(),
                    irradiance: (power * self.scale as f64).as_vec3(),
                });
            }
        }
        Ok(out)
    }

    /// The adaptive ground-truth light set of at most `count` lights (see the module doc);
    /// cells with no radiance are dropped.
    pub fn ground_truth_lights(&self, count: usize) -> Vec<DirectionalLight> {
        let (w, h) = (self.image.width, self.image.height);
        let sums = Sums::new(&self.image, true);
        let cell = |x0: u32, x1: u32, y0: u32, y1: u32| -> Cell {
            let power = sums.power(x0, x1, y0, y1);
            let pi = std::f64::consts::PI;
            let dtheta = pi * (y1 - y0) as f64 / h as f64;
            let max_sin = if y0 * 2 < h && y1 * 2 > h {
                1.0
            } else {
                (pi * y0 as f64 / h as f64).sin().max((pi * y1 as f64 / h as f64).sin())
            };
            let dphi = 2.0 * pi * (x1 - x0) as f64 / w as f64 * max_sin;
            let priority = luminance(power) * dtheta.max(dphi);
            Cell { priority, x0, x1, y0, y1, split_rows: dtheta >= dphi }
        };
        let mut heap = BinaryHeap::new();
        heap.push(cell(0, w, 0, h));
        let mut done = Vec::new();
        while heap.len() + done.len() < count {
            let Some(c) = heap.pop() else { break };
            let (rows_ok, cols_ok) = (c.y1 - c.y0 >= 2, c.x1 - c.x0 >= 2);
            if !rows_ok && !cols_ok || c.priority <= 0.0 {
                done.push(c);
                continue;
            }
            if (c.split_rows && rows_ok) || !cols_ok {
                let m = (c.y0 + c.y1) / 2;
                heap.push(cell(c.x0, c.x1, c.y0, m));
                heap.push(cell(c.x0, c.x1, m, c.y1));
            } else {
                let m = (c.x0 + c.x1) / 2;
                heap.push(cell(c.x0, m, c.y0, c.y1));
                heap.push(cell(m, c.x1, c.y0, c.y1));
            }
        }
        let mut cells: Vec<Cell> = heap.into_vec();
        cells.extend(done);
        // A deterministic order (the heap's internal order is deterministic too, but sorting
        // makes the list independent of how it was produced).
        cells.sort_by_key(|c| (c.y0, c.x0, c.y1, c.x1));
        cells
            .into_iter()
            .filter_map(|c| {
                let power = sums.power(c.x0, c.x1, c.y0, c.y1);
                if power.max_element() <= 0.0 {
                    return None;
                }
                let mean_dir = sums.direction(c.x0, c.x1, c.y0, c.y1);
                let local = if mean_dir.length() > 1e-9 * luminance(power).max(1e-30) {
                    mean_dir.normalize().as_vec3()
                } else {
                    uv_to_direction(Vec2::new(
                        (c.x0 + c.x1) as f32 * 0.5 / w as f32,
                        (c.y0 + c.y1) as f32 * 0.5 / h as f32,
                    ))
                };
                Some(DirectionalLight {
                    direction: (self.rot * local).normalize(),
                    irradiance: (power * self.scale as f64).as_vec3(),
                })
            })
            .collect()
    }
}

#[derive(Clone, Copy, Debug)]
struct Cell {
    priority: f64,
    x0: u32,
    x1: u32,
    y0: u32,
    y1: u32,
    split_rows: bool,
}

impl PartialEq for Cell {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == std::cmp::Ordering::Equal
    }
}
impl Eq for Cell {}
impl PartialOrd for Cell {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Cell {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.priority
            .total_cmp(&o.priority)
            .then_with(|| (o.y0, o.x0, o.y1, o.x1).cmp(&(self.y0, self.x0, self.y1, self.x1)))
    }
}

/// Summed-area tables of `L·Δω` (RGB) and, when asked for, `lum(L)·Δω·d` (map-local
/// directions), in f64.
struct Sums {
    w: usize,
    power: Vec<DVec3>,
    dir: Vec<DVec3>,
}

impl Sums {
    fn new(img: &RgbImage, with_directions: bool) -> Sums {
        let (w, h) = (img.width as usize, img.height as usize);
        let mut power = vec![DVec3::ZERO; (w + 1) * (h + 1)];
        let mut dir = vec![DVec3::ZERO; if with_directions { (w + 1) * (h + 1) } else { 0 }];
        for y in 0..h {
            let dw = lat_long_solid_angle(y as u32, h as u32, w as u32) as f64;
            let (mut rp, mut rd) = (DVec3::ZERO, DVec3::ZERO);
            for x in 0..w {
                let l = img.data[y * w + x].as_dvec3() * dw;
                rp += l;
                power[(y + 1) * (w + 1) + x + 1] = power[y * (w + 1) + x + 1] + rp;
                if with_directions {
                    let d = uv_to_direction(Vec2::new((x as f32 + 0.5) / w as f32, (y as f32 + 0.5) / h as f32));
                    rd += d.as_dvec3() * luminance(l);
                    dir[(y + 1) * (w + 1) + x + 1] = dir[y * (w + 1) + x + 1] + rd;
                }
            }
        }
        Sums { w, power, dir }
    }
    fn rect(&self, t: &[DVec3], x0: u32, x1: u32, y0: u32, y1: u32) -> DVec3 {
        let s = self.w + 1;
        let (x0, x1, y0, y1) = (x0 as usize, x1 as usize, y0 as usize, y1 as usize);
        t[y1 * s + x1] - t[y0 * s + x1] - t[y1 * s + x0] + t[y0 * s + x0]
    }
    fn power(&self, x0: u32, x1: u32, y0: u32, y1: u32) -> DVec3 {
        self.rect(&self.power, x0, x1, y0, y1).max(DVec3::ZERO)
    }
    fn direction(&self, x0: u32, x1: u32, y0: u32, y1: u32) -> DVec3 {
        self.rect(&self.dir, x0, x1, y0, y1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f32::consts::PI;

    fn asset(name: &str) -> std::path::PathBuf {
        rh_core::assets::require("envmaps").unwrap().join(name)
    }

    #[test]
    fn solid_angles_sum_to_four_pi() {
        for (rows, cols) in [(16, 32), (7, 5), (256, 512)] {
            let s: f64 = (0..rows).map(|r| lat_long_solid_angle(r, rows, cols) as f64 * cols as f64).sum();
            assert!((s - 4.0 * std::f64::consts::PI).abs() < 1e-4, "{rows}×{cols}: {s}");
        }
        let one = EnvMap::constant(Vec3::ONE, 64, 32).unwrap();
        let total: Vec3 = one.to_directional_lights(16, 32).unwrap().iter().map(|l| l.irradiance).sum();
        assert!((total - Vec3::splat(4.0 * PI)).abs().max_element() < 1e-3, "{total}");
    }

    #[test]
    fn constant_map_gives_pi_l_on_any_normal() {
        let l = Vec3::new(0.5, 1.0, 2.0);
        let env = EnvMap::constant(l, 128, 64).unwrap().with_rotation_deg(33.0).unwrap();
        let lights16 = env.to_directional_lights(16, 32).unwrap();
        let gt = env.ground_truth_lights(1024);
        for n in [Vec3::Y, -Vec3::Y, Vec3::X, Vec3::new(0.3, -0.5, 0.8).normalize()] {
            let exact = env.irradiance(n);
            assert!((exact / (PI * l) - Vec3::ONE).abs().max_element() < 2e-3, "{n}: {exact}");
            for (lights, tol) in [(&lights16, 0.02), (&gt, 0.02)] {
                let e: Vec3 = lights.iter().map(|d| d.irradiance * n.dot(d.direction).max(0.0)).sum();
                assert!((e / (PI * l) - Vec3::ONE).abs().max_element() < tol, "{n}: {e}");
            }
        }
    }

    #[test]
    fn direction_and_uv_are_inverse_and_follow_the_convention() {
        assert!((uv_to_direction(Vec2::new(0.5, 0.5)) - -Vec3::Z).length() < 1e-6);
        assert!((uv_to_direction(Vec2::new(0.75, 0.5)) - Vec3::X).length() < 1e-6);
        assert!((uv_to_direction(Vec2::new(0.3, 0.0)) - Vec3::Y).length() < 1e-6);
        for uv in [Vec2::new(0.1, 0.2), Vec2::new(0.9, 0.7), Vec2::new(0.5, 0.99)] {
            assert!((direction_to_uv(uv_to_direction(uv)) - uv).length() < 1e-5);
        }
    }

    #[test]
    fn rotation_round_trips_and_turns_the_map_about_y() {
        let env = EnvMap::load(&asset("studio.hdr")).unwrap();
        let rotated = env.clone().with_rotation_deg(90.0).unwrap();
        let back = rotated.clone().with_rotation_deg(0.0).unwrap();
        let q = Quat::from_rotation_y(90f32.to_radians());
        for d in [Vec3::new(0.2, 0.5, -0.8), Vec3::new(-0.9, -0.1, 0.3), Vec3::new(0.0, 0.1, 1.0)] {
            let d = d.normalize();
            let a = env.radiance(d);
            let b = rotated.radiance(q * d);
            assert!((a - b).abs().max_element() <= 1e-4 * a.max_element().max(1.0), "{a} vs {b}");
            assert_eq!(back.radiance(d), a);
        }
        // Lights rotate with the map and keep their power.
        let l0 = env.to_directional_lights(16, 32).unwrap();
        let l1 = rotated.to_directional_lights(16, 32).unwrap();
        for (a, b) in l0.iter().zip(&l1) {
            assert!((q * a.direction - b.direction).length() < 1e-5);
            assert_eq!(a.irradiance, b.irradiance);
        }
    }

    #[test]
    fn light_sets_conserve_energy_and_find_the_sun() {
        let env = EnvMap::load(&asset("sunset.hdr")).unwrap().with_scale(0.5).unwrap();
        let img = env.image();
        let mut total = DVec3::ZERO;
        let (mut brightest, mut at) = (0.0f32, (0, 0));
        for y in 0..img.height {
            for x in 0..img.width {
                total += img.get(x, y).as_dvec3() * lat_long_solid_angle(y, img.height, img.width) as f64 * 0.5;
                if img.get(x, y).max_element() > brightest {
                    (brightest, at) = (img.get(x, y).max_element(), (x, y));
                }
            }
        }
        let sum = |l: &[DirectionalLight]| l.iter().map(|d| d.irradiance.as_dvec3()).sum::<DVec3>();
        let coarse = env.to_directional_lights(16, 32).unwrap();
        let gt = env.ground_truth_lights(1024);
        assert!(gt.len() <= 1024 && gt.len() > 900, "{}", gt.len());
        assert_eq!(env.ground_truth_lights(10).len(), 10);
        for s in [sum(&coarse), sum(&gt)] {
            assert!(((s - total).abs() / total).max_element() < 1e-4, "{s} vs {total}");
        }
        // The brightest light of the fine set points at the brightest texel.
        let sun = env.world_direction(Vec2::new(
            (at.0 as f32 + 0.5) / img.width as f32,
            (at.1 as f32 + 0.5) / img.height as f32,
        ));
        let best = gt.iter().max_by(|a, b| a.irradiance.max_element().total_cmp(&b.irradiance.max_element())).unwrap();
        assert!(best.direction.dot(sun) > 0.999, "{} vs {sun}", best.direction);
        // Clamping lowers the peak.
        assert!(env.clamped(10.0).image().data.iter().all(|p| p.max_element() <= 10.0));
    }

    #[test]
    fn bad_files_give_errors_naming_them() {
        let dir = std::env::temp_dir().join(format!("rh-light-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("broken.hdr");
        std::fs::write(&p, b"#?RADIANCE\nnot really").unwrap();
        let e = EnvMap::load(&p).unwrap_err().to_string();
        assert!(e.contains("broken.hdr"), "{e}");
        let rgbe = dir.join("truncated.hdr");
        let good = std::fs::read(asset("studio.hdr")).unwrap();
        std::fs::write(&rgbe, &good[..good.len() / 3]).unwrap();
        let e = EnvMap::load(&rgbe).unwrap_err().to_string();
        assert!(e.contains("truncated.hdr"), "{e}");
        let e = EnvMap::load(&dir.join("missing.exr")).unwrap_err().to_string();
        assert!(e.contains("missing.exr"), "{e}");
        assert!(EnvMap::load(&dir.join("map.jpg")).is_err());
        let mut img = RgbImage::new(8, 4);
        img.data[5] = Vec3::new(f32::NAN, 0.0, 0.0);
        assert!(EnvMap::from_image(img).unwrap_err().to_string().contains("(5, 0)"));
        assert!(EnvMap::constant(Vec3::ONE, 8, 4).unwrap().with_scale(-1.0).is_err());
        assert!(EnvMap::constant(Vec3::ONE, 8, 4).unwrap().to_directional_lights(16, 32).is_err());
        std::fs::remove_dir_all(dir).ok();
    }
}
