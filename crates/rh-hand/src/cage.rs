//! The hand-designed low-poly quad cage of the procedural hand, with skin weights painted on
//! its vertices. Catmull–Clark refinement ([`crate::subdivision`]) turns it into the smooth,
//! closed bind mesh.
//!
//! Layout (right hand, canonical frame): the forearm stump, wrist and palm form one tube of
//! 18-vertex rings along +y (front row on the palm side z > 0, one mid vertex on each side, back
//! row), closed by a grid cap at the forearm end. The top ring of the palm carries a grid cap
//! with four holes; each finger is a tube of 6-vertex rings grown out of one hole and closed by
//! a two-quad cap at the tip. The thumb grows out of a hole in the radial side of the palm.
//! Rings are denser around every joint (one loop before, on and after the joint). Weights step
//! smoothly from bone to bone over ±1.5 cm at the MCPs and ±0.7 of the shorter neighbouring
//! phalanx at PIP/DIP (then smoothed again by subdivision): wide enough that the inner creases
//! of a fist barely fold (≈0.5 % of the triangles), narrow enough that knuckles keep their
//! volume (tested in `tests/procedural.rs`). Ring vertices go round
//! counter-clockwise seen from the tip (local frame u = volar, v = radial, u × v = bone), which
//! makes every quad face outwards.

use glam::Vec3;

use crate::error::Result;
use crate::procedural_joints::{
    J_FOREARM, J_PINKY_CMC, J_RING_CMC, J_THUMB_CMC, J_WRIST, NUM_PROCEDURAL_JOINTS, digit_joints,
};
use crate::subdivision::QuadMesh;
use crate::subject::{Anatomy, Digit};

/// Columns of the palm grid (four finger columns and three gaps).
const NC: usize = 7;
/// Vertices per body ring.
const BODY_RING: usize = 2 * (NC + 1) + 2;
/// Body rows (the last one is the knuckle row that carries the finger holes).
const NR: usize = 8;
/// Rows whose radial front quad is removed for the thumb (rows THUMB_ROW and THUMB_ROW + 1).
const THUMB_ROW: usize = 3;

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

type Weights = Vec<(usize, f32)>;

struct Builder {
    pos: Vec<Vec3>,
    w: Vec<f32>,
    quads: Vec<[u32; 4]>,
}

impl Builder {
    fn add(&mut self, p: Vec3, weights: &Weights) -> u32 {
        self.pos.push(p);
        let mut row = [0f32; NUM_PROCEDURAL_JOINTS];
        for &(j, w) in weights {
            row[j] += w.max(0.0);
        }
        let sum: f32 = row.iter().sum();
        if sum > 0.0 {
            row.iter_mut().for_each(|v| *v /= sum);
        } else {
            row[J_WRIST] = 1.0;
        }
        self.w.extend_from_slice(&row);
        (self.pos.len() - 1) as u32
    }
    fn quad(&mut self, q: [u32; 4]) {
        self.quads.push(q);
    }
    /// Quads between two rings of equal length, skipping the segments in `skip`.
    fn bridge(&mut self, lo: &[u32], hi: &[u32], skip: &[usize]) {
        let n = lo.len();
        for a in 0..n {
            if !skip.contains(&a) {
                let b = (a + 1) % n;
                self.quad([lo[a], lo[b], hi[b], hi[a]]);
            }
        }
    }
}

