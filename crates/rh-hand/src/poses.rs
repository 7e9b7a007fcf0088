//! Named poses, the random pose sampler and the small deterministic PRNG they use.
//!
//! Named poses are hand-tuned θ vectors (radians, within the limits of [`crate::pose`]).
//! `random_pose(seed)` draws plausible poses: one global curl shared by the fingers plus a
//! per-finger deviation, flexion correlated along each finger (PIP follows MCP, DIP follows
//! PIP), less abduction when a finger is curled, a thumb that opposes more when the fingers
//! close, and small wrist angles; the result is clamped into the limits.

use crate::error::{HandError, Result};
use crate::pose::{POSE_DIM, Pose, THUMB_BASE, WRIST_DEVIATION, WRIST_FLEXION, finger_base};

pub use rh_core::rng::SplitMix64;

const NAMED: [&str; 11] =
    ["rest", "fist", "point", "pinch", "ok", "spread", "thumbs-up", "grasp", "relaxed", "victory", "claw"];

/// Names accepted by [`Pose::named`].
pub fn pose_names() -> &'static [&'static str] {
    &NAMED
}

/// Sets finger `f` (0 index … 3 pinky): abduction, MCP, PIP, DIP.
fn finger(t: &mut [f32; POSE_DIM], f: usize, v: [f32; 4]) {
    t[finger_base(f)..finger_base(f) + 4].copy_from_slice(&v);
}

/// Sets the thumb: CMC flexion, CMC abduction, CMC twist, MCP, IP.
fn thumb(t: &mut [f32; POSE_DIM], v: [f32; 5]) {
    t[THUMB_BASE..THUMB_BASE + 5].copy_from_slice(&v);
}

const CURLED: [f32; 4] = [0.0, 1.50, 1.75, 0.95];

impl Pose {
    /// A named pose (see [`pose_names`]).
    pub fn named(name: &str) -> Result<Pose> {
        let mut t = [0.0f32; POSE_DIM];
        match name {
            "rest" => {}
            "fist" => {
                for f in 0..4 {
                    finger(&mut t, f, CURLED);
                }
                thumb(&mut t, [0.1, 0.35, 0.1, 0.6, 0.9]);
                t[23] = 0.15;
                t[24] = 0.3;
            }
            "point" => {
                finger(&mut t, 0, [0.05, 0.0, 0.05, 0.0]);
                for f in 1..4 {
                    finger(&mut t, f, CURLED);
                }
                thumb(&mut t, [0.1, 0.35, 0.1, 0.6, 0.9]);
                t[24] = 0.2;
            }
            "pinch" => {
                finger(&mut t, 0, [0.0, 0.75, 0.85, 0.40]);
                finger(&mut t, 1, [0.0, 0.35, 0.45, 0.25]);
                finger(&mut t, 2, [0.0, 0.30, 0.45, 0.25]);
                finger(&mut t, 3, [0.0, 0.25, 0.45, 0.25]);
                thumb(&mut t, [0.2, 0.4, 0.0, 0.1, 0.35]);
            }
            "ok" => {
                finger(&mut t, 0, [0.0, 0.80, 1.00, 0.55]);
                finger(&mut t, 1, [0.05, 0.15, 0.15, 0.05]);
                finger(&mut t, 2, [0.12, 0.12, 0.15, 0.05]);
                finger(&mut t, 3, [0.25, 0.10, 0.15, 0.05]);
                thumb(&mut t, [0.2, 0.4, 0.0, 0.1, 0.05]);
            }
            "spread" => {
                finger(&mut t, 0, [0.32, -0.05, 0.0, 0.0]);
                finger(&mut t, 1, [0.03, -0.05, 0.0, 0.0]);
                finger(&mut t, 2, [0.20, -0.05, 0.0, 0.0]);
                finger(&mut t, 3, [0.50, -0.05, 0.0, 0.0]);
                thumb(&mut t, [-0.35, 0.2, 0.0, 0.0, 0.0]);
            }
            "thumbs-up" => {
                for f in 0..4 {
                    finger(&mut t, f, CURLED);
                }
                thumb(&mut t, [0.35, -0.2, 0.0, 0.0, 0.0]);
                t[24] = 0.3;
            }
            "grasp" => {
                finger(&mut t, 0, [0.05, 0.75, 0.85, 0.45]);
                finger(&mut t, 1, [0.0, 0.80, 0.90, 0.50]);
                finger(&mut t, 2, [0.05, 0.85, 0.90, 0.50]);
                finger(&mut t, 3, [0.1, 0.90, 0.90, 0.50]);
                thumb(&mut t, [0.2, 0.6, 0.3, 0.3, 0.2]);
                t[23] = 0.1;
                t[24] = 0.25;
            }
            "relaxed" => {
                finger(&mut t, 0, [0.05, 0.20, 0.30, 0.15]);
                finger(&mut t, 1, [0.0, 0.25, 0.40, 0.20]);
                finger(&mut t, 2, [0.05, 0.30, 0.45, 0.25]);
                finger(&mut t, 3, [0.1, 0.35, 0.50, 0.30]);
                thumb(&mut t, [0.1, 0.3, 0.2, 0.15, 0.15]);
            }
            "victory" => {
                finger(&mut t, 0, [0.25, 0.0, 0.0, 0.0]);
                finger(&mut t, 1, [-0.2, 0.0, 0.0, 0.0]);
                finger(&mut t, 2, CURLED);
                finger(&mut t, 3, CURLED);
                thumb(&mut t, [0.1, 0.35, 0.1, 0.6, 0.9]);
                t[24] = 0.25;
            }
            "claw" => {
                for f in 0..4 {
                    finger(&mut t, f, [0.1 * f as f32, 0.1, 1.30, 1.10]);
                }
                thumb(&mut t, [0.3, 0.5, 0.3, 0.5, 0.8]);
            }
            _ => {
                return Err(HandError::Unknown { kind: "pose".into(), name: name.into(), expected: NAMED.join(", ") });
            }
        }
        Ok(Pose { theta: t })
    }
}

