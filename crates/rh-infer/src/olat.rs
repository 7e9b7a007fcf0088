//! Relighting with the teacher and GGX, one light at a time: for each light its deep shadow,
//! light directions and `1 − T` features and its light factor ([`crate::light`]), the network's
//! colour for it, times the factor, **summed over the lights** (chunks of lights are one network
//! batch); rendering is linear in the slab, so the sum of OLAT slabs renders as the sum of OLAT
//! images (`docs/ARCHITECTURE.md`, "OLAT linearity"). Point lights are near-field lights like the
//! stage's.

use std::time::{Duration, Instant};

use rh_core::TriangleBvh;
use rh_light::Light;
use rh_nets::Runtime;
use rh_nets::plan::TensorPlan;
use rh_volume::DeepShadow;
use rh_volume::march::Marcher;
use rh_volume::pixel_shadow::PixelHits;
use rh_volume::shadow::ShadowPoints;
use tch::{Kind, Tensor};

use crate::error::{InferError, Result};
use crate::frame::HandsFrame;
use crate::light::light_entry;
use crate::model::{Model, lit, render_slabs, render_traced, traced_halves};
use crate::times::InferTimes;

/// Bound on the memory of the lights prepared ahead of their network passes (deep shadow and
/// per-light features): all 128 lights of a map at cpu, a network batch at paper.
const LIGHT_GROUP_BYTES: usize = 256 << 20;
/// Floats per voxel of a prepared light: its transmittance, then light directions (3), `1 − T`,
/// T and falloff of its features.
const LIGHT_ENTRY_FLOATS: usize = 7;

/// What a traced teacher's OLAT sum needs besides the views' features: each view's pixel hits
/// and how a directly lit slab `[1, 3S, H, W']` of view `v` renders (`[1, 3, H, W]`).
pub struct TracedViews<'a> {
    pub hits: &'a [PixelHits],
    pub render: &'a dyn Fn(usize, &Tensor) -> Result<Tensor>,
}

/// Σ over `lights` of a teacher's or GGX's OLAT colour × light factor, `[1, 3S, H, W']` per
/// entry of `views` (view-direction features of each camera), on the 0–255 scale. `chunk`
/// lights are one network batch; deep shadows at `shadow_resolution` rays per side.
///
/// A traced teacher (`traced` given) sums only its scattered colours into the slab; its directly
/// lit colour is rendered light by light, multiplied by that light's pixel visibility and summed
/// into the image that comes with the slab (`None` otherwise). The view's image is the slab's
/// render plus that image. `traced` must be given exactly for a traced model, with one view's
/// hits per entry of `views`.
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
    traced: Option<&TracedViews>,
) -> Result<Vec<(Tensor, Option<Tensor>)>> {
    check_hits(model, traced.map(|t| t.hits.len()), views.len())?;
    let l = frame.grid.layout;
    let shape = [1, 3 * l.s as i64, l.height() as i64, l.width() as i64];
    let mut sums: Vec<Tensor> = views.iter().map(|_| Tensor::zeros(shape, (Kind::Float, rt.device))).collect();
    let mut images: Vec<Option<Tensor>> = views.iter().map(|_| None).collect();
    let (mut vis_time, mut march) = (Duration::ZERO, Duration::ZERO);
    for_each_olat_chunk(model, rt, frame, views, lights, shadow_resolution, chunk, times, |v, chunk_lights, lit| {
        let Some(tr) = traced else {
            sums[v] += lit.sum_dim_intlist([0i64].as_slice(), true, Kind::Float);
            return Ok(());
        };
        let (direct, scattered) = traced_halves(&lit);
        sums[v] += scattered.sum_dim_intlist([0i64].as_slice(), true, Kind::Float);
        let hits = &tr.hits[v];
        for (b, light) in chunk_lights.iter().enumerate() {
            let t0 = Instant::now();
            let vis = visibility_tensor(hits, &frame.mesh_bvh, std::slice::from_ref(light), rt.device);
            vis_time += t0.elapsed();
            let t0 = Instant::now();
            let img = (tr.render)(v, &direct.narrow(0, b as i64, 1))? * vis;
            images[v] = Some(match images[v].take() {
                Some(sum) => sum + img,
                None => img,
            });
            march += t0.elapsed();
        }
        Ok(())
    })?;
    times.visibility += vis_time;
    times.march += march;
    Ok(sums.into_iter().zip(images).collect())
}

