//! Evaluation sequences: frames of one or two posed hands with smoothly varying roots.
//!
//! Poses move between keyframes every [`KEY_INTERVAL`] frames (smoothstep in θ); keyframes
//! alternate named poses and random poses (seeded). Roots follow slow, seeded sinusoids of
//! rotation (a few tens of degrees) and translation (a few centimetres) around a base
//! placement that keeps the palm centre near the world origin, facing +z.
//!
//! `Both`: one hand over the other. The right hand is in front (+z, towards a camera on +z),
//! its back facing the palm of the left hand 7.5 cm (wrist to wrist) behind it, shifted 6 cm
//! down and 3 cm sideways so the front hand covers the rear palm and the rear fingers rise above
//! it (inter-hand shadows, about 3.5 cm of air between back and palm); both share one root
//! motion so their relative placement is fixed. The rear (left) hand is kept to open poses
//! (flexion ≤ 0.3 rad per joint, thumb CMC ≤ 0.3 rad, palm arch ≤ 0.1 rad, no palmar wrist flexion) so its fingers cannot reach the front
//! hand, and the front hand does not extend backwards (wrist and MCP extension ≤ 0.1 rad).

use glam::{Quat, Vec3};
use serde::{Deserialize, Serialize};

use crate::pose::{POSE_DIM, Pose, RootTransform, Side, finger_base};
use crate::poses::{SplitMix64, random_pose};

/// Frames between pose keyframes.
pub const KEY_INTERVAL: usize = 12;

/// One posed hand in a frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HandInstance {
    pub side: Side,
    pub pose: Pose,
    pub root: RootTransform,
}

/// The hands of one frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    pub hands: Vec<HandInstance>,
}

/// Which hands a sequence shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SequenceKind {
    Right,
    Left,
    Both,
}

/// Named poses used as keyframes (every other keyframe).
const KEY_POSES: [&str; 8] = ["relaxed", "fist", "point", "spread", "pinch", "ok", "thumbs-up", "grasp"];
/// Named poses open enough for the rear hand of `Both`.
const OPEN_POSES: [&str; 3] = ["rest", "relaxed", "spread"];

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Limits every flexion of a pose to `max`, and the thumb's CMC sweep and lift to 0.3 rad.
fn opened(p: &Pose, max: f32) -> Pose {
    let mut t = p.theta;
    for f in 0..4 {
        for k in 1..4 {
            t[finger_base(f) + k] = t[finger_base(f) + k].min(max);
        }
    }
    for v in &mut t[19..21] {
        *v = v.min(max);
    }
    t[16] = t[16].min(0.3);
    t[17] = t[17].min(0.3);
    // No palmar wrist flexion and little palm arch: both swing the fingers forwards.
    t[crate::pose::WRIST_FLEXION] = t[crate::pose::WRIST_FLEXION].min(0.0);
    t[23] = t[23].min(0.1);
    t[24] = t[24].min(0.1);
    Pose { theta: t }
}

/// The front hand of `Both` must not bend backwards (dorsally) into the rear hand: no wrist or
/// MCP extension beyond 0.1 rad.
fn no_extension(p: &Pose) -> Pose {
    let mut t = p.theta;
    t[crate::pose::WRIST_FLEXION] = t[crate::pose::WRIST_FLEXION].max(-0.1);
    for f in 0..4 {
        t[finger_base(f) + 1] = t[finger_base(f) + 1].max(-0.1);
    }
    t[17] = t[17].max(-0.1);
    Pose { theta: t }
}

/// The keyframe poses of one hand track.
fn keyframes(count: usize, rng: &mut SplitMix64, open: bool) -> Vec<Pose> {
    let offset = (rng.next_u64() % 8) as usize;
    (0..count)
        .map(|k| {
            let p = if k % 2 == 0 {
                let names: &[&str] = if open { &OPEN_POSES } else { &KEY_POSES };
                // Only names from the fixed lists above, all known to `Pose::named`.
                Pose::named(names[(k / 2 + offset) % names.len()]).unwrap_or_default()
            } else {
                random_pose(rng.next_u64())
            };
            if open { opened(&p, 0.3) } else { p }
        })
        .collect()
}

