//! Deep shadow maps (DESIGN §3): the transmittance T of every voxel from one light, by marching
//! the same frozen-opacity volume from the light.
//!
//! Rays: for a point light, a virtual pinhole camera at the light looking at the centre of the
//! boxes' bounding sphere (centred on the mean box centre), its field of view just covering that
//! sphere, `resolution²` rays; for a directional light, `resolution²` parallel rays along
//! `−direction` on a square lattice spanning the sphere's diameter. The lattice's orientation is
//! taken from the primitives (towards the first box centre off the axis), so rotating the whole
//! scene rotates the rays with it and the features are exactly equivariant. Every lattice sample of a ray splats,
//! into the 8 trilinear corner voxels of each primitive containing it, the transmittance reaching
//! the sample `1 − A` (A accumulated before it) times the trilinear weight, and the weight alone;
//! `T = Σ w (1 − A) / (Σ w + ε)`, ε = 10⁻⁴. Rays are **not** terminated early: samples behind
//! the saturation point splat `1 − A = 0` with their full weight. (With early termination, as the
//! camera rays use, a voxel on the far side of a finger only received splats from the rays that
//! missed the finger, i.e. an average over the lit rays alone: light leaked onto back faces and
//! into creases. On the hand scenes of `apps/rhands/tests/alignment.rs` this alone raised the
//! lit/shadowed agreement from 82–89 % to 87–92 % at the cpu preset.) Voxels no ray sample
//! reaches (outside every ray) get T = 0: unreached counts as shadowed. No gradients.

use glam::Vec3;
use rayon::prelude::*;
use rh_core::{Camera, Ray};
use rh_light::Light;

use crate::march::{Marcher, Scratch};
use crate::{PrimitiveGrid, Result, SlabLayout, VolumeError};

/// ε of `T = Σ w (1 − A) / (Σ w + ε)`.
pub const EPSILON: f32 = 1e-4;

/// Per-voxel transmittance from one light.
#[derive(Clone, Debug, PartialEq)]
pub struct DeepShadow {
    pub layout: SlabLayout,
    /// T per voxel in slab layout `[S][H][W]` (spatial voxel index; 0 in invalid slots).
    pub transmittance: Vec<f32>,
}

impl DeepShadow {
    /// Marches `resolution²` (point) or about `resolution²` (directional) rays from `light`.
    pub fn compute(marcher: &Marcher, light: &Light, resolution: usize) -> Result<DeepShadow> {
        let grid = marcher.grid;
        if resolution == 0 {
            return Err(VolumeError::invalid("deep shadow resolution", "must be ≥ 1"));
        }
        // A bounding sphere and a ray-lattice orientation that rotate with the primitives, so
        // that rotating the whole scene rotates the rays with it.
        let centre = grid.primitives.iter().map(|p| p.center).sum::<Vec3>() / grid.len() as f32;
        let radius =
            grid.primitives.iter().map(|p| (p.center - centre).length() + p.half_size.length()).fold(0.0, f32::max)
                + 1e-4;
        let lattice_up = |fwd: Vec3| {
            grid.primitives
                .iter()
                .map(|p| p.center - centre)
                .map(|d| d - fwd * fwd.dot(d))
                .find(|d| d.length() > 1e-3 * radius)
                .map_or_else(|| fwd.any_orthonormal_vector(), |d| d.normalize())
        };
        let rays: Box<dyn Fn(usize) -> Ray + Sync> = match light {
            Light::Point(p) => {
                let dist = (p.position - centre).length();
                if dist.is_nan() || dist <= radius * 1.01 {
                    return Err(VolumeError::invalid(
                        "light.position",
                        format!("point light at {} lies inside the primitives' bounding sphere", p.position),
                    ));
                }
                let fov = (2.0 * (radius / dist).asin().to_degrees() * 1.02).min(170.0);
                let fwd = (centre - p.position).normalize();
                let cam =
                    Camera::look_at(p.position, centre, lattice_up(fwd), fov, resolution as u32, resolution as u32)?;
                Box::new(move |i| cam.ray((i % resolution) as f32 + 0.5, (i / resolution) as f32 + 0.5))
            }
            Light::Directional(d) => {
                let toward = d.direction.normalize();
                let u = lattice_up(toward);
                let v = toward.cross(u);
                let spacing = 2.0 * radius / resolution as f32;
                let origin = centre + toward * (radius + 0.01) - (u + v) * radius;
                Box::new(move |i| {
                    let (a, b) = ((i % resolution) as f32 + 0.5, (i / resolution) as f32 + 0.5);
                    Ray::new(origin + u * (a * spacing) + v * (b * spacing), -toward)
                })
            }
        };
        let n = grid.len() * grid.s().pow(3);
        let count = resolution * resolution;
        let chunk = count.div_ceil(2 * rayon::current_num_threads().max(1)).max(1);
        let starts: Vec<usize> = (0..count).step_by(chunk).collect();
        let s3 = grid.s().pow(3);
        let (num, den) = starts
            .into_par_iter()
            .map(|start| {
                let (mut num, mut den) = (vec![0.0f32; n], vec![0.0f32; n]);
                let mut scratch = Scratch::default();
                for i in start..(start + chunk).min(count) {
                    let ray = rays(i);
                    // No early termination: samples behind saturation splat (1 − A) = 0 with their
                    // weights, so a voxel partly behind the hand is not averaged over lit rays only.
                    marcher.march_to(&ray, 0.0, f32::INFINITY, f32::INFINITY, &mut scratch, |st| {
                        let lit = 1.0 - st.a_before;
                        for ps in st.samples {
                            let base = ps.k as usize * s3;
                            for (c, w) in ps.corners.iter().zip(ps.weights) {
                                num[base + *c as usize] += w * lit;
                                den[base + *c as usize] += w;
                            }
                        }
                    });
                }
                (num, den)
            })
            .reduce(
                || (vec![0.0f32; n], vec![0.0f32; n]),
                |(mut a, mut b), (c, d)| {
                    a.iter_mut().zip(c).for_each(|(x, y)| *x += y);
                    b.iter_mut().zip(d).for_each(|(x, y)| *x += y);
                    (a, b)
                },
            );
        let mut transmittance = vec![0.0f32; grid.layout.voxels()];
        for k in 0..grid.len() {
            for l in 0..s3 {
                transmittance[grid.slab_voxel(k, l)] = num[k * s3 + l] / (den[k * s3 + l] + EPSILON);
            }
        }
        Ok(DeepShadow { layout: grid.layout, transmittance })
    }

    /// T of voxel `l` of primitive `k`.
    pub fn at(&self, grid: &PrimitiveGrid, k: usize, l: usize) -> f32 {
        self.transmittance[grid.slab_voxel(k, l)]
    }
}
