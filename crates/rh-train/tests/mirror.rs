//! One network serves both hands because a left hand is the right one mirrored (`crate::model`):
//! the placed primitives of a left hand at θ must be the mirror images of the right hand's at θ
//! (centre `M·c`, frame `M·R` column by column), so that every local direction the teacher
//! sees, `Rᵀ·ω`, is the same for a mirrored scene, and so must their voxel densities be.

use glam::{Mat3, Vec3};
use rh_hand::{HandModel, Pose, RootTransform, Side, SubjectParams};
use rh_volume::HandTemplate;

#[test]
fn a_left_hands_placed_primitives_mirror_the_right_hands() {
    let subject = SubjectParams::default_subject();
    let (r, l) = (HandModel::procedural(&subject, Side::Right), HandModel::procedural(&subject, Side::Left));
    let m = Mat3::from_diagonal(Vec3::new(-1.0, 1.0, 1.0));
    let (tr, tl) =
        (rh_infer::frame::hand_template(&r, 16, 4).unwrap(), rh_infer::frame::hand_template(&l, 16, 4).unwrap());
    for pose in ["rest", "fist", "pinch"] {
        let theta = Pose::named(pose).unwrap();
        let (mr, ml) = (r.pose(&theta, &RootTransform::IDENTITY), l.pose(&theta, &RootTransform::IDENTITY));
        let (gr, gl) = (HandTemplate::place(&[&tr], &[&mr]).unwrap(), HandTemplate::place(&[&tl], &[&ml]).unwrap());
        assert_eq!(gr.valid, gl.valid, "{pose}: the same slots are valid");
        let (mut worst_c, mut worst_r, mut worst_dir) = (0.0f32, 0.0f32, 0.0f32);
        let omega = Vec3::new(0.3, 0.8, -0.52).normalize();
        for (p, q) in gr.primitives.iter().zip(&gl.primitives) {
            assert_eq!(p.slot, q.slot);
            worst_c = worst_c.max((m * p.center - q.center).length());
            let want = m * p.rotation;
            worst_r = worst_r.max((0..3).map(|i| (want.col(i) - q.rotation.col(i)).length()).fold(0.0, f32::max));
            // The teacher's local light direction for a mirrored light.
            let (a, b) = (p.rotation.transpose() * omega, q.rotation.transpose() * (m * omega));
            worst_dir = worst_dir.max((a - b).length());
        }
        assert!(worst_c < 1e-4, "{pose}: centres differ from the mirror image by {worst_c} m");
        assert!(worst_r < 1e-3, "{pose}: frames differ from the mirror image by {worst_r}");
        assert!(worst_dir < 1e-3, "{pose}: local light directions differ by {worst_dir}");
        // Densities (σ, up to thousands per metre): the same up to float rounding, which a few
        // voxels on steep ramps of a bent pose amplify (measured: none at rest, 3 of 16384 more
        // than 1 % apart in a fist, mean |Δσ| / mean σ 3e-5).
        let rel = |(a, b): (&f32, &f32)| (a - b).abs() / (1.0 + a.abs().max(b.abs()));
        let apart = gr.opacity.iter().zip(&gl.opacity).filter(|&p| rel(p) > 0.01).count();
        let mean = gr.opacity.iter().zip(&gl.opacity).map(|(a, b)| (a - b).abs()).sum::<f32>()
            / gr.opacity.iter().map(|a| a.abs()).sum::<f32>();
        assert!(gr.opacity.iter().filter(|a| **a > 1.0).count() > 3000, "{pose}: the hand is occupied");
        assert!(apart <= gr.opacity.len() / 1000, "{pose}: {apart} voxels more than 1 % apart");
        assert!(mean < 1e-4, "{pose}: densities differ from the mirror image by {mean} on average");
        if pose == "rest" {
            let worst = gr.opacity.iter().zip(&gl.opacity).map(rel).fold(0.0, f32::max);
            assert!(worst < 1e-3, "rest: densities differ by {worst} (relative)");
        }
    }
}
