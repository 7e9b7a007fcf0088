//! The four models behind one interface, and the differentiable render of a lit slab.
//!
//! [`Model::colour`] gives the voxel colour `[B, 3S, H, W']` (slice-major `3z + c`, 0–255 scale):
//! for the teacher and GGX the OLAT colour for the reference irradiance (see [`crate::light`]),
//! for the student and DRAM the colour under the sample's environment map normalised to unit
//! power (see [`crate::env`]). [`render_slab`] takes it times the light factor, lays
//! the slab out as the render plan expects (`[1, 3S, H, W']` viewed `[S, 3, H·W']`, permuted to
//! `[3, S·H·W']`: the plan's spatial voxel index `(z·H + y)·W' + x`) and applies the plan over a
//! black background (the capture's background).
//!
//! **Several hands.** A two-hand slab holds the hands side by side (`[B, C, H, hands·W]`, see
//! `rh_volume::slab`; the student's UV features and DRAM's environment input likewise); the
//! networks are per hand (one θ, a square slab), so [`Model::colour`] cuts the input into a batch
//! of hands (`[B·hands, C, H, W]`, hand h = columns `h·W..`), runs the network once on the batch
//! with each hand's own θ (`[hands, 25]`, repeated for each of the B inputs, e.g. lights), and
//! puts the hands back side by side. One network serves right and left hands alike: the left hand
//! is the right hand mirrored, its primitive frames are mirrored with it, so its local features
//! read like a right hand's.

use rh_nets::ggx_baseline::GgxBaseline;
use rh_nets::plan::TensorPlan;
use rh_nets::{Dram, Freeze, OlatTeacher, Runtime, Student};
use tch::{Kind, Tensor, nn};

use crate::config::{Method, TrainConfig, Visibility};
use crate::error::{InferError, Result};

/// One of the four models with its variables.
pub enum Model {
    Teacher(Box<OlatTeacher>),
    Ggx(Box<GgxBaseline>),
    Student(Box<Student>),
    Dram(Box<Dram>),
}

impl Model {
    /// Builds the network of `cfg.method` under the var store's root (stable parameter names).
    pub fn new(vs: &nn::VarStore, cfg: &TrainConfig) -> Model {
        let (s, slab) = (cfg.s as i64, cfg.slab() as i64);
        let env = cfg.env.clone().unwrap_or_default();
        match cfg.method {
            Method::Teacher if cfg.visibility == Visibility::Traced => {
                Model::Teacher(Box::new(OlatTeacher::traced(&vs.root(), s, slab)))
            }
            Method::Teacher => Model::Teacher(Box::new(OlatTeacher::new(&vs.root(), s, slab))),
            Method::Ggx if cfg.visibility == Visibility::Traced => {
                Model::Ggx(Box::new(GgxBaseline::traced(&vs.root(), s, slab)))
            }
            Method::Ggx => Model::Ggx(Box::new(GgxBaseline::new(&vs.root(), s, slab))),
            Method::Student => {
                Model::Student(Box::new(Student::new(&vs.root(), s, env.uv as i64, slab, env.transfer, env.decoder)))
            }
            Method::Dram => {
                let (uv, rows, cols) = (env.uv as i64, env.rows as i64, env.cols as i64);
                Model::Dram(Box::new(Dram::new(&vs.root(), s, uv, slab, rows, cols, env.decoder)))
            }
        }
    }

    /// Voxel colour in fp32. Inputs are cast to the runtime's kind (channels-last for bf16 on the
    /// CPU, where it is what makes bf16 fast). `features` `[B, C, h, hands·w]` with `theta`
    /// `[hands, 25]`; the result is `[B, 3S, H, hands·W]`. `transmittance` (teacher and GGX only)
    /// replaces σ(shadow) during the warm-up.
    pub fn colour(&self, rt: &Runtime, features: &Tensor, theta: &Tensor, transmittance: Option<&Tensor>) -> Tensor {
        self.colour_and_shadow(rt, features, theta, transmittance, false).0
    }

