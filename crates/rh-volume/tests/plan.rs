//! The render plan against the brute-force marcher, and its transpose against finite differences.

mod common;

use common::{Lcg, camera, two_spheres};
use glam::Vec3;
use rh_core::RgbImage;
use rh_volume::march::Marcher;
use rh_volume::plan::DEFAULT_MIN_WEIGHT;
use rh_volume::reference::render_reference;
use rh_volume::{GridConfig, Preset, PrimitiveGrid, RenderPlan};

#[test]
fn plan_reproduces_the_brute_force_marcher_on_random_slabs() {
    let meshes = two_spheres();
    let refs: Vec<_> = meshes.iter().collect();
    for (w, s) in [(Preset::tiny().w, Preset::tiny().s), (8, 4)] {
        let grid = PrimitiveGrid::build(&refs, w, s, &GridConfig::default()).unwrap();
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
    let meshes = two_spheres();
    let refs: Vec<_> = meshes.iter().collect();
    let t = Preset::tiny();
    let grid = PrimitiveGrid::build(&refs, t.w, t.s, &GridConfig::default()).unwrap();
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
