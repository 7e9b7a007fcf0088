//! Pinhole cameras in the OpenCV convention.
//!
//! `x_cam = R·x_world + t` (world-to-camera), camera x right, y down, z forward; a pixel
//! `(u, v)` (continuous, pixel centres at integer + 0.5, (0, 0) the top-left corner of the top-left
//! pixel) is `K · x_cam / z`.

use glam::{Mat3, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::{CoreError, Ray, Result};

/// The largest image side a camera may have, in pixels.
pub const MAX_IMAGE_SIDE: u32 = 8192;
/// The largest image a camera may have, in pixels (4096²: 64 MiB of linear RGB `f32`, hours of
/// light-stage rendering on a CPU). Sizes come from scene and calibration files, so they are
/// checked before anything is allocated.
pub const MAX_IMAGE_PIXELS: u64 = 4096 * 4096;

/// Checks an image size against [`MAX_IMAGE_SIDE`] and [`MAX_IMAGE_PIXELS`].
pub fn check_image_size(width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(CoreError::invalid("camera.width/height", "image size must be positive"));
    }
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE || width as u64 * height as u64 > MAX_IMAGE_PIXELS {
        return Err(CoreError::invalid(
            "camera.width/height",
            format!("{width}×{height} exceeds the limit ({MAX_IMAGE_SIDE} per side, {MAX_IMAGE_PIXELS} pixels)"),
        ));
    }
    Ok(())
}

/// A pinhole camera: intrinsics, world-to-camera rotation and translation, image size in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Focal lengths in pixels.
    pub fx: f32,
    pub fy: f32,
    /// Principal point in pixels.
    pub cx: f32,
    pub cy: f32,
    /// World-to-camera rotation `R` (rows are the camera axes in world coordinates).
    pub rotation: Mat3,
    /// World-to-camera translation `t`.
    pub translation: Vec3,
    pub width: u32,
    pub height: u32,
}

impl Camera {
    /// A camera at `origin` looking at `target`; `up` is the world direction that appears up in
    /// the image (so camera y, which points down, is close to `-up`). `fov_x_deg` is the full
    /// horizontal field of view; pixels are square and the principal point is the image centre.
    pub fn look_at(origin: Vec3, target: Vec3, up: Vec3, fov_x_deg: f32, width: u32, height: u32) -> Result<Self> {
        let forward = target - origin;
        if forward.length() <= 1e-9 || !forward.is_finite() {
            return Err(CoreError::invalid("camera", "origin and target must be finite and distinct"));
        }
        if !(0.0..180.0).contains(&fov_x_deg) || fov_x_deg == 0.0 {
            return Err(CoreError::invalid("camera.fov_x_deg", format!("{fov_x_deg} is not in (0, 180)")));
        }
        check_image_size(width, height)?;
        let z = forward.normalize();
        let x = z.cross(up);
        if x.length() < 1e-6 {
            return Err(CoreError::invalid("camera.up", "up is parallel to the viewing direction"));
        }
        let x = x.normalize();
        let y = z.cross(x);
        let rotation = Mat3::from_cols(x, y, z).transpose();
        let f = 0.5 * width as f32 / (0.5 * fov_x_deg.to_radians()).tan();
        Ok(Camera {
            fx: f,
            fy: f,
            cx: 0.5 * width as f32,
            cy: 0.5 * height as f32,
            rotation,
            translation: -(rotation * origin),
            width,
            height,
        })
    }