    /// The student's joint feature of θ `[hands, 25]` (`[hands, 64, U, U]` in the runtime's
    /// kind), for [`Model::student_colour`]; `None` for the other models.
    pub fn student_joint(&self, rt: &Runtime, theta: &Tensor) -> Option<Tensor> {
        match self {
            Model::Student(s) => Some(s.joint.forward_theta(&theta.to_kind(rt.kind))),
            _ => None,
        }
    }

    /// [`Model::colour`] of a student for one input (`features` `[1, C, h, hands·w]`) with its
    /// joint feature from [`Model::student_joint`]; the same values, in two timed stages.
    pub fn student_colour(&self, rt: &Runtime, features: &Tensor, joint: &Tensor) -> Result<Tensor> {
        let Model::Student(s) = self else {
            return Err(InferError::invalid("model", "only a student takes a precomputed joint feature"));
        };
        let hands = joint.size()[0];
        let x = self.network_input(rt, &split_hands(features, hands));
        Ok(join_hands(&s.colour(&s.decode(&x, joint), &x).to_kind(Kind::Float), hands))
    }

    /// The network's input in the runtime's kind and layout: channels-last on the CPU for
    /// inference (a frozen model) in either precision and for bf16 training; fp32 training stays
    /// NCHW, whose backward pass is faster there (`docs/ARCHITECTURE.md`, "Precision and layout").
    fn network_input(&self, rt: &Runtime, features: &Tensor) -> Tensor {
        let x = features.to_kind(rt.kind);
        if self.is_frozen(rt) || rt.kind == Kind::BFloat16 { rt.layout(&x) } else { x }
    }

    /// Whether [`Model::freeze`] prepared the model for inference in the runtime's precision.
    pub fn is_frozen(&self, rt: &Runtime) -> bool {
        let first = match self {
            Model::Teacher(t) => t.unet.encoder.first(),
            Model::Ggx(g) => match &g.shadow {
                Some(u) => u.encoder.first(),
                // Nothing to prepare: the material map is used as it is.
                None => return true,
            },
            Model::Student(s) => s.layers.first(),
            Model::Dram(d) => d.env_convs.first(),
        };
        first.is_some_and(|c| c.is_frozen_in(rt.kind))
    }

    /// [`Model::colour`] and, with `want_shadow`, the learned shadow visibility σ(shadow logit)
    /// `[B, S, H, hands·W]` in fp32 of a teacher or GGX (`None` for the student and DRAM, which
    /// have no shadow branch), also while `transmittance` replaces it in the colour.
    pub fn colour_and_shadow(
        &self,
        rt: &Runtime,
        features: &Tensor,
        theta: &Tensor,
        transmittance: Option<&Tensor>,
        want_shadow: bool,
    ) -> (Tensor, Option<Tensor>) {
        let hands = theta.size()[0];
        let batch = features.size()[0];
        let features = split_hands(features, hands);
        let transmittance = transmittance.map(|t| split_hands(t, hands));
        let transmittance = transmittance.as_ref();
        let x = self.network_input(rt, &features);
        let th = if batch == 1 { theta.shallow_clone() } else { theta.repeat([batch, 1]) }.to_kind(rt.kind);
        let (c, shadow) = match self {
            Model::Teacher(t) => {
                let raw = t.forward_raw(&x, &th);
                let shadow = (want_shadow && !t.traced).then(|| t.split(&raw).0.sigmoid());
                (t.colour(&raw, transmittance), shadow)
            }
            Model::Ggx(g) if g.shadow.is_none() => {
                // Lit by the traced visibility only; nothing scatters.
                let c = g.colour(&x, &th, Some(&g.visibility(&x, &th)));
                (Tensor::cat(&[c.shallow_clone(), c.zeros_like()], 1), None)
            }
            Model::Ggx(g) => {
                let shadow = want_shadow.then(|| g.visibility(&x, &th));
                // Without a replacement the colour's own σ(shadow) is this one: run it once.
                let vis = transmittance.or(shadow.as_ref());
                (g.colour(&x, &th, vis), shadow)
            }
            Model::Student(s) => (s.colour(&s.forward_raw(&x, &th), &x), None),
            Model::Dram(d) => (rh_nets::student::plain_colour(&d.forward_raw(&x, &th)), None),
        };
        (join_hands(&c.to_kind(Kind::Float), hands), shadow.map(|v| join_hands(&v.to_kind(Kind::Float), hands)))
    }

