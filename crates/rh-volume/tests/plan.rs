//! The render plan against the brute-force marcher, and its transpose against finite differences.

mod common;

use common::{Lcg, camera, two_spheres};
use glam::Vec3;
use rh_core::Preset;
use rh_core::RgbImage;
use rh_volume::march::Marcher;
use rh_volume::plan::DEFAULT_MIN_WEIGHT;
use rh_volume::reference::render_reference;
use rh_volume::{GridConfig, PrimitiveGrid, RenderPlan};

/// The two spheres' primitive grid at `w` primitives of `s³` voxels.
fn spheres_grid(w: usize, s: usize) -> PrimitiveGrid {
    let meshes = two_spheres();
    let refs: Vec<_> = meshes.iter().collect();
    PrimitiveGrid::build(&refs, w, s, &GridConfig::default()).unwrap()
}

#[test]
fn plan_reproduces_the_brute_force_marcher_on_random_slabs() {
    for (w, s) in [(Preset::tiny().w, Preset::tiny().s), (8, 4)] {
        let grid = spheres_grid(w, s);
        let cam = camera(Preset::tiny().image as u32);
        let marcher = Marcher::new(&grid);
        let plan = RenderPlan::build(&marcher, &cam, DEFAULT_MIN_WEIGHT);
        let mut rng = Lcg(w as u64);
        let mut covered = 0;
        for trial in 0..3 {
            let slab = rng.vec(grid.layout.rgb_len());
            let bg = Vec3::new(0.2, 0.5, 0.9 * trial as f32 / 2.0);
            let (want, want_alpha) = render_reference(&grid, &cam, &slab, bg).unwrap();
            let got = plan.apply_over(&slab, bg).unwrap();
            let diff = got.max_abs_diff(&want);
            assert!(diff < 1e-5, "w {w}: plan vs reference differ by {diff}");
            for (a, b) in plan.alpha.iter().zip(&want_alpha.data) {
                assert!((a - b).abs() < 1e-5);
            }
            covered = plan.alpha.iter().filter(|a| **a > 0.99).count();
        }
        assert!(covered > 50, "the spheres cover part of the image ({covered} opaque pixels)");
        assert!(plan.row_ptr.len() == cam.pixel_count() + 1 && *plan.row_ptr.last().unwrap() as usize == plan.nnz());
    }
}

#[test]
fn plan_transpose_is_the_gradient() {
    let t = Preset::tiny();
    let grid = spheres_grid(t.w, t.s);
    let cam = camera(t.image as u32);
    let plan = RenderPlan::build(&Marcher::new(&grid), &cam, DEFAULT_MIN_WEIGHT);
    let mut rng = Lcg(99);
    let slab = rng.vec(grid.layout.rgb_len());
    let target = RgbImage {
        width: cam.width,
        height: cam.height,
        data: (0..cam.pixel_count()).map(|_| Vec3::new(rng.next(), rng.next(), rng.next())).collect(),
    };
    let bg = Vec3::splat(0.3);
    // L = ½ Σ |I − target|², dL/dI = I − target.
    let loss = |slab: &[f32]| -> f64 {
        let img = plan.apply_over(slab, bg).unwrap();
        img.data.iter().zip(&target.data).map(|(a, b)| (*a - *b).length_squared() as f64 * 0.5).sum()
    };
    let img = plan.apply_over(&slab, bg).unwrap();
    let g_img = RgbImage {
        width: img.width,
        height: img.height,
        data: img.data.iter().zip(&target.data).map(|(a, b)| *a - *b).collect(),
    };
    let grad = plan.apply_transpose(&g_img).unwrap();
    let nonzero: Vec<usize> = (0..grad.len()).filter(|&i| grad[i].abs() > 1e-3).collect();
    assert!(nonzero.len() > 20, "the loss depends on the slab");
    let mut picks: Vec<usize> = (0..12).map(|k| nonzero[k * nonzero.len() / 12]).collect();
    picks.extend((0..4).map(|k| (k * 7919) % grad.len()));
    for i in picks {
        let h = 1e-2f32;
        let (mut up, mut down) = (slab.clone(), slab.clone());
        up[i] += h;
        down[i] -= h;
        let fd = (loss(&up) - loss(&down)) / (2.0 * h as f64);
        assert!(
            (fd - grad[i] as f64).abs() < 2e-3 * (1.0 + fd.abs()),
            "slab[{i}]: finite difference {fd} vs {}",
            grad[i]
        );
    }
    // Adjointness: ⟨W x, g⟩ = ⟨x, Wᵀ g⟩.
    let x = rng.vec(grid.layout.rgb_len());
    let wx = plan.apply(&x).unwrap();
    let lhs: f64 = wx.data.iter().zip(&g_img.data).map(|(a, b)| a.dot(*b) as f64).sum();
    let rhs: f64 = x.iter().zip(&grad).map(|(a, b)| (*a * *b) as f64).sum();
    assert!((lhs - rhs).abs() < 1e-4 * lhs.abs().max(1.0), "{lhs} vs {rhs}");
    assert!(plan.apply(&x[1..]).is_err(), "a slab of the wrong length is an error");
}