/// Palm-side weights of a body vertex: forearm ↔ wrist, palm arch (ring, pinky) and thenar.
fn body_weights(p: Vec3, a: &Anatomy) -> Weights {
    let (sx, sy) = (a.sx, a.sy);
    let palm = smoothstep(-0.024 * sy, 0.004 * sy, p.y);
    let arch = smoothstep(0.014 * sy, 0.045 * sy, p.y);
    let pinky = arch * smoothstep(-0.016 * sx, -0.028 * sx, p.x);
    let ring = arch * smoothstep(0.001 * sx, -0.010 * sx, p.x) * (1.0 - pinky);
    let thumb = &a.digits[0];
    let thenar_c = thumb.base + thumb.dirs[0] * (0.2 * thumb.lengths[0]);
    let sigma = 0.014 * a.s;
    let thenar = 0.4 * (-(p - thenar_c).length_squared() / (2.0 * sigma * sigma)).exp();
    let wrist = 1.0 - pinky - ring;
    vec![
        (J_FOREARM, 1.0 - palm),
        (J_WRIST, palm * wrist * (1.0 - thenar)),
        (J_RING_CMC, palm * ring * (1.0 - thenar)),
        (J_PINKY_CMC, palm * pinky * (1.0 - thenar)),
        (J_THUMB_CMC, palm * thenar),
    ]
}

/// Blends `base` (the palm-side weights) into the digit's chain: parent → base joint → second →
/// third joint, with smooth steps of half-width `h[k]` around the joint at arc length `b[k]`.
fn chain_weights(s: f32, base: &Weights, joints: [usize; 3], b: [f32; 3], h: [f32; 3]) -> Weights {
    let t: [f32; 3] = std::array::from_fn(|k| smoothstep(b[k] - h[k], b[k] + h[k], s));
    let mut w: Weights = base.iter().map(|&(j, v)| (j, v * (1.0 - t[0]))).collect();
    w.push((joints[0], t[0] - t[1]));
    w.push((joints[1], t[1] - t[2]));
    w.push((joints[2], t[2]));
    w
}

/// Ring spec of a digit: arc length from the base joint, width and thickness factors.
fn digit_rings(d: &Digit, thumb: bool) -> Vec<(f32, f32, f32)> {
    let [p, m, l] = d.lengths;
    let d1 = 0.2 * m.min(p);
    let d2 = 0.2 * l.min(m);
    let mut r = Vec::new();
    if thumb {
        r.push((0.55 * p, 1.15, 1.15));
        r.push((0.80 * p, 1.05, 1.05));
    } else {
        r.push((0.30 * p, 1.0, 1.0));
        r.push((0.62 * p, 0.97, 0.96));
    }
    r.extend_from_slice(&[
        (p - d1, 0.95, 0.93),
        (p, 1.0, 0.98),
        (p + d1, 0.95, 0.93),
        (p + 0.5 * m, 0.90, 0.88),
        (p + m - d2, 0.88, 0.85),
        (p + m, 0.91, 0.88),
        (p + m + d2, 0.88, 0.84),
        (p + m + 0.55 * l, 0.86, 0.80),
        (p + m + 0.80 * l, 0.76, 0.68),
        (p + m + 0.95 * l, 0.46, 0.42),
    ]);
    r
}