/// That a traced model gets one view's pixel hits per view (`hits`: how many it got) and any
/// other model none.
fn check_hits(model: &Model, hits: Option<usize>, views: usize) -> Result<()> {
    match (model.is_traced(), hits) {
        (true, Some(n)) if n == views => Ok(()),
        (false, None) => Ok(()),
        (true, _) => Err(InferError::invalid("pixel visibility", "a traced model needs each view's pixel hits")),
        (false, Some(_)) => Err(InferError::invalid("pixel visibility", "only a traced model takes pixel hits")),
    }
}

/// Each of `lights`' pixel visibility from a camera's hits, `[L, 1, H, W]`.
pub fn visibility_tensor(hits: &PixelHits, bvh: &TriangleBvh, lights: &[Light], device: tch::Device) -> Tensor {
    let v: Vec<f32> = lights.iter().flat_map(|l| hits.visibility(bvh, l)).collect();
    Tensor::from_slice(&v).view([lights.len() as i64, 1, hits.height as i64, hits.width as i64]).to_device(device)
}

/// Each light's OLAT image through each view's plan: per entry of `views`, `[L, 3, H, W]` on the
/// 0–255 scale (light `i` of `lights` at index `i`), the basis of the distillation set
/// (the training crate's distillation basis). A traced model takes each view's pixel hits in
/// `hits` (and only a traced model).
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
    hits: Option<&[PixelHits]>,
) -> Result<Vec<Tensor>> {
    check_hits(model, hits.map(<[PixelHits]>::len), views.len())?;
    let feats: Vec<Tensor> = views.iter().map(|(v, _)| v.shallow_clone()).collect();
    let mut parts: Vec<Vec<Tensor>> = views.iter().map(|_| Vec::new()).collect();
    let (mut vis_time, mut march) = (Duration::ZERO, Duration::ZERO);
    for_each_olat_chunk(model, rt, frame, &feats, lights, shadow_resolution, chunk, times, |v, chunk_lights, lit| {
        let plan = &views[v].1;
        let img = match hits {
            Some(hits) => {
                let t0 = Instant::now();
                let vis = visibility_tensor(&hits[v], &frame.mesh_bvh, chunk_lights, rt.device);
                vis_time += t0.elapsed();
                let t0 = Instant::now();
                let img = tch::no_grad(|| render_traced(&lit, plan, &vis));
                march += t0.elapsed();
                img
            }
            None => {
                let t0 = Instant::now();
                let img = tch::no_grad(|| render_slabs(&lit, plan));
                march += t0.elapsed();
                img
            }
        };
        parts[v].push(img);
        Ok(())
    })?;
    times.visibility += vis_time;
    times.march += march;
    Ok(parts.iter().map(|p| Tensor::cat(p, 0)).collect())
}

/// Runs the teacher or GGX over `lights` in chunks of `chunk` and calls `each(view, lights, lit)`
/// with each chunk's lights and colour × light factor `[B, 3S, H, W']` (0–255 scale; a traced
/// teacher's two halves `[B, 6S, H, W']`) for every entry of `views`.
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
    mut each: impl FnMut(usize, &[Light], Tensor) -> Result<()>,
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
        let mut chunk_lights = group_lights.chunks(chunk);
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
            let part_lights = chunk_lights.next().unwrap_or(&[]);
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
                each(vi, part_lights, lit(&colour, &factor))?;
            }
        }
    }
    Ok(())
}
