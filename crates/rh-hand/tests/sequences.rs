//! Evaluation sequences: determinism, limits, smoothness, and plausible two-hand placement.

mod common;

use common::{left, right};
use glam::Vec3;
use rh_core::TriMesh;
use rh_hand::*;

fn posed(h: &HandInstance) -> TriMesh {
    match h.side {
        Side::Right => right().pose(&h.pose, &h.root),
        Side::Left => left().pose(&h.pose, &h.root),
    }
}

#[test]
fn sequences_are_deterministic_within_limits_and_smooth() {
    for kind in [SequenceKind::Right, SequenceKind::Left, SequenceKind::Both] {
        let s = sequence(kind, 60, 5);
        assert_eq!(s.len(), 60);
        assert_eq!(s, sequence(kind, 60, 5));
        assert_ne!(s, sequence(kind, 60, 6));
        let nh = if kind == SequenceKind::Both { 2 } else { 1 };
        for f in &s {
            assert_eq!(f.hands.len(), nh);
            assert!(f.hands.iter().all(|h| h.pose.is_within_limits()));
        }
        if kind == SequenceKind::Left {
            assert!(s[0].hands[0].side == Side::Left);
        }
        for w in s.windows(2) {
            for (a, b) in w[0].hands.iter().zip(&w[1].hands) {
                let dtheta = a.pose.theta.iter().zip(&b.pose.theta).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max);
                assert!(dtheta < 0.35, "{kind:?}: θ jumps by {dtheta}");
                assert!((a.root.translation - b.root.translation).length() < 0.01);
                assert!(a.root.rotation.angle_between(b.root.rotation) < 0.08);
            }
        }
        // The poses vary over the sequence.
        let first = s[0].hands[0].pose;
        assert!(s.iter().any(|f| (f.hands[0].pose.theta[1] - first.theta[1]).abs() > 0.5));
        // The hand stays near the origin (where the capture rig looks).
        for f in s.iter().step_by(7) {
            for h in &f.hands {
                let c = posed(h).bounds().center();
                assert!(c.length() < 0.12, "{kind:?}: hand centre {c}");
            }
        }
    }
}

fn min_distance(a: &TriMesh, b: &TriMesh) -> f32 {
    // Uniform grid over b's vertices.
    let cell = 0.01f32;
    let key = |p: Vec3| ((p / cell).floor().as_ivec3()).to_array();
    let mut grid: std::collections::HashMap<[i32; 3], Vec<Vec3>> = std::collections::HashMap::new();
    for p in &b.positions {
        grid.entry(key(*p)).or_default().push(*p);
    }
    let mut best = f32::MAX;
    for p in &a.positions {
        let k = key(*p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(v) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        for q in v {
                            best = best.min(p.distance(*q));
                        }
                    }
                }
            }
        }
    }
    best
}

/// Distance between subsampled vertex sets (exact enough to say "within a few cm").
fn coarse_distance(a: &TriMesh, b: &TriMesh) -> f32 {
    let mut best = f32::MAX;
    for p in a.positions.iter().step_by(5) {
        for q in b.positions.iter().step_by(5) {
            best = best.min(p.distance(*q));
        }
    }
    best
}

#[test]
fn two_hands_are_close_but_do_not_interpenetrate() {
    for seed in [1, 2] {
        let s = sequence(SequenceKind::Both, 48, seed);
        for f in s.iter().step_by(3) {
            let (a, b) = (posed(&f.hands[0]), posed(&f.hands[1]));
            let d = min_distance(&a, &b).min(coarse_distance(&a, &b));
            assert!(d > 0.003, "hands {d} m apart (interpenetration)");
            // Close together: within 5 cm somewhere, and overlapping in the camera view (xy).
            assert!(d < 0.05, "hands {d} m apart");
            let (ba, bb) = (a.bounds(), b.bounds());
            assert!(ba.min.x < bb.max.x && bb.min.x < ba.max.x && ba.min.y < bb.max.y && bb.min.y < ba.max.y);
            // Neither mesh's volume changes sign.
            assert!(a.signed_volume() > 0.0 && b.signed_volume() > 0.0);
        }
    }
}