/// Grows a digit tube out of `hole` (6 vertices in tube order) and closes it with a cap.
fn grow_digit(bld: &mut Builder, a: &Anatomy, digit: usize, hole: &[u32], parent_weights: &Weights) {
    let d = &a.digits[digit];
    let thumb = digit == 0;
    let joints = digit_joints(digit);
    let [p, m, _] = d.lengths;
    let bounds = [0.0, p, p + m];
    let half = [0.015 * a.s, 0.70 * m.min(p), 0.70 * d.lengths[2].min(m)];
    // Angles of the hole vertices around the first ring's axis, unwrapped to increase.
    let (c0, dir0) = d.at(digit_rings(d, thumb)[0].0);
    let u0 = (d.volar - dir0 * d.volar.dot(dir0)).normalize();
    let v0 = dir0.cross(u0);
    let hole_c = hole.iter().map(|&i| bld.pos[i as usize]).sum::<Vec3>() / hole.len() as f32;
    let mut phi: Vec<f32> = hole
        .iter()
        .map(|&i| {
            let q = bld.pos[i as usize] - hole_c.lerp(c0, 0.5);
            q.dot(v0).atan2(q.dot(u0))
        })
        .collect();
    for k in 1..phi.len() {
        while phi[k] < phi[k - 1] {
            phi[k] += std::f32::consts::TAU;
        }
    }
    let step = std::f32::consts::TAU / 6.0;
    let offset =
        if thumb { (0..6).map(|k| phi[k] - k as f32 * step).sum::<f32>() / 6.0 } else { -std::f32::consts::FRAC_PI_6 };
    // Outward normal of the hole (Newell), for the thumb's extrusion out of the palm's side.
    let hp: Vec<Vec3> = hole.iter().map(|&i| bld.pos[i as usize]).collect();
    let n_hole = (0..hp.len())
        .map(|k| (hp[k] - hole_c).cross(hp[(k + 1) % hp.len()] - hole_c))
        .sum::<Vec3>()
        .normalize_or_zero();
    let mut prev: Vec<u32> = hole.to_vec();
    let rings = digit_rings(d, thumb);
    for (r, &(s, fw, ft)) in rings.iter().enumerate() {
        // The thumb's first rings are the hole pushed outwards, blending into the digit's axis.
        let (from_hole, push) = match (thumb, r) {
            (true, 0) => (0.55, 0.008 * a.s),
            (true, 1) => (0.2, 0.014 * a.s),
            _ => (0.0, 0.0),
        };
        let (c, dir) = d.at(s);
        let u = (d.volar - dir * d.volar.dot(dir)).normalize();
        let v = dir.cross(u);
        let blend = if thumb { ((r as f32 + 1.0) / 2.0).min(1.0) } else { 1.0 };
        let weights = chain_weights(s, parent_weights, joints, bounds, half);
        let ring: Vec<u32> = (0..6)
            .map(|k| {
                let ang = phi[k] + (offset + k as f32 * step - phi[k]) * blend;
                let q = c + u * (ang.cos() * 0.5 * d.thickness * ft) + v * (ang.sin() * 0.5 * d.width * fw);
                let q = q.lerp(hp[k] + n_hole * push, from_hole);
                bld.add(q, &weights)
            })
            .collect();
        bld.bridge(&prev, &ring, &[]);
        prev = ring;
    }
    let r = &prev;
    bld.quad([r[0], r[1], r[2], r[5]]);
    bld.quad([r[5], r[2], r[3], r[4]]);
}

/// Rows of the body tube: y, half-width, front and back thickness (before scaling).
const ROWS: [(f32, f32, f32, f32); NR - 1] = [
    (-0.062, 0.0265, 0.0200, 0.0200),
    (-0.040, 0.0270, 0.0190, 0.0190),
    (-0.016, 0.0290, 0.0160, 0.0165),
    (0.008, 0.0380, 0.0185, 0.0160),
    (0.030, 0.0455, 0.0200, 0.0155),
    (0.052, 0.0470, 0.0175, 0.0150),
    (0.070, 0.0465, 0.0160, 0.0145),
];

