//! Relighting with the teacher and GGX, one light at a time: for each light its deep shadow,
//! light directions and `1 − T` features and its light factor ([`crate::light`]), the network's
//! colour for it, times the factor, **summed over the lights** (chunks of lights are one network
//! batch); rendering is linear in the slab, so the sum of OLAT slabs renders as the sum of OLAT
//! images (`docs/ARCHITECTURE.md`, "OLAT linearity"). Point lights are near-field lights like the
//! stage's.

use std::time::{Duration, Instant};

use rh_light::Light;
use rh_nets::Runtime;
use rh_nets::plan::TensorPlan;
use rh_volume::DeepShadow;
use rh_volume::march::Marcher;
use rh_volume::shadow::ShadowPoints;
use tch::{Kind, Tensor};

use crate::error::{InferError, Result};
use crate::frame::HandsFrame;
use crate::light::light_entry;
use crate::model::{Model, render_slabs};
use crate::times::InferTimes;

/// Bound on the memory of the lights prepared ahead of their network passes (deep shadow and
/// per-light features): all 128 lights of a map at cpu, a network batch at paper.
const LIGHT_GROUP_BYTES: usize = 256 << 20;
/// Floats per voxel of a prepared light: its transmittance, then light directions (3), `1 − T`,
/// T and falloff of its features.
const LIGHT_ENTRY_FLOATS: usize = 7;

/// Σ over `lights` of a teacher's or GGX's OLAT colour × light factor, `[1, 3S, H, W']` per
/// entry of `views` (view-direction features of each camera), on the 0–255 scale. `chunk`
/// lights are one network batch; deep shadows at `shadow_resolution` rays per side.
#[allow(clippy::too_many_arguments)]
pub fn olat_sum(
    model: &Model,
    rt: &Runtime,
    frame: &HandsFrame,
    views: &[Tensor],
    lights: &[Light],
    shadow_resolution: usize,
    chunk: usize,
    times: &mut InferTimes,
) -> Result<Vec<Tensor>> {
    let l = frame.grid.layout;
    let shape = [1, 3 * l.s as i64, l.height() as i64, l.width() as i64];
    let mut sums: Vec<Tensor> = views.iter().map(|_| Tensor::zeros(shape, (Kind::Float, rt.device))).collect();
    for_each_olat_chunk(model, rt, frame, views, lights, shadow_resolution, chunk, times, |v, lit| {
        sums[v] += lit.sum_dim_intlist([0i64].as_slice(), true, Kind::Float);
        Ok(())
    })?;
    Ok(sums)
}

/// Each light's OLAT image through each view's plan: per entry of `views`, `[L, 3, H, W]` on the
/// 0–255 scale (light `i` of `lights` at index `i`), the basis of the distillation set
/// (the training crate's distillation basis).
#[allow(clippy::too_many_arguments)]
pub fn olat_images(
    model: &Model,
    rt: &Runtime,
    frame: &HandsFrame,
    views: &[(Tensor, std::rc::Rc<TensorPlan>)],
    lights: &[Light],
    shadow_resolution: usize,
    chunk: usize,
    times: &mut InferTimes,
) -> Result<Vec<Tensor>> {
    let feats: Vec<Tensor> = views.iter().map(|(v, _)| v.shallow_clone()).collect();
    let mut parts: Vec<Vec<Tensor>> = views.iter().map(|_| Vec::new()).collect();
    let mut march = Duration::ZERO;
    for_each_olat_chunk(model, rt, frame, &feats, lights, shadow_resolution, chunk, times, |v, lit| {
        let t0 = Instant::now();
        parts[v].push(tch::no_grad(|| render_slabs(&lit, &views[v].1)));
        march += t0.elapsed();
        Ok(())
    })?;
    times.march += march;
    Ok(parts.iter().map(|p| Tensor::cat(p, 0)).collect())
}

/// Runs the teacher or GGX over `lights` in chunks of `chunk` and calls `each(view, lit)` with
/// each chunk's colour × light factor `[B, 3S, H, W']` (0–255 scale) for every entry of `views`.
#[allow(clippy::too_many_arguments)]
fn for_each_olat_chunk(
    model: &Model,
    rt: &Runtime,
    frame: &HandsFrame,
    views: &[Tensor],
    lights: &[Light],
    shadow_resolution: usize,
    chunk: usize,
    times: &mut InferTimes,
    mut each: impl FnMut(usize, Tensor) -> Result<()>,
) -> Result<()> {
    if !model.is_olat() {
        return Err(InferError::invalid("model", "only the teacher and GGX relight one light at a time"));
    }
    let grid = &frame.grid;
    let t0 = Instant::now();
    let marcher = Marcher::new(grid);
    let points = ShadowPoints::new(grid);
    times.shadows += t0.elapsed();
    // The deep shadows and per-light features of a group of lights are computed together before
    // any of their network passes: the tensor library's worker threads keep spinning for a while
    // after each of its parallel regions, and work done right after one shares the two cores
    // with them.
    let chunk = chunk.max(1);
    let per_light = LIGHT_ENTRY_FLOATS * 4 * grid.layout.voxels();
    let group = (LIGHT_GROUP_BYTES / per_light.max(1)).max(1).div_ceil(chunk) * chunk;
    for group_lights in lights.chunks(group) {
        let t0 = Instant::now();
        let shadows = group_lights
            .iter()
            .map(|light| DeepShadow::compute_with(&marcher, &points, light, shadow_resolution))
            .collect::<std::result::Result<Vec<_>, _>>()?;
        times.shadows += t0.elapsed();
        let t0 = Instant::now();
        let entries = group_lights
            .iter()
            .zip(&shadows)
            .map(|(light, shadow)| light_entry(grid, light, shadow, rt.device))
            .collect::<Result<Vec<_>>>()?;
        drop(shadows);
        times.features += t0.elapsed();
        for part in entries.chunks(chunk) {
            let t0 = Instant::now();
            let dirs = Tensor::cat(&part.iter().map(|e| e.light_dirs.shallow_clone()).collect::<Vec<_>>(), 0);
            let occl = Tensor::cat(&part.iter().map(|e| e.occlusion.shallow_clone()).collect::<Vec<_>>(), 0);
            let factor = Tensor::cat(&part.iter().map(|e| e.light_factor()).collect::<Vec<_>>(), 0);
            let b = part.len() as i64;
            times.features += t0.elapsed();
            for (vi, v) in views.iter().enumerate() {
                let t0 = Instant::now();
                let features =
                    Tensor::cat(&[dirs.shallow_clone(), v.expand([b, -1, -1, -1], false), occl.shallow_clone()], 1);
                let colour = tch::no_grad(|| model.colour(rt, &features, &frame.theta, None));
                times.network += t0.elapsed();
                each(vi, colour * &factor)?;
            }
        }
    }
    Ok(())
}
