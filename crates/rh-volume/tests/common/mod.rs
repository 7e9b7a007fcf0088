//! Shared test scenes: spheres stand in for hands (closed meshes with a UV atlas).
#![allow(dead_code)]

use glam::Vec3;
use rh_core::{Camera, TriMesh};

/// Deterministic uniform numbers in [0, 1).
pub struct Lcg(pub u64);
impl Lcg {
    pub fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn vec(&mut self, n: usize) -> Vec<f32> {
        (0..n).map(|_| self.next()).collect()
    }
}

/// Two spheres side by side (a "two-hand" scene), 5 cm and 4 cm radius.
pub fn two_spheres() -> Vec<TriMesh> {
    vec![
        TriMesh::uv_sphere(Vec3::new(-0.03, 0.0, 0.0), 0.05, 24, 48),
        TriMesh::uv_sphere(Vec3::new(0.07, 0.02, 0.03), 0.04, 24, 48),
    ]
}

/// A camera 40 cm away looking at the origin.
pub fn camera(size: u32) -> Camera {
    Camera::look_at(Vec3::new(0.1, 0.15, 0.4), Vec3::new(0.02, 0.0, 0.0), Vec3::Y, 40.0, size, size).unwrap()
}