/// `rays × rays` rays per pixel are the average of `rays²` one-ray plans whose cameras have the
/// principal point shifted so that their pixel centre is the sub-pixel stratum's centre.
#[test]
fn supersampled_plan_is_the_mean_of_shifted_one_ray_plans() {
    let t = Preset::tiny();
    let grid = spheres_grid(t.w, t.s);
    let cam = camera(t.image as u32);
    let marcher = Marcher::new(&grid);
    let slab = Lcg(5).vec(grid.layout.rgb_len());
    let bg = Vec3::new(0.1, 0.6, 0.3);
    for rays in [2u32, 3] {
        let plan = RenderPlan::build_rays(&marcher, &cam, 0.0, rays);
        let got = plan.apply_over(&slab, bg).unwrap();
        let mut want = vec![Vec3::ZERO; cam.pixel_count()];
        let mut want_alpha = vec![0.0f32; cam.pixel_count()];
        let n = (rays * rays) as f32;
        for k in 0..rays * rays {
            let (ox, oy) = (((k % rays) as f32 + 0.5) / rays as f32, ((k / rays) as f32 + 0.5) / rays as f32);
            let mut shifted = cam;
            (shifted.cx, shifted.cy) = (cam.cx + 0.5 - ox, cam.cy + 0.5 - oy);
            let one = RenderPlan::build(&marcher, &shifted, 0.0);
            for (p, c) in one.apply_over(&slab, bg).unwrap().data.iter().enumerate() {
                want[p] += *c / n;
                want_alpha[p] += one.alpha[p] / n;
            }
        }
        let diff = got.data.iter().zip(&want).map(|(a, b)| (*a - *b).abs().max_element()).fold(0.0, f32::max);
        assert!(diff < 1e-5, "{rays}² rays: image differs from the mean of shifted plans by {diff}");
        let da = plan.alpha.iter().zip(&want_alpha).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(da < 1e-5, "{rays}² rays: alpha differs by {da}");
        // Merged per pixel: fewer entries than rays² one-ray plans.
        assert!(plan.nnz() < (n as usize) * RenderPlan::build(&marcher, &cam, 0.0).nnz());
    }
}

/// More rays per pixel converge to the pixel's coverage (box filter): along the silhouette, the
/// 2 × 2 plan's alpha is closer to a 16 × 16 plan's than the one-ray plan's is.
#[test]
fn supersampled_alpha_converges_to_pixel_coverage() {
    let grid = spheres_grid(8, 4);
    let cam = camera(48);
    let marcher = Marcher::new(&grid);
    let alpha = |rays| RenderPlan::build_rays(&marcher, &cam, DEFAULT_MIN_WEIGHT, rays).alpha;
    let (a1, a2, a16) = (alpha(1), alpha(2), alpha(16));
    let edge: Vec<usize> = (0..a16.len()).filter(|&p| a16[p] > 0.05 && a16[p] < 0.95).collect();
    assert!(edge.len() > 30, "the spheres have a silhouette ({} partly covered pixels)", edge.len());
    let err = |a: &[f32]| edge.iter().map(|&p| (a[p] - a16[p]).abs()).sum::<f32>() / edge.len() as f32;
    let (e1, e2) = (err(&a1), err(&a2));
    assert!(e2 < 0.6 * e1, "mean |alpha − coverage| on the silhouette: 1 ray {e1}, 2 × 2 rays {e2}");
    // Supersampling only the silhouette pixels does as well there.
    let sil = RenderPlan::build_silhouette(&marcher, &cam, DEFAULT_MIN_WEIGHT, 2);
    let es = err(&sil.alpha);
    assert!(es < 1.1 * e2 + 1e-4, "silhouette-only 2 × 2: {es}, everywhere: {e2}");
}