/// A plausible random pose within the limits; deterministic in `seed`.
pub fn random_pose(seed: u64) -> Pose {
    let mut rng = SplitMix64::new(seed ^ 0xA5A5_5A5A_1234_5678);
    let mut t = [0.0f32; POSE_DIM];
    let global = rng.next_f32().powf(0.8);
    let mut mean_curl = 0.0;
    for f in 0..4 {
        // Neighbouring fingers are coupled through the shared global curl.
        let c = (global + 0.25 * rng.normal()).clamp(0.0, 1.0);
        mean_curl += c / 4.0;
        let mcp = c * 1.45 + 0.12 * rng.normal();
        let pip = c * 1.7 + 0.15 * rng.normal();
        let dip = 0.6 * pip + 0.1 * rng.normal();
        let abd = (1.0 - c) * (0.12 + 0.12 * rng.normal()) * if f == 1 { 0.3 } else { 1.0 };
        finger(&mut t, f, [abd, mcp, pip, dip]);
    }
    let opp = (mean_curl + 0.3 * rng.normal()).clamp(0.0, 1.0);
    thumb(
        &mut t,
        [
            -0.2 + 0.8 * opp + 0.1 * rng.normal(),
            0.1 + 0.5 * rng.next_f32(),
            0.5 * opp + 0.1 * rng.normal(),
            0.5 * opp + 0.15 * rng.normal(),
            0.5 * opp + 0.2 * rng.normal(),
        ],
    );
    t[WRIST_FLEXION] = 0.25 * rng.normal();
    t[WRIST_DEVIATION] = 0.1 * rng.normal();
    t[23] = 0.2 * mean_curl;
    t[24] = 0.4 * mean_curl;
    Pose { theta: t }.clamped()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_named_pose_is_within_limits() {
        for n in pose_names() {
            let p = Pose::named(n).unwrap();
            assert!(p.is_within_limits(), "{n}");
        }
        assert!(Pose::named("nope").is_err());
        assert_eq!(Pose::named("rest").unwrap(), Pose::rest());
    }

    #[test]
    fn random_poses_are_deterministic_varied_and_within_limits() {
        assert_eq!(random_pose(7), random_pose(7));
        assert_ne!(random_pose(7), random_pose(8));
        let poses: Vec<Pose> = (0..200).map(random_pose).collect();
        assert!(poses.iter().all(Pose::is_within_limits));
        // Flexion within a finger is positively correlated (MCP vs PIP of the index).
        let xs: Vec<f32> = poses.iter().map(|p| p.theta[1]).collect();
        let ys: Vec<f32> = poses.iter().map(|p| p.theta[2]).collect();
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        let (mx, my) = (mean(&xs), mean(&ys));
        let cov: f32 = xs.iter().zip(&ys).map(|(x, y)| (x - mx) * (y - my)).sum();
        let vx: f32 = xs.iter().map(|x| (x - mx).powi(2)).sum();
        let vy: f32 = ys.iter().map(|y| (y - my).powi(2)).sum();
        assert!(cov / (vx * vy).sqrt() > 0.6, "{}", cov / (vx * vy).sqrt());
        // The sampler covers open and closed hands.
        assert!(xs.iter().any(|&x| x < 0.2) && xs.iter().any(|&x| x > 1.2));
    }
}
