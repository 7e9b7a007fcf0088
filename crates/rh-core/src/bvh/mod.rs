//! A bounding volume hierarchy over triangles, for closest-hit and any-hit (shadow) ray queries.
//!
//! Build: binned surface-area heuristic (16 bins per axis on the triangle centroids; cost =
//! 1 + Σ_children area(child)/area(parent)·count(child), a leaf costs its triangle count), with
//! large subtrees built in parallel by `rayon::join`. The tree is then flattened depth first
//! (the left child follows its parent; the right child's index is stored), and the triangles are
//! stored in leaf order as (v0, e1 = v1 − v0, e2 = v2 − v0) for the Möller–Trumbore test.
//!
//! Traversal is ordered: at an interior node both child boxes are tested and the nearer one is
//! visited first; the closest-hit query shrinks `t_max` as hits are found. Many any-hit rays at
//! once go through [`TriangleBvh::occluded_rays`] (the `stream` module: a ray stream with an AVX2
//! filter), which on a tree declared closed ([`TriangleBvh::set_closed`]) also culls what faces
//! away from a ray, using a cone bounding each node's triangle normals.
//!
//! Hits report barycentrics of corners 1 and 2: the hit point is
//! `(1 − b1 − b2)·p0 + b1·p1 + b2·p2` for the triangle's corners in mesh order. A hit is accepted
//! for `t_min < t < t_max` and barycentrics in [0, 1] (edges inclusive, so a ray through a shared
//! edge hits one of the two triangles: watertight enough for closed meshes).

use glam::Vec3;

use crate::{Aabb, Ray, TriMesh};

mod stream;

/// A ray-triangle intersection.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit (distance when the ray direction is unit length).
    pub t: f32,
    /// Index of the triangle in the mesh the BVH was built from.
    pub triangle: u32,
    /// Barycentric weight of corner 1.
    pub b1: f32,
    /// Barycentric weight of corner 2.
    pub b2: f32,
}

#[derive(Clone, Copy, Debug)]
struct Node {
    min: Vec3,
    max: Vec3,
    /// Leaf: first triangle (in leaf order). Interior: index of the right child.
    offset: u32,
    /// Leaf: number of triangles (> 0). Interior: 0.
    count: u32,
}

#[derive(Clone, Copy, Debug)]
struct Tri {
    v0: Vec3,
    e1: Vec3,
    e2: Vec3,
}

/// A flattened triangle BVH (see the module doc).
#[derive(Clone, Debug)]
pub struct TriangleBvh {
    nodes: Vec<Node>,
    tris: Vec<Tri>,
    /// Original triangle index of each stored triangle.
    ids: Vec<u32>,
    /// Per node: a cone bounding the normals of its triangles.
    cones: Vec<Cone>,
    /// The triangles form closed, outward-oriented surfaces ([`TriangleBvh::set_closed`]).
    closed: bool,
}

/// Bounds of the unit normals `n̂ = e1 × e2 / |e1 × e2|` of a node's triangles: each within `θ`
/// of `axis`, with `θ < 90°`, stored as `sin θ`; `sin = NO_CONE` when there is no such bound.
/// Every triangle shows its back along a unit direction `d` (`n̂·d > 0` for all) when
/// `φ + θ < 90°`, `φ` the angle between `d` and the axis, i.e. when `axis·d > sin θ`; `NO_CONE`
/// is above any cosine.
#[derive(Clone, Copy, Debug)]
struct Cone {
    axis: Vec3,
    cos: f32,
    sin: f32,
}

const NO_CONE: f32 = 2.0;

impl Cone {
    const NONE: Cone = Cone { axis: Vec3::ZERO, cos: 0.0, sin: NO_CONE };

    /// The cone about `axis` (unit) of the half-angle with cosine `cos` and sine `sin`, widened by
    /// a thousandth of a radian against rounding (the bound errs on the side of not culling), or
    /// none from 90° on. No trigonometry: the widening is a rotation by the angle's sum formulas.
    fn new(axis: Vec3, cos: f32, sin: f32) -> Cone {
        const C: f32 = 0.999_999_5; // cos 10⁻³
        const S: f32 = 1e-3; // sin 10⁻³ (to f32 precision)
        let (c, s) = (cos * C - sin * S, sin * C + cos * S);
        // (NaN fails the comparison too.)
        if c.is_nan() || c <= 0.0 || !axis.is_finite() {
            return Cone::NONE;
        }
        Cone { axis, cos: c, sin: s }
    }

