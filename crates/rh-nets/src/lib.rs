//! rhands networks, on tch (libtorch). The only crates that know about tensors are this one and
//! the inference, training and evaluation crates.
//!
//! Building blocks follow Meta's Goliath code (`docs/ARCHITECTURE.md`,
//! "Network building blocks"): convolutions with weight normalisation
//! and an untied bias (one bias per channel per pixel), LeakyReLU with slope 0.2, residual blocks
//! with a 1×1 skip, and the joint encoder that turns θ ∈ R^25 into a 64-channel feature map.

pub mod device;
pub mod dram;
pub mod ggx;
pub mod ggx_baseline;
pub mod joint_encoder;
pub mod layers;
pub mod native;
pub mod plan;
pub mod student;
pub mod teacher;

pub use device::{Precision, Runtime};
pub use dram::Dram;
pub use joint_encoder::JointEncoder;
pub use layers::{Freeze, ResBlock, WnConv2d, leaky_relu};
pub use student::Student;
pub use teacher::OlatTeacher;