/// Builds the cage (positions, skin weights over the procedural joints, quads).
pub(crate) fn build_cage(a: &Anatomy) -> Result<QuadMesh> {
    let mut bld = Builder { pos: Vec::new(), w: Vec::new(), quads: Vec::new() };
    let (sx, sy, s) = (a.sx, a.sy, a.s);
    // Knuckle row columns from the finger bases: pinky, gap, ring, gap, middle, gap, index.
    let fingers = [4usize, 3, 2, 1];
    let mut top_x = [0f32; NC + 1];
    for (c, &f) in fingers.iter().enumerate() {
        let d = &a.digits[f];
        top_x[2 * c] = d.base.x - 0.45 * d.width;
        top_x[2 * c + 1] = d.base.x + 0.45 * d.width;
    }
    for i in 1..=NC {
        top_x[i] = top_x[i].max(top_x[i - 1] + 0.0015 * s);
    }
    let top_hw = 0.5 * (top_x[NC] - top_x[0]);
    let top_cx = 0.5 * (top_x[NC] + top_x[0]);
    let mut rings: Vec<Vec<u32>> = Vec::new();
    for (j, &(y, hw, tf, tb)) in ROWS.iter().enumerate() {
        let (y, hw, tf, tb) = (y * sy, hw * sx, tf * s, tb * s);
        let k = smoothstep(2.0, 6.5, j as f32);
        let cx = top_cx * k;
        let xs: Vec<f32> = (0..=NC)
            .map(|i| {
                let uni = -1.0 + 2.0 * i as f32 / NC as f32;
                let top = (top_x[i] - top_cx) / top_hw;
                cx + hw * (uni + (top - uni) * k)
            })
            .collect();
        let prof = |x: f32| (1.0 - ((x - cx) / (hw * 1.12)).powi(2)).max(0.05).powf(0.45);
        let mut ring = Vec::with_capacity(BODY_RING);
        for &x in &xs {
            let p = Vec3::new(x, y, tf * prof(x));
            ring.push(bld.add(p, &body_weights(p, a)));
        }
        let thenar = if (THUMB_ROW..=THUMB_ROW + 2).contains(&j) { 0.006 * sx } else { 0.0 };
        let pr = Vec3::new(cx + hw * 1.08 + thenar, y, 0.15 * (tf - tb));
        ring.push(bld.add(pr, &body_weights(pr, a)));
        for &x in xs.iter().rev() {
            let p = Vec3::new(x, y, -tb * prof(x));
            ring.push(bld.add(p, &body_weights(p, a)));
        }
        let pl = Vec3::new(cx - hw * 1.06, y, 0.15 * (tf - tb));
        ring.push(bld.add(pl, &body_weights(pl, a)));
        rings.push(ring);
    }
    // Knuckle row: front (raised web on the palm side), back, side mids.
    let mcp_y = |x: f32| {
        // Interpolate the MCP height between fingers.
        let b: Vec<Vec3> = fingers.iter().map(|&f| a.digits[f].base).collect();
        if x <= b[0].x {
            return b[0].y;
        }
        for w in b.windows(2) {
            if x <= w[1].x {
                let t = (x - w[0].x) / (w[1].x - w[0].x);
                return w[0].y + (w[1].y - w[0].y) * t;
            }
        }
        b[3].y
    };
    let finger_half_t = |x: f32| {
        let f =
            fingers.iter().min_by(|&&p, &&q| (a.digits[p].base.x - x).abs().total_cmp(&(a.digits[q].base.x - x).abs()));
        // `fingers` is non-empty, so min_by returns Some.
        f.map(|&f| 0.5 * a.digits[f].thickness).unwrap_or(0.01)
    };
    let web_weights = |p: Vec3, fs: &[usize]| -> Weights {
        let mut w: Weights = Vec::new();
        let share = 1.0 / fs.len() as f32;
        let base = body_weights(p, a);
        for &f in fs {
            let d = &a.digits[f];
            let sarc = (p - d.base).dot(d.dirs[0]);
            let t = smoothstep(-0.008 * s, 0.016 * s, sarc);
            w.extend(base.iter().map(|&(j, v)| (j, v * (1.0 - t) * share)));
            w.push((digit_joints(f)[0], t * share));
        }
        w
    };
    // Vertex column i of the knuckle row is an edge of the hole of finger column i / 2.
    let column_fingers = |i: usize| -> Vec<usize> { vec![fingers[(i / 2).min(3)]] };
    let mut top = Vec::with_capacity(BODY_RING);
    for (i, &x) in top_x.iter().enumerate() {
        let p = Vec3::new(x, mcp_y(x) + 0.010 * s, finger_half_t(x) * 1.05);
        top.push(bld.add(p, &web_weights(p, &column_fingers(i))));
    }
    let idx_mid = Vec3::new(top_x[NC] + 0.004 * s, mcp_y(top_x[NC]) + 0.004 * s, 0.0);
    top.push(bld.add(idx_mid, &web_weights(idx_mid, &[1])));
    for (i, &x) in top_x.iter().enumerate().rev() {
        let p = Vec3::new(x, mcp_y(x) - 0.003 * s, -finger_half_t(x) * 1.0);
        top.push(bld.add(p, &web_weights(p, &column_fingers(i))));
    }
    let pinky_mid = Vec3::new(top_x[0] - 0.004 * s, mcp_y(top_x[0]) + 0.002 * s, 0.0);
    top.push(bld.add(pinky_mid, &web_weights(pinky_mid, &[4])));
    rings.push(top);
    // Body tube; the thumb hole removes segment NC (front radial → radial mid) of two rows.
    for j in 0..NR - 1 {
        let skip: Vec<usize> = if j == THUMB_ROW || j == THUMB_ROW + 1 { vec![NC] } else { vec![] };
        let (lo, hi) = (rings[j].clone(), rings[j + 1].clone());
        bld.bridge(&lo, &hi, &skip);
    }
    let f = |ring: &Vec<u32>, i: usize| ring[i];
    let b = |ring: &Vec<u32>, i: usize| ring[NC + 2 + (NC - i)];
    let (r_mid, l_mid) = (NC + 1, BODY_RING - 1);
    // Bottom cap: interior mid row.
    let r0 = rings[0].clone();
    let mut mid0 = vec![r0[l_mid]];
    for i in 1..NC {
        let p = (bld.pos[f(&r0, i) as usize] + bld.pos[b(&r0, i) as usize]) * 0.5 - Vec3::Y * 0.004 * s;
        mid0.push(bld.add(p, &vec![(J_FOREARM, 1.0)]));
    }
    mid0.push(r0[r_mid]);
    for i in 0..NC {
        bld.quad([f(&r0, i), mid0[i], mid0[i + 1], f(&r0, i + 1)]);
        bld.quad([mid0[i], b(&r0, i), b(&r0, i + 1), mid0[i + 1]]);
    }
    // Top cap with the four finger holes (columns 0, 2, 4, 6); gaps are webs.
    let rt = rings[NR - 1].clone();
    let mut mid_t = vec![rt[l_mid]];
    for (i, &x) in top_x.iter().enumerate().take(NC).skip(1) {
        let p = Vec3::new(x, mcp_y(x) + 0.011 * s, 0.0);
        mid_t.push(bld.add(p, &web_weights(p, &column_fingers(i))));
    }
    mid_t.push(rt[r_mid]);
    for i in (1..NC).step_by(2) {
        bld.quad([f(&rt, i), f(&rt, i + 1), mid_t[i + 1], mid_t[i]]);
        bld.quad([mid_t[i], mid_t[i + 1], b(&rt, i + 1), b(&rt, i)]);
    }
    for (c, &fi) in fingers.iter().enumerate() {
        let i = 2 * c;
        let hole = [f(&rt, i), f(&rt, i + 1), mid_t[i + 1], b(&rt, i + 1), b(&rt, i), mid_t[i]];
        let parent = body_weights(a.digits[fi].base, a);
        grow_digit(&mut bld, a, fi, &hole, &parent);
    }
    // Thumb hole: boundary of the two removed quads in their orientation.
    let (t0, t1, t2) = (&rings[THUMB_ROW], &rings[THUMB_ROW + 1], &rings[THUMB_ROW + 2]);
    let hole = [f(t0, NC), t0[r_mid], t1[r_mid], t2[r_mid], f(t2, NC), f(t1, NC)];
    let parent = vec![(J_WRIST, 1.0)];
    grow_digit(&mut bld, a, 0, &hole, &parent);
    Ok(QuadMesh::cage(bld.pos, bld.w, NUM_PROCEDURAL_JOINTS, bld.quads))
}