    /// A cone holding both (none if either is none): about the normalised sum of the axes, with
    /// the half-angle reaching the farther child cone's edge (`φ + θ`, `φ` the angle to its axis).
    fn union(a: Cone, b: Cone) -> Cone {
        if a.sin == NO_CONE || b.sin == NO_CONE {
            return Cone::NONE;
        }
        let axis = (a.axis + b.axis).normalize_or_zero();
        if axis == Vec3::ZERO {
            return Cone::NONE;
        }
        let reach = |k: Cone| {
            let c = axis.dot(k.axis).clamp(-1.0, 1.0);
            let s = (1.0 - c * c).max(0.0).sqrt();
            (c * k.cos - s * k.sin, s * k.cos + c * k.sin)
        };
        let ((ca, sa), (cb, sb)) = (reach(a), reach(b));
        // φ + θ < 270°, so past 90° the cosine is ≤ 0 and `new` gives none.
        let (cos, sin) = if ca <= cb { (ca, sa) } else { (cb, sb) };
        Cone::new(axis, cos, sin)
    }

    /// The cone of a leaf's triangles (degenerate ones, which no ray hits, ignored).
    fn of(tris: &[Tri]) -> Cone {
        let normals = || tris.iter().map(|t| t.e1.cross(t.e2).normalize_or_zero()).filter(|n| *n != Vec3::ZERO);
        let axis = normals().sum::<Vec3>().normalize_or_zero();
        if axis == Vec3::ZERO {
            return Cone::NONE;
        }
        let cos = normals().map(|n| axis.dot(n)).fold(1.0f32, f32::min).clamp(-1.0, 1.0);
        Cone::new(axis, cos, (1.0 - cos * cos).max(0.0).sqrt())
    }
}

const BINS: usize = 16;
const MAX_LEAF: usize = 8;
const PARALLEL_THRESHOLD: usize = 4096;

struct PrimInfo {
    bounds: Aabb,
    centroid: Vec3,
}

enum BuildNode {
    Leaf { bounds: Aabb, first: usize, count: usize },
    Inner { bounds: Aabb, left: Box<BuildNode>, right: Box<BuildNode> },
}

/// Möller–Trumbore: `(t, b1, b2)` when the ray hits the triangle `(v0, v0 + e1, v0 + e2)` with
/// `t_min < t < t_max`.
#[inline(always)]
fn intersect_tri(o: Vec3, d: Vec3, v0: Vec3, e1: Vec3, e2: Vec3, t_min: f32, t_max: f32) -> Option<(f32, f32, f32)> {
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - v0;
    let b1 = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&b1) {
        return None;
    }
    let q = s.cross(e1);
    let b2 = d.dot(q) * inv;
    if b2 < 0.0 || b1 + b2 > 1.0 {
        return None;
    }
    let t = e2.dot(q) * inv;
    (t > t_min && t < t_max).then_some((t, b1, b2))
}

/// The plain reference: tests every triangle of `mesh` and keeps the closest hit.
pub fn intersect_brute_force(mesh: &TriMesh, ray: &Ray, t_min: f32, t_max: f32) -> Option<Hit> {
    let mut best: Option<Hit> = None;
    let mut t_max = t_max;
    for i in 0..mesh.triangles.len() {
        let [a, b, c] = mesh.corners(i);
        if let Some((t, b1, b2)) = intersect_tri(ray.origin, ray.dir, a, b - a, c - a, t_min, t_max) {
            t_max = t;
            best = Some(Hit { t, triangle: i as u32, b1, b2 });
        }
    }
    best
}

impl TriangleBvh {
    /// Builds the BVH over the triangles of `mesh` (indices must be valid: see
    /// [`TriMesh::validate`]; out-of-range indices panic).
    pub fn new(mesh: &TriMesh) -> TriangleBvh {
        let corners: Vec<[Vec3; 3]> = (0..mesh.triangles.len()).map(|i| mesh.corners(i)).collect();
        TriangleBvh::from_triangles(&corners)
    }

    /// Builds the BVH over a triangle soup; triangle `i` of the soup is reported as `i`.
    pub fn from_triangles(corners: &[[Vec3; 3]]) -> TriangleBvh {
        let info: Vec<PrimInfo> = corners
            .iter()
            .map(|c| {
                let bounds = Aabb::from_points(c.iter());
                PrimInfo { bounds, centroid: bounds.center() }
            })
            .collect();
        let mut order: Vec<u32> = (0..corners.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * corners.len());
        if !corners.is_empty() {
            let root = build(&info, &mut order, 0);
            flatten(&root, &mut nodes);
        }
        let tris = order
            .iter()
            .map(|&i| {
                let [a, b, c] = corners[i as usize];
                Tri { v0: a, e1: b - a, e2: c - a }
            })
            .collect();
        let mut bvh = TriangleBvh { nodes, tris, ids: order, cones: Vec::new(), closed: false };
        bvh.compute_cones();
        bvh
    }