/// The silhouette plan is, pixel by pixel, exactly the one-ray plan or the `rays²` plan: the
/// latter wherever the centre-ray alphas of the pixel and its 4-neighbours span more than the
/// threshold, the former elsewhere.
#[test]
fn silhouette_plan_supersamples_exactly_the_silhouette_pixels() {
    let t = Preset::tiny();
    let grid = spheres_grid(t.w, t.s);
    let cam = camera(40);
    let marcher = Marcher::new(&grid);
    let one = RenderPlan::build(&marcher, &cam, DEFAULT_MIN_WEIGHT);
    let four = RenderPlan::build_rays(&marcher, &cam, DEFAULT_MIN_WEIGHT, 2);
    let sil = RenderPlan::build_silhouette(&marcher, &cam, DEFAULT_MIN_WEIGHT, 2);
    assert_eq!(RenderPlan::build_silhouette(&marcher, &cam, DEFAULT_MIN_WEIGHT, 1), one);
    let row = |p: &RenderPlan, i: usize| {
        let (b, e) = (p.row_ptr[i] as usize, p.row_ptr[i + 1] as usize);
        (p.voxel[b..e].to_vec(), p.weight[b..e].to_vec(), p.alpha[i])
    };
    let (w, h) = (cam.width as usize, cam.height as usize);
    let mut supersampled = 0;
    for y in 0..h {
        for x in 0..w {
            let mut near = vec![one.alpha[y * w + x]];
            for (dx, dy) in [(-1i64, 0i64), (1, 0), (0, -1), (0, 1)] {
                let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                if (0..w as i64).contains(&xx) && (0..h as i64).contains(&yy) {
                    near.push(one.alpha[yy as usize * w + xx as usize]);
                }
            }
            let span = near.iter().cloned().fold(f32::MIN, f32::max) - near.iter().cloned().fold(f32::MAX, f32::min);
            let i = y * w + x;
            let want = if span > rh_volume::plan::SILHOUETTE_ALPHA_RANGE { &four } else { &one };
            supersampled += (span > rh_volume::plan::SILHOUETTE_ALPHA_RANGE) as usize;
            assert_eq!(row(&sil, i), row(want, i), "pixel ({x}, {y})");
        }
    }
    assert!(supersampled > 20 && supersampled < w * h / 2, "{supersampled} silhouette pixels of {}", w * h);
    assert_eq!(*sil.row_ptr.last().unwrap() as usize, sil.nnz());
}

/// The build's per-pixel candidate boxes (projected box corners) and its boxes clipped to where
/// their density may be nonzero give the same plan as the box BVH traversed per ray through
/// whole boxes ([`Marcher::plain`]): on posed hands framed from several sides at the cpu preset's
/// sizes, with the interpolated field and with voxel opacities, one ray and 2 × 2 rays per pixel,
/// and for a camera among the boxes (where some box reaches behind the camera and the build falls
/// back to the BVH).
#[test]
fn binned_plan_equals_the_bvh_plan() {
    use rh_hand::{HandModel, RootTransform, Side, random_pose};
    let p = Preset::cpu();
    let model = HandModel::load("procedural", Side::Right).unwrap();
    for seed in 0..3u64 {
        let mesh = model.pose(&random_pose(seed), &RootTransform::default());
        let config = GridConfig { interpolate_sdf: seed != 2, ..GridConfig::default() };
        let grid = PrimitiveGrid::build(&[&mesh], p.w, p.s, &config).unwrap();
        let (marcher, plain) = (Marcher::new(&grid), Marcher::plain(&grid));
        // The clipped boxes are smaller than whole ones for most primitives.
        let mut bits = [0u64; 1];
        let clipped = (0..grid.len())
            .filter(|&k| grid.occupied_cells(k, &mut bits).is_none_or(|(lo, hi)| (hi - lo).min_element() < 2.0))
            .count();
        assert!(clipped * 2 > grid.len(), "{clipped} of {} boxes clipped", grid.len());
        let dir = [Vec3::Z, Vec3::new(1.0, 0.3, 0.4), Vec3::new(-0.6, -0.2, 1.0)][seed as usize].normalize();
        let cam = rh_core::Framing::fit(dir, 0.6, Vec3::Y, &mesh.positions, 0.08, 1.0)
            .and_then(|f| f.camera(96, 96))
            .unwrap();
        for rays in [1, 2] {
            let got = RenderPlan::build_rays(&marcher, &cam, DEFAULT_MIN_WEIGHT, rays);
            let want = RenderPlan::build_rays_reference(&plain, &cam, DEFAULT_MIN_WEIGHT, rays);
            assert!(want.alpha.iter().filter(|a| **a > 0.99).count() > 500, "the hand fills part of the image");
            assert!(got == want, "seed {seed}, {rays}² rays: the binned plan differs from the BVH's");
        }
    }
    // A camera inside the spheres' boxes' bounds, looking out through some of them.
    let grid = spheres_grid(8, 4);
    let cam =
        rh_core::Camera::look_at(Vec3::new(0.0, 0.0, 0.0), Vec3::new(0.0, 0.0, -1.0), Vec3::Y, 90.0, 32, 32).unwrap();
    let got = RenderPlan::build(&Marcher::new(&grid), &cam, DEFAULT_MIN_WEIGHT);
    let want = RenderPlan::build_rays_reference(&Marcher::plain(&grid), &cam, DEFAULT_MIN_WEIGHT, 1);
    assert!(got == want && want.nnz() > 0, "camera among the boxes");
}
