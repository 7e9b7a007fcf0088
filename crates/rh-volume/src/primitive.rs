//! One volumetric primitive: an oriented box of S³ voxels on the surface, its local coordinates
//! and its alpha fade. How primitives are placed and sized is in [`crate::grid`]; they are marched
//! in [`crate::march`] and grown over holes by [`crate::coverage`].

use glam::{Mat2, Mat3, Vec2, Vec3};
use rh_core::Aabb;

/// One primitive (a valid slot of the slab).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Primitive {
    /// Primitive index in the slab layout, `(h·w + j)·w + i`.
    pub slot: u32,
    /// Hand (mesh) the primitive belongs to.
    pub hand: u16,
    /// Box centre in world space (metres).
    pub center: Vec3,
    /// Local → world rotation (columns tangent, bitangent, normal; orthonormal).
    pub rotation: Mat3,
    /// Half-size along the local axes (metres).
    pub half_size: Vec3,
    /// UV of the centre in the hand's atlas.
    pub uv: Vec2,
    /// Local tangent-plane offset (metres along t, b) → UV offset (first order).
    pub uv_per_metre: Mat2,
}

impl Primitive {
    /// Local box coordinates `y = Rᵀ(x − centre) ⊙ (1 / half_size)`; inside when all |y_i| < 1.
    pub fn local(&self, x: Vec3) -> Vec3 {
        (self.rotation.transpose() * (x - self.center)) / self.half_size
    }
    /// World position of local coordinates `y`.
    pub fn world(&self, y: Vec3) -> Vec3 {
        self.center + self.rotation * (y * self.half_size)
    }
    /// The box's 8 corners in world space; corner `c` is local `(±1, ±1, ±1)` with bit 0, 1, 2 of
    /// `c` set for +1 in x, y, z.
    pub fn corners(&self) -> [Vec3; 8] {
        self.corners_in(Vec3::NEG_ONE, Vec3::ONE)
    }
    /// The 8 corners in world space of the local box `[lo, hi]`, ordered as [`Primitive::corners`]
    /// (bit set: `hi`).
    pub fn corners_in(&self, lo: Vec3, hi: Vec3) -> [Vec3; 8] {
        std::array::from_fn(|c| {
            let pick = |bit: usize, l: f32, h: f32| if c & bit == bit { h } else { l };
            self.world(Vec3::new(pick(1, lo.x, hi.x), pick(2, lo.y, hi.y), pick(4, lo.z, hi.z)))
        })
    }
    /// Axis-aligned world bounds of the box.
    pub fn aabb(&self) -> Aabb {
        let r = self.rotation;
        let e =
            r.x_axis.abs() * self.half_size.x + r.y_axis.abs() * self.half_size.y + r.z_axis.abs() * self.half_size.z;
        Aabb { min: self.center - e, max: self.center + e }
    }
}

/// The alpha fade `exp(−8 Σ|y_i|⁸)`.
pub fn fade(y: Vec3) -> f32 {
    let y2 = y * y;
    let y4 = y2 * y2;
    let y8 = y4 * y4;
    (-8.0 * (y8.x + y8.y + y8.z)).exp()
}