    /// Builds a camera from a row-major 3×3 `K` and a row-major 3×4 (or 4×4) world-to-camera
    /// matrix, as stored in calibration files.
    pub fn from_k_rt(k: [[f32; 3]; 3], world_to_camera: &[[f32; 4]], width: u32, height: u32) -> Result<Self> {
        if world_to_camera.len() != 3 && world_to_camera.len() != 4 {
            return Err(CoreError::invalid("world_to_camera", "expected 3 or 4 rows of 4 numbers"));
        }
        if k[0][1] != 0.0 || k[1][0] != 0.0 || k[2] != [0.0, 0.0, 1.0] {
            return Err(CoreError::invalid("K", "expected [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew)"));
        }
        let r = Mat3::from_cols_array_2d(&[
            [world_to_camera[0][0], world_to_camera[1][0], world_to_camera[2][0]],
            [world_to_camera[0][1], world_to_camera[1][1], world_to_camera[2][1]],
            [world_to_camera[0][2], world_to_camera[1][2], world_to_camera[2][2]],
        ]);
        let ortho = (r * r.transpose() - Mat3::IDENTITY).to_cols_array().iter().map(|v| v.abs()).fold(0.0, f32::max);
        if ortho > 1e-3 || (r.determinant() - 1.0).abs() > 1e-3 {
            return Err(CoreError::invalid("world_to_camera", "rotation part is not a proper rotation"));
        }
        let t = Vec3::new(world_to_camera[0][3], world_to_camera[1][3], world_to_camera[2][3]);
        check_image_size(width, height)?;
        if !(k[0][0].is_finite() && k[1][1].is_finite() && k[0][0] > 0.0 && k[1][1] > 0.0) {
            return Err(CoreError::invalid("K", "focal lengths must be finite and positive"));
        }
        if !(k[0][2].is_finite() && k[1][2].is_finite() && t.is_finite()) {
            return Err(CoreError::invalid("K", "principal point and translation must be finite"));
        }
        Ok(Camera { fx: k[0][0], fy: k[1][1], cx: k[0][2], cy: k[1][2], rotation: r, translation: t, width, height })
    }

    /// Row-major `K`.
    pub fn k(&self) -> [[f32; 3]; 3] {
        [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]]
    }

    /// Row-major 3×4 world-to-camera `[R|t]`.
    pub fn world_to_camera(&self) -> [[f32; 4]; 3] {
        let r = self.rotation.transpose(); // columns of the transpose are rows of R
        let (a, b, c) = (r.x_axis, r.y_axis, r.z_axis);
        let t = self.translation;
        [[a.x, a.y, a.z, t.x], [b.x, b.y, b.z, t.y], [c.x, c.y, c.z, t.z]]
    }

    /// Camera centre in world coordinates.
    pub fn origin(&self) -> Vec3 {
        -(self.rotation.transpose() * self.translation)
    }

    /// World point to camera coordinates.
    pub fn to_camera(&self, p: Vec3) -> Vec3 {
        self.rotation * p + self.translation
    }

    /// Projects a world point to continuous pixel coordinates; `None` behind the camera.
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        let c = self.to_camera(p);
        (c.z > 1e-9).then(|| Vec2::new(self.fx * c.x / c.z + self.cx, self.fy * c.y / c.z + self.cy))
    }

    /// The unit-direction ray through continuous pixel coordinates `(u, v)`.
    pub fn ray(&self, u: f32, v: f32) -> Ray {
        let d_cam = Vec3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0);
        Ray::new(self.origin(), (self.rotation.transpose() * d_cam).normalize())
    }

    /// Number of pixels.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// A look-at camera placement: what [`Camera::look_at`] takes, apart from the image size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Framing {
    pub origin: Vec3,
    pub target: Vec3,
    pub up: Vec3,
    /// Full horizontal field of view, degrees.
    pub fov_x_deg: f32,
}