    /// Declares that the triangles form closed, consistently outward-oriented surfaces (each edge
    /// shared by two triangles in opposite directions, positive enclosed volume: what
    /// [`TriMesh::bounds_solids`] checks). Then a ray from a
    /// point outside every solid that hits anything first enters a solid through a triangle
    /// facing it, so [`TriangleBvh::occluded_rays`] may skip triangles and whole subtrees that
    /// face away from the rays. [`TriangleBvh::refit`] keeps the claim only while the enclosed
    /// volume stays positive (a mirroring pose would turn every triangle inside out).
    pub fn set_closed(&mut self, closed: bool) {
        self.closed = closed;
    }

    /// Whether [`TriangleBvh::set_closed`] holds.
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Normal cones of every node, children before parents.
    fn compute_cones(&mut self) {
        self.cones.clear();
        self.cones.resize(self.nodes.len(), Cone::NONE);
        for i in (0..self.nodes.len()).rev() {
            let n = self.nodes[i];
            self.cones[i] = if n.count > 0 {
                Cone::of(&self.tris[n.offset as usize..(n.offset + n.count) as usize])
            } else {
                Cone::union(self.cones[i + 1], self.cones[n.offset as usize])
            };
        }
    }

    /// Moves the triangles to `corners` (indexed by original triangle, as the soup or mesh the
    /// tree was built from) and recomputes every node's bounds, keeping the tree: for a mesh that
    /// deforms (a posed hand) this costs a pass over the triangles instead of a build; the tree
    /// only loses some quality where the deformation moves triangles far apart. Hits are exact
    /// whatever the tree. Fails when `corners` has another triangle count.
    pub fn refit(&mut self, corners: &[[Vec3; 3]]) -> crate::Result<()> {
        if corners.len() != self.tris.len() {
            return Err(crate::CoreError::Mismatch {
                what: format!("refit with {} triangles, the BVH holds {}", corners.len(), self.tris.len()),
            });
        }
        for (tri, &id) in self.tris.iter_mut().zip(&self.ids) {
            let [a, b, c] = corners[id as usize];
            *tri = Tri { v0: a, e1: b - a, e2: c - a };
        }
        // Depth-first order: children follow their parent, so a reverse pass sees them first.
        for i in (0..self.nodes.len()).rev() {
            let n = self.nodes[i];
            let (min, max) = if n.count > 0 {
                let tris = &self.tris[n.offset as usize..(n.offset + n.count) as usize];
                tris.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(lo, hi), t| {
                    let (b, c) = (t.v0 + t.e1, t.v0 + t.e2);
                    (lo.min(t.v0).min(b).min(c), hi.max(t.v0).max(b).max(c))
                })
            } else {
                let (l, r) = (self.nodes[i + 1], self.nodes[n.offset as usize]);
                (l.min.min(r.min), l.max.max(r.max))
            };
            self.nodes[i].min = min;
            self.nodes[i].max = max;
        }
        self.compute_cones();
        // Σ v0·(e1 × e2) = 6 × the enclosed volume.
        self.closed &= self.tris.iter().map(|t| t.v0.dot(t.e1.cross(t.e2))).sum::<f32>() > 0.0;
        Ok(())
    }

    /// One BVH over the triangles of `parts` in order: triangle `i` of part `k` is reported as
    /// `i` plus the triangle counts of the parts before it (as [`TriMesh::append`] numbers a
    /// concatenated mesh). The parts' trees become subtrees of a balanced top.
    pub fn concat(parts: Vec<TriangleBvh>) -> TriangleBvh {
        let mut parts: Vec<TriangleBvh> = parts.into_iter().filter(|p| !p.nodes.is_empty()).collect();
        let mut base = 0u32;
        for p in &mut parts {
            p.ids.iter_mut().for_each(|i| *i += base);
            base += p.tris.len() as u32;
        }
        fn merge(mut parts: Vec<TriangleBvh>) -> TriangleBvh {
            if parts.len() <= 1 {
                return parts.pop().unwrap_or_else(|| TriangleBvh::from_triangles(&[]));
            }
            let right = merge(parts.split_off(parts.len() / 2));
            let left = merge(parts);
            let (l0, r0) = (&left.nodes[0], &right.nodes[0]);
            let mut nodes = Vec::with_capacity(1 + left.nodes.len() + right.nodes.len());
            nodes.push(Node { min: l0.min.min(r0.min), max: l0.max.max(r0.max), offset: 0, count: 0 });
            let shift = |n: &Node, node_base: u32, tri_base: u32| {
                if n.count > 0 {
                    Node { offset: n.offset + tri_base, ..*n }
                } else {
                    Node { offset: n.offset + node_base, ..*n }
                }
            };
            nodes.extend(left.nodes.iter().map(|n| shift(n, 1, 0)));
            let right_root = nodes.len() as u32;
            nodes.extend(right.nodes.iter().map(|n| shift(n, right_root, left.tris.len() as u32)));
            nodes[0].offset = right_root;
            let mut tris = left.tris;
            tris.extend(right.tris);
            let mut ids = left.ids;
            ids.extend(right.ids);
            // Cones belong to nodes, not to offsets: the parts' cones carry over under the new root's.
            let mut cones = Vec::with_capacity(nodes.len());
            cones.push(Cone::union(left.cones[0], right.cones[0]));
            cones.extend(left.cones);
            cones.extend(right.cones);
            TriangleBvh { nodes, tris, ids, cones, closed: left.closed && right.closed }
        }
        merge(parts)
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }

    /// Number of nodes of the flattened tree.
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Bounds of all triangles (`Aabb::EMPTY` for an empty BVH).
    pub fn bounds(&self) -> Aabb {
        self.nodes.first().map(|n| Aabb { min: n.min, max: n.max }).unwrap_or(Aabb::EMPTY)
    }

    /// The closest hit with `t_min < t < t_max`.
    pub fn intersect(&self, ray: &Ray, t_min: f32, t_max: f32) -> Option<Hit> {
        self.traverse::<false>(ray, t_min, t_max).map(|(t, i, b1, b2)| Hit {
            t,
            triangle: self.ids[i as usize],
            b1,
            b2,
        })
    }

    /// [`TriangleBvh::intersect`] and the hit triangle's geometric normal `(p1 − p0) × (p2 − p0)`
    /// (corners in mesh order; not normalised), from the edges the tree keeps.
    pub fn intersect_with_normal(&self, ray: &Ray, t_min: f32, t_max: f32) -> Option<(Hit, Vec3)> {
        self.traverse::<false>(ray, t_min, t_max).map(|(t, i, b1, b2)| {
            let tri = &self.tris[i as usize];
            (Hit { t, triangle: self.ids[i as usize], b1, b2 }, tri.e1.cross(tri.e2))
        })
    }

    /// Whether anything is hit with `t_min < t < t_max` (any hit; shadow rays).
    pub fn occluded(&self, ray: &Ray, t_min: f32, t_max: f32) -> bool {
        self.traverse::<true>(ray, t_min, t_max).is_some()
    }

    /// Whether the closest hit along `ray` (`0 < t < ∞`) meets its triangle from behind
    /// (`dir·(e1 × e2) > 0`): on closed, outward-oriented surfaces, the ray is leaving a solid.
    pub fn first_hit_from_behind(&self, ray: &Ray) -> bool {
        self.traverse::<false>(ray, 0.0, f32::INFINITY).is_some_and(|(_, i, _, _)| {
            let t = &self.tris[i as usize];
            ray.dir.dot(t.e1.cross(t.e2)) > 0.0
        })
    }

    #[inline]
    fn slab(&self, n: &Node, o: Vec3, inv: Vec3, t_min: f32, t_max: f32) -> Option<f32> {
        let a = (n.min - o) * inv;
        let b = (n.max - o) * inv;
        let t0 = a.min(b).max_element().max(t_min);
        let t1 = a.max(b).min_element().min(t_max);
        (t0 <= t1).then_some(t0)
    }

    /// The closest (or, with `ANY`, some) hit as (t, stored triangle index, b1, b2).
    fn traverse<const ANY: bool>(&self, ray: &Ray, t_min: f32, mut t_max: f32) -> Option<(f32, u32, f32, f32)> {
        if self.nodes.is_empty() {
            return None;
        }
        let (o, d) = (ray.origin, ray.dir);
        let inv = Vec3::ONE / d;
        let mut best: Option<(f32, u32, f32, f32)> = None;
        let mut stack = [0u32; 64];
        let mut sp = 0usize;
        self.slab(&self.nodes[0], o, inv, t_min, t_max)?;
        let mut current = 0usize;
        loop {
            let n = self.nodes[current];
            if n.count > 0 {
                let first = n.offset as usize;
                for (k, tri) in self.tris[first..first + n.count as usize].iter().enumerate() {
                    if let Some((t, b1, b2)) = intersect_tri(o, d, tri.v0, tri.e1, tri.e2, t_min, t_max) {
                        best = Some((t, (first + k) as u32, b1, b2));
                        if ANY {
                            return best;
                        }
                        t_max = t;
                    }
                }
            } else {
                let (l, r) = (current + 1, n.offset as usize);
                let tl = self.slab(&self.nodes[l], o, inv, t_min, t_max);
                let tr = self.slab(&self.nodes[r], o, inv, t_min, t_max);
                match (tl, tr) {
                    (Some(a), Some(b)) => {
                        let (near, far) = if a <= b { (l, r) } else { (r, l) };
                        // The depth of a binned-SAH tree over < 2^32 triangles stays far below 64 in
                        // practice; fall back to visiting without pushing only if it does not.
                        if sp < stack.len() {
                            stack[sp] = far as u32;
                            sp += 1;
                            current = near;
                        } else {
                            current = near;
                            if let Some(h) = self.traverse_from::<ANY>(far, ray, t_min, t_max) {
                                t_max = h.0;
                                best = Some(h);
                                if ANY {
                                    return best;
                                }
                            }
                        }
                        continue;
                    }
                    (Some(_), None) => {
                        current = l;
                        continue;
                    }
                    (None, Some(_)) => {
                        current = r;
                        continue;
                    }
                    (None, None) => {}
                }
            }
            // Pop the next node that can still contain a closer hit.
            loop {
                if sp == 0 {
                    return best;
                }
                sp -= 1;
                let c = stack[sp] as usize;
                if self.slab(&self.nodes[c], o, inv, t_min, t_max).is_some() {
                    current = c;
                    break;
                }
            }
        }
    }

    /// Unordered recursive traversal of the subtree at `node` (only used past a stack overflow).
    fn traverse_from<const ANY: bool>(
        &self,
        node: usize,
        ray: &Ray,
        t_min: f32,
        t_max: f32,
    ) -> Option<(f32, u32, f32, f32)> {
        let inv = Vec3::ONE / ray.dir;
        let n = self.nodes[node];
        self.slab(&n, ray.origin, inv, t_min, t_max)?;
        if n.count > 0 {
            let mut best = None;
            let mut t_max = t_max;
            let first = n.offset as usize;
            for (k, tri) in self.tris[first..first + n.count as usize].iter().enumerate() {
                if let Some((t, b1, b2)) = intersect_tri(ray.origin, ray.dir, tri.v0, tri.e1, tri.e2, t_min, t_max) {
                    t_max = t;
                    best = Some((t, (first + k) as u32, b1, b2));
                    if ANY {
                        break;
                    }
                }
            }
            return best;
        }
        let a = self.traverse_from::<ANY>(node + 1, ray, t_min, t_max);
        let t2 = a.map_or(t_max, |h| h.0);
        if ANY && a.is_some() {
            return a;
        }
        self.traverse_from::<ANY>(n.offset as usize, ray, t_min, t2).or(a)
    }
}

