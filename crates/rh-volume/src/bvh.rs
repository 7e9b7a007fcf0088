//! A bounding-volume hierarchy over the primitives' boxes (their world AABBs), for finding the
//! boxes a ray crosses. Median split on the longest centroid axis, small leaves; the exact
//! oriented-box test happens in [`crate::march`].

use glam::Vec3;
use rh_core::Aabb;

#[derive(Clone, Copy, Debug)]
pub(crate) struct Node {
    pub(crate) bounds: Aabb,
    /// Leaf: first index into `order`; inner: index of the left child (right = left + 1).
    pub(crate) first: u32,
    /// Leaf: number of items (> 0); inner: 0.
    pub(crate) count: u32,
}

/// Median-split build over items with AABBs `bounds` and split points `centers`, leaves of at
/// most `leaf` items; returns the nodes (root first) and the item order the leaves index.
pub(crate) fn build_median_split(bounds: &[Aabb], centers: &[Vec3], leaf: usize) -> (Vec<Node>, Vec<u32>) {
    let mut order: Vec<u32> = (0..bounds.len() as u32).collect();
    let mut nodes = vec![Node { bounds: Aabb::EMPTY, first: 0, count: 0 }];
    let mut stack = vec![(0usize, 0usize, bounds.len())];
    while let Some((ni, lo, hi)) = stack.pop() {
        nodes[ni].bounds = order[lo..hi].iter().fold(Aabb::EMPTY, |b, &i| b.union(bounds[i as usize]));
        if hi - lo <= leaf {
            nodes[ni].first = lo as u32;
            nodes[ni].count = (hi - lo) as u32;
            continue;
        }
        let cb = order[lo..hi].iter().fold(Aabb::EMPTY, |b, &i| b.grow(centers[i as usize]));
        let axis = cb.extent().max_position();
        let mid = (lo + hi) / 2;
        order[lo..hi]
            .select_nth_unstable_by(mid - lo, |a, b| centers[*a as usize][axis].total_cmp(&centers[*b as usize][axis]));
        let left = nodes.len();
        nodes.push(Node { bounds: Aabb::EMPTY, first: 0, count: 0 });
        nodes.push(Node { bounds: Aabb::EMPTY, first: 0, count: 0 });
        nodes[ni].first = left as u32;
        stack.push((left, lo, mid));
        stack.push((left + 1, mid, hi));
    }
    (nodes, order)
}

/// BVH over a list of boxes; indices reported are positions in that list.
#[derive(Clone, Debug)]
pub struct BoxBvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
    /// The boxes in `order`.
    boxes: Vec<Aabb>,
}

const LEAF: usize = 2;

impl BoxBvh {
    pub fn build(boxes: &[Aabb]) -> BoxBvh {
        let centers: Vec<Vec3> = boxes.iter().map(|b| b.center()).collect();
        let (nodes, order) = build_median_split(boxes, &centers, LEAF);
        let boxes = order.iter().map(|&i| boxes[i as usize]).collect();
        BoxBvh { nodes, order, boxes }
    }

    /// Calls `f(i)` exactly for every box whose AABB contains `p` (boundary included).
    pub fn for_each_containing(&self, p: Vec3, mut f: impl FnMut(u32)) {
        if self.order.is_empty() {
            return;
        }
        let inside = |b: &Aabb| p.cmpge(b.min).all() && p.cmple(b.max).all();
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if !inside(&node.bounds) {
                continue;
            }
            if node.count > 0 {
                for j in node.first as usize..(node.first + node.count) as usize {
                    if inside(&self.boxes[j]) {
                        f(self.order[j]);
                    }
                }
            } else if sp + 2 <= stack.len() {
                stack[sp] = node.first;
                stack[sp + 1] = node.first + 1;
                sp += 2;
            }
        }
    }

    /// Calls `f(i)` exactly for every box whose AABB the ray `origin + t·dir`, `t ∈ [t_min, t_max]`, meets.
    pub fn for_each_hit(&self, origin: Vec3, dir: Vec3, t_min: f32, t_max: f32, mut f: impl FnMut(u32)) {
        if self.order.is_empty() {
            return;
        }
        let inv = dir.recip();
        let mut stack = [0u32; 64];
        let mut sp = 1usize;
        while sp > 0 {
            sp -= 1;
            let node = &self.nodes[stack[sp] as usize];
            if node.bounds.intersect(origin, inv, t_min, t_max).is_none() {
                continue;
            }
            if node.count > 0 {
                for j in node.first as usize..(node.first + node.count) as usize {
                    if self.boxes[j].intersect(origin, inv, t_min, t_max).is_some() {
                        f(self.order[j]);
                    }
                }
            } else if sp + 2 <= stack.len() {
                stack[sp] = node.first;
                stack[sp + 1] = node.first + 1;
                sp += 2;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_exactly_the_boxes_brute_force_finds() {
        let mut boxes = Vec::new();
        let mut s = 7u32;
        let mut rnd = || {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            (s >> 8) as f32 / (1u32 << 24) as f32
        };
        for _ in 0..300 {
            let c = Vec3::new(rnd(), rnd(), rnd());
            let e = Vec3::new(rnd(), rnd(), rnd()) * 0.05;
            boxes.push(Aabb { min: c - e, max: c + e });
        }
        let bvh = BoxBvh::build(&boxes);
        for _ in 0..200 {
            let o = Vec3::new(rnd(), rnd(), -1.0);
            let d = (Vec3::new(rnd(), rnd(), 1.0) - o).normalize();
            let mut got = Vec::new();
            bvh.for_each_hit(o, d, 0.0, 10.0, |i| got.push(i));
            got.sort_unstable();
            let want: Vec<u32> = (0..boxes.len() as u32)
                .filter(|&i| boxes[i as usize].intersect(o, d.recip(), 0.0, 10.0).is_some())
                .collect();
            assert_eq!(got, want);
        }
        // Point queries, including points on a box's face (a zero-length ray is not one).
        let mut points: Vec<Vec3> = (0..200).map(|_| Vec3::new(rnd(), rnd(), rnd())).collect();
        points.extend(boxes.iter().take(50).map(|b| Vec3::new(b.min.x, b.center().y, b.max.z)));
        for p in points {
            let mut got = Vec::new();
            bvh.for_each_containing(p, |i| got.push(i));
            got.sort_unstable();
            let want: Vec<u32> = (0..boxes.len() as u32)
                .filter(|&i| p.cmpge(boxes[i as usize].min).all() && p.cmple(boxes[i as usize].max).all())
                .collect();
            assert_eq!(got, want);
        }
    }
}