fn pose_at(keys: &[Pose], frame: usize) -> Pose {
    let k = frame / KEY_INTERVAL;
    let t = smooth((frame % KEY_INTERVAL) as f32 / KEY_INTERVAL as f32);
    let a = keys[k.min(keys.len() - 1)];
    let b = keys[(k + 1).min(keys.len() - 1)];
    let mut p = a.lerp(&b, t);
    for (i, v) in p.theta.iter_mut().enumerate().take(POSE_DIM) {
        if !v.is_finite() {
            *v = a.theta[i];
        }
    }
    p.clamped()
}

/// Slow seeded root motion: (Euler degrees, translation in metres) at a frame.
struct Motion {
    phase: [f32; 6],
    freq: [f32; 6],
}

impl Motion {
    fn new(rng: &mut SplitMix64) -> Motion {
        Motion {
            phase: std::array::from_fn(|_| rng.uniform(0.0, std::f32::consts::TAU)),
            freq: std::array::from_fn(|_| rng.uniform(0.6, 1.4) * std::f32::consts::TAU / 90.0),
        }
    }
    fn at(&self, f: usize) -> ([f32; 3], Vec3) {
        let s = |k: usize| (self.freq[k] * f as f32 + self.phase[k]).sin();
        ([20.0 * s(0), 25.0 * s(1), 15.0 * s(2)], Vec3::new(0.02 * s(3), 0.015 * s(4), 0.02 * s(5)))
    }
}

/// Palm centre in the canonical frame (the point that the base placement puts at the origin).
const PALM_CENTRE: Vec3 = Vec3::new(0.0, 0.075, 0.0);

fn root(side: Side, euler: [f32; 3], shift: Vec3, local_offset: Vec3) -> RootTransform {
    let r = RootTransform::from_euler_deg(euler, Vec3::ZERO);
    let m = Vec3::new(side.sign(), 1.0, 1.0);
    // The motion is mirrored for a left hand so both tracks look natural.
    let rotation = match side {
        Side::Right => r.rotation,
        Side::Left => {
            let q = r.rotation;
            Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
        }
    };
    let translation = rotation * (local_offset - PALM_CENTRE * Vec3::ONE) + shift * m;
    RootTransform { rotation, translation }
}

/// A sequence of `frames` frames; deterministic in `seed`.
pub fn sequence(kind: SequenceKind, frames: usize, seed: u64) -> Vec<Frame> {
    let mut rng = SplitMix64::new(seed ^ 0x5E0_u64.wrapping_mul(0x9E37_79B9));
    let nkeys = frames / KEY_INTERVAL + 2;
    let motion = Motion::new(&mut rng);
    match kind {
        SequenceKind::Right | SequenceKind::Left => {
            let side = if kind == SequenceKind::Right { Side::Right } else { Side::Left };
            let keys = keyframes(nkeys, &mut rng, false);
            (0..frames)
                .map(|f| {
                    let (e, t) = motion.at(f);
                    Frame {
                        hands: vec![HandInstance { side, pose: pose_at(&keys, f), root: root(side, e, t, Vec3::ZERO) }],
                    }
                })
                .collect()
        }
        SequenceKind::Both => {
            let front: Vec<Pose> = keyframes(nkeys, &mut rng, false).iter().map(no_extension).collect();
            let rear = keyframes(nkeys, &mut rng, true);
            (0..frames)
                .map(|f| {
                    let (e, t) = motion.at(f);
                    let shared = RootTransform::from_euler_deg([0.5 * e[0], 0.5 * e[1], 0.5 * e[2]], t * 0.5);
                    let place = |side: Side, offset: Vec3| {
                        let base = root(side, [0.0; 3], Vec3::ZERO, Vec3::ZERO);
                        RootTransform {
                            rotation: shared.rotation * base.rotation,
                            translation: shared.apply(base.translation + offset),
                        }
                    };
                    Frame {
                        hands: vec![
                            HandInstance {
                                side: Side::Right,
                                pose: pose_at(&front, f),
                                root: place(Side::Right, Vec3::new(0.015, -0.03, 0.0375)),
                            },
                            HandInstance {
                                side: Side::Left,
                                pose: pose_at(&rear, f),
                                root: place(Side::Left, Vec3::new(-0.015, 0.03, -0.0375)),
                            },
                        ],
                    }
                })
                .collect()
        }
    }
}