impl Framing {
    /// Frames `points` from `direction` (unit vector from the subject toward the camera) at
    /// `distance` metres from their bounding-box centre: the camera is re-aimed at the centre of
    /// the points' angular extent (three passes), then the field of view is the narrowest whose
    /// image (`aspect` = width / height) holds every point with `margin` (a fraction of the
    /// half-extent, e.g. 0.08) to spare on the tighter axis. Errors if a point lies within 1 cm
    /// of the camera plane or behind it, or if the field of view would reach 170°.
    pub fn fit(direction: Vec3, distance: f32, up: Vec3, points: &[Vec3], margin: f32, aspect: f32) -> Result<Framing> {
        if points.is_empty() || !points.iter().all(|p| p.is_finite()) {
            return Err(CoreError::invalid("framing", "needs at least one finite point"));
        }
        if !(direction.is_finite() && direction.length() > 1e-6 && distance.is_finite() && distance > 0.0) {
            return Err(CoreError::invalid("framing", "direction and distance must be finite and non-zero"));
        }
        if !(margin.is_finite() && (0.0..1.0).contains(&margin) && aspect.is_finite() && aspect > 0.0) {
            return Err(CoreError::invalid("framing", "margin must be in [0, 1) and aspect positive"));
        }
        let (lo, hi) = points
            .iter()
            .fold((Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        let centre = 0.5 * (lo + hi);
        let origin = centre + distance * direction.normalize();
        let mut target = centre;
        let mut half = (0.0f32, 0.0f32);
        for pass in 0..4 {
            let z = (target - origin).normalize();
            let x = z.cross(up);
            if x.length() < 1e-6 {
                return Err(CoreError::invalid("framing", "up is parallel to the viewing direction"));
            }
            let x = x.normalize();
            let y = z.cross(x);
            let (mut tx, mut ty) = ((f32::INFINITY, f32::NEG_INFINITY), (f32::INFINITY, f32::NEG_INFINITY));
            for p in points {
                let d = *p - origin;
                let depth = d.dot(z);
                if depth < 0.01 {
                    return Err(CoreError::invalid("framing", "a point lies behind or at the camera"));
                }
                let (u, v) = (d.dot(x) / depth, d.dot(y) / depth);
                tx = (tx.0.min(u), tx.1.max(u));
                ty = (ty.0.min(v), ty.1.max(v));
            }
            half = (0.5 * (tx.1 - tx.0), 0.5 * (ty.1 - ty.0));
            if pass == 3 {
                break;
            }
            // Re-aim at the centre of the angular extent (a unit-depth point on that ray).
            let (cu, cv) = (0.5 * (tx.0 + tx.1), 0.5 * (ty.0 + ty.1));
            target = origin + (z + cu * x + cv * y).normalize() * (centre - origin).length();
        }
        let tan_x = half.0.max(half.1 * aspect) * (1.0 + margin);
        let fov_x_deg = 2.0 * tan_x.atan().to_degrees();
        if !(fov_x_deg > 0.0 && fov_x_deg < 170.0) {
            return Err(CoreError::invalid("framing", format!("field of view {fov_x_deg}° is not in (0, 170)")));
        }
        Ok(Framing { origin, target, up, fov_x_deg })
    }

    /// The camera of this placement at `width` × `height`.
    pub fn camera(&self, width: u32, height: u32) -> Result<Camera> {
        Camera::look_at(self.origin, self.target, self.up, self.fov_x_deg, width, height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn image_sizes_are_bounded_before_anything_is_allocated() {
        let rt = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]];
        let k = |w: u32, h: u32| [[100.0, 0.0, w as f32 / 2.0], [0.0, 100.0, h as f32 / 2.0], [0.0, 0.0, 1.0]];
        for (w, h) in [(1_000_000_000, 64), (u32::MAX, u32::MAX), (65_536, 65_536), (8192, 8192), (0, 16)] {
            let a = Camera::look_at(Vec3::Z, Vec3::ZERO, Vec3::Y, 40.0, w, h).unwrap_err().to_string();
            let b = Camera::from_k_rt(k(w, h), &rt, w, h).unwrap_err().to_string();
            assert!(a.contains("width/height") && b.contains("width/height"), "{w}×{h}: {a} / {b}");
        }
        // The limits themselves are accepted.
        assert!(Camera::look_at(Vec3::Z, Vec3::ZERO, Vec3::Y, 40.0, 4096, 4096).is_ok());
        assert!(Camera::look_at(Vec3::Z, Vec3::ZERO, Vec3::Y, 40.0, MAX_IMAGE_SIDE, 1024).is_ok());
        let mut bad_k = k(64, 64);
        bad_k[0][2] = f32::NAN;
        assert!(Camera::from_k_rt(bad_k, &rt, 64, 64).is_err());
    }

    #[test]
    fn look_at_projects_target_to_centre_and_up_to_top() {
        let cam = Camera::look_at(Vec3::new(0.3, 0.2, 2.0), Vec3::ZERO, Vec3::Y, 40.0, 64, 48).unwrap();
        let c = cam.project(Vec3::ZERO).unwrap();
        assert!((c - Vec2::new(32.0, 24.0)).length() < 1e-4);
        let up = cam.project(Vec3::new(0.0, 0.1, 0.0)).unwrap();
        assert!(up.y < c.y, "world up must appear above the centre");
        let ray = cam.ray(c.x, c.y);
        assert!((ray.dir - (-cam.origin()).normalize()).length() < 1e-5);
    }

    #[test]
    fn ray_and_project_are_inverse() {
        let cam = Camera::look_at(Vec3::new(1.0, -0.5, 3.0), Vec3::new(0.0, 0.1, 0.0), Vec3::Y, 55.0, 80, 60).unwrap();
        for (u, v) in [(0.5, 0.5), (40.0, 30.0), (79.5, 10.25)] {
            let r = cam.ray(u, v);
            let p = cam.project(r.at(2.5)).unwrap();
            assert!((p - Vec2::new(u, v)).length() < 1e-3, "{p} vs ({u}, {v})");
        }
    }

    #[test]
    fn k_rt_round_trip() {
        let cam = Camera::look_at(Vec3::new(0.0, 1.0, 2.0), Vec3::ZERO, Vec3::Y, 30.0, 32, 32).unwrap();
        let rt = cam.world_to_camera();
        let back = Camera::from_k_rt(cam.k(), &rt, 32, 32).unwrap();
        assert!((back.origin() - cam.origin()).length() < 1e-5);
        assert!(back.rotation.abs_diff_eq(cam.rotation, 1e-6));
        let bad = [[1.0, 0.0, 0.0, 0.0], [0.0, 2.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]];
        assert!(Camera::from_k_rt(cam.k(), &bad, 32, 32).is_err());
    }

    #[test]
    fn framing_holds_every_point_with_the_margin_and_fills_the_tighter_axis() {
        let mut rng = crate::rng::SplitMix64::new(7);
        let points: Vec<Vec3> = (0..200)
            .map(|_| Vec3::new(0.04 * rng.next_f32() + 0.1, 0.18 * rng.next_f32() - 0.02, 0.03 * rng.next_f32()))
            .collect();
        for (dir, aspect) in [(Vec3::Z, 1.0), (Vec3::new(0.8, 0.3, -0.5).normalize(), 1.5), (Vec3::X, 0.75)] {
            let f = Framing::fit(dir, 0.6, Vec3::Y, &points, 0.1, aspect).unwrap();
            let (w, h) = ((96.0 * aspect) as u32, 96);
            let cam = f.camera(w, h).unwrap();
            let (mut lo, mut hi) = (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY));
            for p in &points {
                let q = cam.project(*p).unwrap();
                lo = lo.min(q);
                hi = hi.max(q);
            }
            // Inside the image, centred, and the tighter axis spans 1/(1 + margin) of it.
            assert!(lo.x > 0.0 && lo.y > 0.0 && hi.x < w as f32 && hi.y < h as f32, "{lo} {hi}");
            let centre = 0.5 * (lo + hi);
            assert!((centre - Vec2::new(w as f32, h as f32) / 2.0).length() < 0.5, "{centre}");
            let fill = ((hi.x - lo.x) / w as f32).max((hi.y - lo.y) / h as f32);
            assert!((fill - 1.0 / 1.1).abs() < 0.01, "fill {fill}");
            assert!(((cam.origin() - f.origin).length()) < 1e-5);
        }
        assert!(Framing::fit(Vec3::Z, 0.01, Vec3::Y, &points, 0.1, 1.0).is_err(), "points behind the camera");
        assert!(Framing::fit(Vec3::Z, 0.6, Vec3::Y, &[], 0.1, 1.0).is_err());
        assert!(Framing::fit(Vec3::Z, 0.6, Vec3::Y, &[Vec3::NAN], 0.1, 1.0).is_err());
    }
}