fn leaf(info: &[PrimInfo], order: &[u32], first: usize) -> BuildNode {
    let bounds = order.iter().fold(Aabb::EMPTY, |b, &i| b.union(info[i as usize].bounds));
    BuildNode::Leaf { bounds, first, count: order.len() }
}

/// Builds the subtree over `order` (a slice of the global order starting at `first`), partitioning
/// it in place.
fn build(info: &[PrimInfo], order: &mut [u32], first: usize) -> BuildNode {
    let n = order.len();
    if n <= 2 {
        return leaf(info, order, first);
    }
    let mut bounds = Aabb::EMPTY;
    let mut cbounds = Aabb::EMPTY;
    for &i in order.iter() {
        bounds = bounds.union(info[i as usize].bounds);
        cbounds = cbounds.grow(info[i as usize].centroid);
    }
    let ext = cbounds.extent();
    // Best split over all axes: (cost, axis, bin boundary).
    let mut best: Option<(f32, usize, usize)> = None;
    for axis in 0..3 {
        if ext[axis] <= 0.0 {
            continue;
        }
        let scale = BINS as f32 / ext[axis];
        let bin_of = |c: Vec3| (((c[axis] - cbounds.min[axis]) * scale) as usize).min(BINS - 1);
        let mut bin_bounds = [Aabb::EMPTY; BINS];
        let mut bin_count = [0usize; BINS];
        for &i in order.iter() {
            let b = bin_of(info[i as usize].centroid);
            bin_bounds[b] = bin_bounds[b].union(info[i as usize].bounds);
            bin_count[b] += 1;
        }
        let mut right_area = [0.0f32; BINS];
        let mut right_count = [0usize; BINS];
        let (mut acc, mut cnt) = (Aabb::EMPTY, 0);
        for b in (1..BINS).rev() {
            acc = acc.union(bin_bounds[b]);
            cnt += bin_count[b];
            right_area[b] = acc.half_area();
            right_count[b] = cnt;
        }
        let (mut acc, mut cnt) = (Aabb::EMPTY, 0);
        for b in 1..BINS {
            acc = acc.union(bin_bounds[b - 1]);
            cnt += bin_count[b - 1];
            if cnt == 0 || right_count[b] == 0 {
                continue;
            }
            let cost = acc.half_area() * cnt as f32 + right_area[b] * right_count[b] as f32;
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, b));
            }
        }
    }
    let parent_area = bounds.half_area().max(f32::MIN_POSITIVE);
    let mid = match best {
        Some((cost, axis, b)) => {
            let split_cost = 1.0 + cost / parent_area;
            if n <= MAX_LEAF && split_cost >= n as f32 {
                return BuildNode::Leaf { bounds, first, count: n };
            }
            let scale = BINS as f32 / ext[axis];
            let lo = cbounds.min[axis];
            let mut m = 0;
            for k in 0..n {
                let c = info[order[k] as usize].centroid[axis];
                if ((((c - lo) * scale) as usize).min(BINS - 1)) < b {
                    order.swap(k, m);
                    m += 1;
                }
            }
            m
        }
        // All centroids coincide: split by index if the leaf would be too large.
        None if n <= MAX_LEAF => return BuildNode::Leaf { bounds, first, count: n },
        None => n / 2,
    };
    let (lo, hi) = order.split_at_mut(mid);
    let (left, right) = if n > PARALLEL_THRESHOLD {
        rayon::join(|| build(info, lo, first), || build(info, hi, first + mid))
    } else {
        (build(info, lo, first), build(info, hi, first + mid))
    };
    BuildNode::Inner { bounds, left: Box::new(left), right: Box::new(right) }
}