    /// Prepares the weights for inference in the runtime's precision (`rh_nets::layers`,
    /// "Frozen weights"): the same values, without recomputing the weight norm, casting and
    /// relaying out the weights on every call. For loaded runs only: a frozen model is not
    /// trained.
    pub fn freeze(&mut self, rt: &Runtime) {
        match self {
            Model::Teacher(t) => t.freeze(rt.kind),
            Model::Ggx(g) => g.freeze(rt.kind),
            Model::Student(s) => s.freeze(rt.kind),
            Model::Dram(d) => d.freeze(rt.kind),
        }
    }

    /// The model's own regulariser for training, weighted by the config's `lambda_smooth`: the
    /// GGX material map's roughness ([`GgxBaseline::roughness_of_map`]); none for the others.
    pub fn regulariser(&self) -> Option<Tensor> {
        match self {
            Model::Ggx(g) => Some(g.roughness_of_map()),
            _ => None,
        }
    }

    /// Whether the model relights from one OLAT at a time (teacher, GGX) rather than from a whole
    /// environment map (student, DRAM).
    pub fn is_olat(&self) -> bool {
        matches!(self, Model::Teacher(_) | Model::Ggx(_))
    }

    /// Whether the model learns a shadow σ(shadow logit) that the warm-up supervises (the
    /// volumetric teacher and GGX).
    pub fn has_shadow_branch(&self) -> bool {
        match self {
            Model::Teacher(t) => !t.traced,
            Model::Ggx(g) => g.shadow.is_some(),
            _ => false,
        }
    }

    /// Whether the colour is a directly lit and a scattered half whose images the traced pixel
    /// visibility combines ([`render_traced`]): a traced teacher or GGX.
    pub fn is_traced(&self) -> bool {
        match self {
            Model::Teacher(t) => t.traced,
            Model::Ggx(g) => g.shadow.is_none(),
            _ => false,
        }
    }
}

/// A colour `[B, k·3S, H, W']` (k = 1, or 2 for a traced model's two halves) times the light
/// factor `[B or 1, 3S or 1, H or 1, W' or 1]`, which applies to each half alike.
pub fn lit(colour: &Tensor, factor: &Tensor) -> Tensor {
    let (c, f) = (colour.size()[1], factor.size()[1]);
    if f == 1 || c == f { colour * factor } else { colour * factor.repeat([1, c / f, 1, 1]) }
}

/// The directly lit and the scattered half `[B, 3S, H, W']` of a traced model's slabs.
pub fn traced_halves(lit: &Tensor) -> (Tensor, Tensor) {
    let c = lit.size()[1] / 2;
    (lit.narrow(1, 0, c), lit.narrow(1, c, c))
}

/// The image `[B, 3, H, W]` of a traced model's lit slabs `[B, 6S, H, W']` through a plan with
/// each slab's pixel visibility `[B, 1, H, W]`: `V · render(direct) + render(scattered)`.
pub fn render_traced(lit: &Tensor, plan: &TensorPlan, visibility: &Tensor) -> Tensor {
    let (direct, scattered) = traced_halves(lit);
    render_slabs(&direct, plan) * visibility + render_slabs(&scattered, plan)
}

