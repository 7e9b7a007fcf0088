//! Where the time of a render goes, stage by stage.

use std::time::Duration;

use tch::Tensor;

/// Time per stage of one render (summed over calls). Tensor work is waited for before a stage's
/// clock stops, so each stage holds its own work.
#[derive(Clone, Copy, Debug, Default)]
pub struct InferTimes {
    /// Student: the joint encoder on θ.
    pub joint: Duration,
    /// Teacher and GGX: the deep shadow maps of every light.
    pub shadows: Duration,
    /// Student: texel surface points and the mesh BVH of its UV features.
    pub uv_points: Duration,
    /// Student: visibility ray tracing of the map's lights from every texel.
    pub visibility: Duration,
    /// Per-voxel (teacher, GGX), UV (student) or environment (DRAM) feature assembly.
    pub features: Duration,
    /// The network: U-Net over all lights, the student's texture decoder, DRAM's decoder.
    pub network: Duration,
    /// Setting the ray march up before the slab exists: building the render plan, or a direct
    /// march's per-pixel candidate boxes.
    pub plan: Duration,
    /// The ray march through the slab: applying the plan, or the direct march.
    pub march: Duration,
}

/// Waits for a tensor's producers (one value read back; costs nothing on the CPU).
pub fn sync(t: &Tensor) {
    let _ = t.flatten(0, -1).double_value(&[0]);
}
