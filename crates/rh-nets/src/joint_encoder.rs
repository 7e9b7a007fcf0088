//! The joint encoder (`docs/ARCHITECTURE.md`, "Network building blocks"): θ ∈ R^25 tiled over an R×R grid (25 × R × R), then two residual
//! blocks of 16 and 64 channels, giving a 64 × R × R pose feature that the teacher concatenates at
//! its bottleneck and the student at its input. R = 64 at the `paper` preset.

use tch::Tensor;
use tch::nn::{self, Module};

use crate::layers::{Freeze, ResBlock};

/// Number of pose parameters θ.
pub const POSE_DIM: i64 = 25;
/// Output channels.
pub const JOINT_FEATURES: i64 = 64;

/// θ → 64 × R × R.
#[derive(Debug)]
pub struct JointEncoder {
    pub block1: ResBlock,
    pub block2: ResBlock,
    pub resolution: i64,
}

impl Freeze for JointEncoder {
    fn freeze(&mut self, kind: tch::Kind) {
        self.block1.freeze(kind);
        self.block2.freeze(kind);
    }
}

impl JointEncoder {
    pub fn new(path: &nn::Path, resolution: i64) -> JointEncoder {
        let hw = (resolution, resolution);
        JointEncoder {
            block1: ResBlock::new(&(path / "block1"), POSE_DIM, 16, hw),
            block2: ResBlock::new(&(path / "block2"), 16, JOINT_FEATURES, hw),
            resolution,
        }
    }

    /// `theta`: `[B, 25]` → `[B, 64, R, R]`.
    pub fn forward_theta(&self, theta: &Tensor) -> Tensor {
        let r = self.resolution;
        let tiled = theta.view([-1, POSE_DIM, 1, 1]).expand([-1, POSE_DIM, r, r], false);
        self.block2.forward(&self.block1.forward(&tiled))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, nn::VarStore};

    #[test]
    fn shapes_and_parameter_count_at_paper_resolution() {
        let vs = VarStore::new(Device::Cpu);
        let enc = JointEncoder::new(&vs.root(), 64);
        let y = enc.forward_theta(&Tensor::zeros([2, 25], (Kind::Float, Device::Cpu)));
        assert_eq!(y.size(), vec![2, 64, 64, 64]);
        // Per WnConv2d: v (co·ci·k²) + g (co) + untied bias (co·64·64).
        let conv = |ci: i64, co: i64, k: i64| co * ci * k * k + co + co * 64 * 64;
        let block = |ci, co| conv(ci, co, 3) + conv(co, co, 3) + conv(ci, co, 1);
        assert_eq!(crate::layers::parameter_count(&vs), block(25, 16) + block(16, 64));
    }

    #[test]
    fn different_poses_give_different_features() {
        tch::manual_seed(3);
        let vs = VarStore::new(Device::Cpu);
        let enc = JointEncoder::new(&vs.root(), 8);
        let a = enc.forward_theta(&Tensor::zeros([1, 25], (Kind::Float, Device::Cpu)));
        let b = enc.forward_theta(&Tensor::ones([1, 25], (Kind::Float, Device::Cpu)));
        assert!((a - b).abs().max().double_value(&[]) > 1e-3);
    }
}