/// `[B, C, H, hands·W]` → `[B·hands, C, H, W]` (input b, hand h at `b·hands + h`; hand h =
/// columns `h·W..(h+1)·W`).
pub fn split_hands(x: &Tensor, hands: i64) -> Tensor {
    if hands == 1 {
        return x.shallow_clone();
    }
    let sz = x.size();
    let w = sz[3] / hands;
    x.view([sz[0], sz[1], sz[2], hands, w]).permute([0, 3, 1, 2, 4]).reshape([sz[0] * hands, sz[1], sz[2], w])
}

/// `[B·hands, C, H, W]` → `[B, C, H, hands·W]`, the inverse of [`split_hands`].
pub fn join_hands(x: &Tensor, hands: i64) -> Tensor {
    if hands == 1 {
        return x.shallow_clone();
    }
    let sz = x.size();
    let b = sz[0] / hands;
    x.view([b, hands, sz[1], sz[2], sz[3]]).permute([0, 2, 3, 1, 4]).reshape([b, sz[1], sz[2], hands * sz[3]])
}

/// A lit slab `[1, 3S, H, W']` (0–255 scale) through a plan over black: `[1, 3, H_img, W_img]`.
pub fn render_slab(lit: &Tensor, plan: &TensorPlan) -> Tensor {
    render_slabs(lit, plan)
}

/// [`render_slab`] of each of `B` lit slabs `[B, 3S, H, W']` through one plan: `[B, 3, H, W]`.
pub fn render_slabs(lit: &Tensor, plan: &TensorPlan) -> Tensor {
    let sz = lit.size();
    let (b, s) = (sz[0], sz[1] / 3);
    let slabs = lit.view([b, s, 3, sz[2] * sz[3]]).permute([0, 2, 1, 3]).reshape([b * 3, s * sz[2] * sz[3]]);
    plan.apply_batch(&slabs, [0.0; 3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// Frozen, a model runs channels-last on the CPU (its inference layout) and trainable NCHW
    /// (fp32): the colours agree to rounding across both changes.
    #[test]
    fn frozen_models_give_the_colours_of_the_trainable_ones() {
        tch::manual_seed(4);
        let rt = Runtime::cpu_fp32();
        for method in [Method::Teacher, Method::Ggx, Method::Student, Method::Dram] {
            let cfg = TrainConfig::preset(method, "tiny").unwrap();
            let vs = nn::VarStore::new(Device::Cpu);
            let mut model = Model::new(&vs, &cfg);
            let slab = cfg.slab() as i64;
            let env = cfg.env.clone().unwrap_or_default();
            let features = match method {
                Method::Teacher | Method::Ggx => {
                    Tensor::rand([2, 7 * cfg.s as i64, slab, slab], (Kind::Float, Device::Cpu))
                }
                Method::Student => Tensor::rand([1, 12, env.uv as i64, env.uv as i64], (Kind::Float, Device::Cpu)),
                Method::Dram => Tensor::rand([1, 3, env.rows as i64, env.cols as i64], (Kind::Float, Device::Cpu)),
            };
            let theta = Tensor::randn([1, 25], (Kind::Float, Device::Cpu)) * 0.3;
            let before = tch::no_grad(|| model.colour(&rt, &features, &theta, None));
            // The traced GGX has no network: nothing to prepare, frozen from the start.
            let nothing_to_freeze = matches!(&model, Model::Ggx(g) if g.shadow.is_none());
            assert_eq!(model.is_frozen(&rt), nothing_to_freeze, "{method:?}");
            model.freeze(&rt);
            assert!(model.is_frozen(&rt), "{method:?}");
            let after = tch::no_grad(|| model.colour(&rt, &features, &theta, None));
            let err = (&after - &before).abs().max().double_value(&[]);
            let scale = before.abs().max().double_value(&[]).max(1.0);
            assert!(err <= 1e-5 * scale, "{method:?}: {err} (scale {scale})");
        }
    }
}
