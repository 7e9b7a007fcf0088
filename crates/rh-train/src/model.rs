//! The trainable models behind one interface, and the differentiable render of a sample.
//!
//! `colour` gives the OLAT voxel colour `[B, 3S, H, W]` (slice-major `3z + c`, 0–255 scale) for
//! unit irradiance; [`render`] multiplies it by the sample's light factor (the irradiance at each
//! voxel), lays the slab out as the render plan expects (`[1, 3S, H, W]` viewed `[S, 3, H·W]`,
//! permuted to `[3, S·H·W]`: the plan's spatial voxel index `(z·H + y)·W + x`) and applies the
//! plan over a black background (the capture's background).

use rh_nets::ggx_baseline::GgxBaseline;
use rh_nets::layers::channels_last;
use rh_nets::{OlatTeacher, Runtime};
use tch::{Device, Kind, Tensor, nn};

use crate::config::Method;
use crate::sample::Sample;

/// A teacher or a GGX baseline with its variables.
pub enum Model {
    Teacher(Box<OlatTeacher>),
    Ggx(Box<GgxBaseline>),
}

impl Model {
    /// Builds the network of `method` under the var store's root (stable parameter names).
    pub fn new(vs: &nn::VarStore, method: Method, s: i64, slab: i64) -> Model {
        match method {
            Method::Teacher => Model::Teacher(Box::new(OlatTeacher::new(&vs.root(), s, slab))),
            Method::Ggx => Model::Ggx(Box::new(GgxBaseline::new(&vs.root(), s, slab))),
        }
    }

    /// Voxel colour for unit irradiance, in fp32. Inputs are cast to the runtime's kind
    /// (channels-last for bf16 on the CPU, where it is what makes bf16 fast).
    pub fn colour(&self, rt: &Runtime, features: &Tensor, theta: &Tensor, transmittance: Option<&Tensor>) -> Tensor {
        let mut x = features.to_kind(rt.kind);
        if rt.kind == Kind::BFloat16 && rt.device == Device::Cpu {
            x = channels_last(&x);
        }
        let th = theta.to_kind(rt.kind);
        let c = match self {
            Model::Teacher(t) => t.colour(&t.forward_raw(&x, &th), transmittance),
            Model::Ggx(g) => g.colour(&x, &th, transmittance),
        };
        c.to_kind(Kind::Float)
    }
}

/// Voxel colour `[1, 3S, H, W]` × light factor through the plan: `[1, 3, H, W]` on the 0–255
/// scale.
pub fn render(colour: &Tensor, sample: &Sample) -> Tensor {
    let lit = colour * &sample.light_factor;
    let sz = lit.size();
    let s = sz[1] / 3;
    let slab = lit.view([s, 3, sz[2] * sz[3]]).permute([1, 0, 2]).reshape([3, s * sz[2] * sz[3]]);
    sample.plan.apply(&slab, [0.0; 3]).unsqueeze(0)
}