fn flatten(node: &BuildNode, out: &mut Vec<Node>) -> usize {
    let index = out.len();
    match node {
        BuildNode::Leaf { bounds, first, count } => {
            out.push(Node { min: bounds.min, max: bounds.max, offset: *first as u32, count: *count as u32 });
        }
        BuildNode::Inner { bounds, left, right } => {
            out.push(Node { min: bounds.min, max: bounds.max, offset: 0, count: 0 });
            flatten(left, out);
            let r = flatten(right, out);
            out[index].offset = r as u32;
        }
    }
    index
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small deterministic generator (xorshift) so the test needs no dependency.
    struct Rng(u64);
    impl Rng {
        fn f(&mut self) -> f32 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 40) as f32 / (1u64 << 24) as f32
        }
        fn v(&mut self) -> Vec3 {
            Vec3::new(self.f(), self.f(), self.f()) * 2.0 - 1.0
        }
    }

    fn scene() -> TriMesh {
        let mut m = TriMesh::uv_sphere(Vec3::ZERO, 0.6, 24, 48);
        m.append(&TriMesh::uv_sphere(Vec3::new(0.5, 0.3, 0.1), 0.3, 12, 24));
        // A triangle soup on top, to test overlapping boxes.
        let mut rng = Rng(7);
        let mut soup = TriMesh::default();
        for _ in 0..500 {
            let c = rng.v();
            let base = soup.positions.len() as u32;
            for _ in 0..3 {
                soup.positions.push(c + rng.v() * 0.15);
                soup.normals.push(Vec3::Z);
            }
            soup.triangles.push([base, base + 1, base + 2]);
        }
        m.uv_triangles.clear();
        m.uvs.clear();
        m.append(&soup);
        m
    }

    /// Closest and any hits of `bvh` equal the brute-force ones on `mesh` (ties: same distance).
    fn assert_matches_brute_force(bvh: &TriangleBvh, mesh: &TriMesh, seed: u64) -> usize {
        let mut rng = Rng(seed);
        let mut hits = 0;
        for k in 0..2000 {
            let origin = rng.v() * 2.0;
            let target = rng.v() * 0.7;
            let ray = Ray::new(origin, (target - origin).normalize());
            let (a, b) =
                (bvh.intersect(&ray, 1e-4, f32::INFINITY), intersect_brute_force(mesh, &ray, 1e-4, f32::INFINITY));
            match (a, b) {
                (Some(a), Some(b)) => {
                    hits += 1;
                    assert!(a.triangle == b.triangle || (a.t - b.t).abs() <= 1e-5 * b.t.max(1.0), "{a:?} vs {b:?}");
                }
                (None, None) => {}
                (a, b) => panic!("ray {k}: bvh {a:?} vs brute force {b:?}"),
            }
            assert_eq!(bvh.occluded(&ray, 1e-4, f32::INFINITY), b.is_some(), "ray {k}");
            // The hit with its normal is the same hit, and the normal is its triangle's.
            let with_normal = bvh.intersect_with_normal(&ray, 1e-4, f32::INFINITY);
            assert_eq!(with_normal.map(|h| h.0), a, "ray {k}");
            if let Some((h, n)) = with_normal {
                let [p0, p1, p2] = mesh.corners(h.triangle as usize);
                let want = (p1 - p0).cross(p2 - p0);
                assert!((n - want).length() <= 1e-5 * want.length().max(1e-6), "ray {k}: {n} vs {want}");
            }
        }
        hits
    }

    #[test]
    fn refitted_and_concatenated_bvhs_hit_what_brute_force_hits() {
        let mesh = scene();
        let mut bvh = TriangleBvh::new(&mesh);
        // Deform: a twist about y plus a shift that grows with height.
        let mut moved = mesh.clone();
        for p in &mut moved.positions {
            let a = 1.2 * p.y;
            *p = Vec3::new(p.x * a.cos() - p.z * a.sin(), p.y, p.x * a.sin() + p.z * a.cos()) + Vec3::X * 0.3 * p.y;
        }
        let corners: Vec<_> = (0..moved.triangles.len()).map(|i| moved.corners(i)).collect();
        bvh.refit(&corners).unwrap();
        assert!(assert_matches_brute_force(&bvh, &moved, 99) > 500);
        assert!(bvh.refit(&corners[1..]).is_err());

        let a = TriMesh::uv_sphere(Vec3::new(-0.4, 0.0, 0.0), 0.3, 12, 24);
        let b = TriMesh::uv_sphere(Vec3::new(0.4, 0.1, 0.0), 0.35, 16, 32);
        let c = TriMesh::uv_sphere(Vec3::new(0.0, -0.5, 0.2), 0.2, 8, 16);
        let joined = TriangleBvh::concat(vec![TriangleBvh::new(&a), TriangleBvh::new(&b), TriangleBvh::new(&c)]);
        let mut all = a.clone();
        all.append(&b);
        all.append(&c);
        assert_eq!(joined.triangle_count(), all.triangles.len());
        assert!(assert_matches_brute_force(&joined, &all, 5) > 500);
        assert_eq!(TriangleBvh::concat(vec![]).triangle_count(), 0);
    }

    #[test]
    fn bvh_hits_equal_brute_force_hits() {
        let mesh = scene();
        let bvh = TriangleBvh::new(&mesh);
        assert_eq!(bvh.triangle_count(), mesh.triangles.len());
        let mut rng = Rng(12345);
        let (mut hits, mut occl) = (0, 0);
        for k in 0..4000 {
            let origin = rng.v() * 2.0;
            let target = rng.v() * 0.7;
            let ray = Ray::new(origin, (target - origin).normalize());
            let t_max = if k % 3 == 0 { 1.0 + rng.f() } else { f32::INFINITY };
            let a = bvh.intersect(&ray, 1e-4, t_max);
            let b = intersect_brute_force(&mesh, &ray, 1e-4, t_max);
            match (a, b) {
                (Some(a), Some(b)) => {
                    hits += 1;
                    if a.triangle == b.triangle {
                        assert_eq!(a, b);
                    } else {
                        // A tie at a shared edge or vertex: same distance, either triangle.
                        assert!((a.t - b.t).abs() <= 1e-5 * b.t.max(1.0), "{a:?} vs {b:?}");
                    }
                }
                (None, None) => {}
                (a, b) => panic!("ray {k}: bvh {a:?} vs brute force {b:?}"),
            }
            let occluded = bvh.occluded(&ray, 1e-4, t_max);
            assert_eq!(occluded, b.is_some(), "ray {k}");
            occl += occluded as usize;
        }
        assert!(hits > 1000 && occl == hits, "{hits} hits, {occl} occluded");
    }

    #[test]
    fn streams_of_parallel_rays_agree_with_single_rays() {
        let mesh = scene();
        let mut bvh = TriangleBvh::new(&mesh);
        let mut rng = Rng(31);
        let (mut rays, mut differ, mut hits) = (0usize, 0usize, 0usize);
        for pass in 0..2 {
            if pass == 1 {
                // A refitted tree (looser boxes) must give the same answers.
                let corners: Vec<_> =
                    (0..mesh.triangles.len()).map(|i| mesh.corners(i).map(|p| p * 1.1 + Vec3::Y * 0.05)).collect();
                bvh.refit(&corners).unwrap();
            }
            for k in 0..60 {
                // Axis-aligned directions too: their zero components must not make NaNs.
                let dir = if k < 3 { Vec3::AXES[k] } else { rng.v().normalize() };
                let origins: Vec<Vec3> = (0..300).map(|_| rng.v() * 1.2).collect();
                // Flags already set stay set and are not traced.
                let mut occluded: Vec<bool> = (0..origins.len()).map(|i| i % 50 == 0).collect();
                bvh.occluded_rays(&origins, &vec![dir; origins.len()], &mut occluded);
                for (i, o) in origins.iter().enumerate() {
                    if i % 50 == 0 {
                        assert!(occluded[i]);
                        continue;
                    }
                    let want = bvh.occluded(&Ray::new(*o, dir), 0.0, f32::INFINITY);
                    rays += 1;
                    hits += want as usize;
                    differ += (want != occluded[i]) as usize;
                }
            }
        }
        assert!(hits > rays / 5 && hits < rays * 4 / 5, "{hits} of {rays} rays occluded");
        // Only rays grazing an edge may round differently.
        assert!(differ * 2000 <= rays, "{differ} of {rays} rays differ");
        let mut none = vec![false; 4];
        TriangleBvh::from_triangles(&[]).occluded_rays(&[Vec3::ZERO; 4], &[Vec3::X; 4], &mut none);
        assert_eq!(none, [false; 4]);
    }

    /// Every node's normal cone holds the normals of all the triangles below it, after a build
    /// and after a refit that bends the mesh; and the cones are tight enough to cull something.
    #[test]
    fn normal_cones_hold_their_triangles() {
        let mesh = TriMesh::uv_sphere(Vec3::ZERO, 0.5, 24, 48);
        let mut bvh = TriangleBvh::new(&mesh);
        fn below(bvh: &TriangleBvh, k: usize, out: &mut Vec<usize>) {
            let n = bvh.nodes[k];
            if n.count > 0 {
                out.extend(n.offset as usize..(n.offset + n.count) as usize);
            } else {
                below(bvh, k + 1, out);
                below(bvh, n.offset as usize, out);
            }
        }
        for pass in 0..2 {
            if pass == 1 {
                let corners: Vec<_> = (0..mesh.triangles.len())
                    .map(|i| mesh.corners(i).map(|p| Vec3::new(p.x + 0.4 * p.y * p.y, p.y, p.z * (1.0 + p.y))))
                    .collect();
                bvh.refit(&corners).unwrap();
            }
            let mut with_cone = 0;
            for k in 0..bvh.nodes.len() {
                let cone = bvh.cones[k];
                if cone.sin == NO_CONE {
                    continue;
                }
                with_cone += 1;
                let mut tris = Vec::new();
                below(&bvh, k, &mut tris);
                for i in tris {
                    let t = &bvh.tris[i];
                    let n = t.e1.cross(t.e2).normalize_or_zero();
                    assert!(n == Vec3::ZERO || cone.axis.dot(n) >= cone.cos - 1e-6, "node {k}, triangle {i}");
                }
                assert!((cone.cos * cone.cos + cone.sin * cone.sin - 1.0).abs() < 1e-4);
            }
            assert!(with_cone * 2 > bvh.nodes.len(), "{with_cone} of {} nodes have a cone", bvh.nodes.len());
        }
    }

    #[test]
    fn hit_barycentrics_reconstruct_the_point_and_degenerate_cases_work() {
        let mesh = TriMesh::uv_sphere(Vec3::ZERO, 1.0, 16, 32);
        let bvh = TriangleBvh::new(&mesh);
        let ray = Ray::new(Vec3::new(0.1, 0.2, 5.0), -Vec3::Z);
        let h = bvh.intersect(&ray, 0.0, f32::INFINITY).unwrap();
        let [a, b, c] = mesh.corners(h.triangle as usize);
        let p = a * (1.0 - h.b1 - h.b2) + b * h.b1 + c * h.b2;
        assert!((p - ray.at(h.t)).length() < 1e-5);
        assert!((p.length() - 1.0).abs() < 0.02);
        // t_max before the surface: no hit; an empty BVH: no hit.
        assert!(bvh.intersect(&ray, 0.0, 3.5).is_none());
        assert!(!bvh.occluded(&ray, 0.0, 3.5));
        let empty = TriangleBvh::from_triangles(&[]);
        assert!(empty.intersect(&ray, 0.0, f32::INFINITY).is_none());
        // Many coincident triangles (all centroids equal) still build and hit.
        let same = vec![[Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, -1.0, 0.0), Vec3::new(0.0, 1.0, 0.0)]; 100];
        let bvh = TriangleBvh::from_triangles(&same);
        let h = bvh.intersect(&Ray::new(Vec3::new(0.0, 0.0, 1.0), -Vec3::Z), 0.0, 10.0).unwrap();
        assert!((h.t - 1.0).abs() < 1e-6);
    }
}
