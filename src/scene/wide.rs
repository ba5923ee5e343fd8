//! Any-hit traversal for shadow rays over an uncompressed copy of the CWBVH's tree.
//!
//! obvhs's compressed wide BVH stores each node's eight child boxes as bytes relative to the
//! node's own box, which keeps it small for the GPU but makes a CPU ray decode and rescale every
//! box it tests. Shadow rays are most of the CPU renderer's work, so [`WideBvh`] keeps the same
//! tree (the same nodes, the same leaves, the triangles in the same order) with each node's
//! eight child boxes as exact `f32` bounds in structure-of-arrays form, four lanes to a
//! [`Vec4`]: a node costs two 4-wide slab tests and no decoding.
//!
//! * **Boxes.** A leaf child's box is the exact bound of its triangles' vertices and an inner
//!   child's box the union of its children's, computed bottom-up, so the boxes are tighter than
//!   the quantised ones (never looser). An empty slot holds the box `[+∞, −∞]`, which no ray
//!   enters.
//! * **Slab test.** The distances to each slab are `(bound − origin) · (1 / dir)`, with the near
//!   and far bound of each axis chosen once per ray by the sign of its direction. The far
//!   distance is scaled by `1 + 2γ₃` (Ize 2013), so that rounding can never reject a box that
//!   the ray really crosses: a rejected box would be a missed occluder, light leaking through.
//! * **Order.** Leaf children are tested as soon as their node is, and inner children pushed on
//!   a stack; an any-hit query stops at the first triangle hit, so the order changes only the
//!   time, never the answer.
//! * **Triangles.** The caller's closure tests them (the watertight test of
//!   [`super::bvh`]), given their index in leaf order.
//!
//! ## References
//! * Ize, "Robust BVH Ray Traversal", JCGT 2(2), 2013 (the `1 + 2γ₃` factor).
//! * Wald, Benthin, Boulos, "Getting Rid of Packets: Efficient SIMD Single-Ray Traversal using
//!   Multi-branching BVHs", IEEE RT 2008 (wide nodes tested a child per SIMD lane).

use glam::{Vec3A, Vec4};
use obvhs::cwbvh::CwBvh;

/// Child code bit marking a leaf: the low [`INDEX_BITS`] bits hold its first triangle (in leaf
/// order) and the two bits above them its triangle count less one.
const LEAF: u32 = 1 << 31;
const INDEX_BITS: u32 = 29;
const INDEX_MASK: u32 = (1 << INDEX_BITS) - 1;

/// The deepest tree [`WideBvh::new`] accepts: a node has at most seven siblings left on the
/// stack per level, so the fixed stack of [`STACK`] entries cannot overflow.
const MAX_DEPTH: usize = 36;
const STACK: usize = 7 * MAX_DEPTH + 1;

/// `1 + 2γ₃` with `γₙ = nε / (1 − nε)` and `ε = 2⁻²⁴`, rounded up: the factor on the far slab
/// distance that makes the box test conservative under rounding (Ize 2013, section 3).
const ROBUST_FAR: f32 = 1.000_000_5;

/// One node: the boxes of its eight children, lanes 0–3 in `[0]` and 4–7 in `[1]`, and a code
/// per child (an inner node's index, or a leaf's triangles).
#[derive(Clone, Debug)]
#[repr(C, align(64))]
pub(super) struct Node {
    /// `bounds[0][axis]` are the children's minima along `axis`, `bounds[1][axis]` the maxima.
    bounds: [[[Vec4; 2]; 3]; 2],
    child: [u32; 8],
}

/// The CWBVH's tree with exact, uncompressed child boxes, for any-hit queries on the CPU.
#[derive(Clone, Debug)]
pub(super) struct WideBvh {
    pub(super) nodes: Vec<Node>,
}

impl WideBvh {
    /// The tree of `cwbvh` with exact boxes from `leaf_triangles` (the triangles in
    /// `cwbvh.primitive_indices` order). `None` when the tree is deeper than the fixed traversal
    /// stack allows, or its leaves do not fit the child codes; the caller then keeps obvhs's
    /// traversal.
    pub(super) fn new(cwbvh: &CwBvh, leaf_triangles: &[[Vec3A; 3]]) -> Option<Self> {
        if cwbvh.nodes.is_empty() || leaf_triangles.len() > INDEX_MASK as usize {
            return None;
        }
        let mut nodes = vec![
            Node {
                bounds: [
                    [[Vec4::splat(f32::INFINITY); 2]; 3],
                    [[Vec4::splat(f32::NEG_INFINITY); 2]; 3],
                ],
                child: [LEAF; 8],
            };
            cwbvh.nodes.len()
        ];
        fill(&mut nodes, cwbvh, leaf_triangles, 0, 1)?;
        Some(WideBvh { nodes })
    }

    /// Whether `hit(k)` is true for a triangle `k` (in leaf order) whose leaf box the ray
    /// `origin + t · dir`, `0 ≤ t ≤ t_max`, enters; stops at the first. `dir` must have no zero
    /// component (see `super::bvh::traversal_direction`).
    #[inline]
    pub(super) fn any_hit(
        &self,
        origin: Vec3A,
        dir: Vec3A,
        t_max: f32,
        mut hit: impl FnMut(usize) -> bool,
    ) -> bool {
        let mut ray = Traversal::<STACK>::new(origin, dir, t_max);
        loop {
            match ray.step(&self.nodes, &mut hit) {
                Step::Continue => {}
                Step::Hit => return true,
                Step::Miss => return false,
                // `new` bounds the depth, so the stack holds every node a level can leave.
                Step::Overflow => unreachable!("the tree's depth is bounded at its build"),
            }
        }
    }

    /// [`Self::any_hit`] for each ray `(origin, dir, t_max)` of `rays` (at most [`LANES`]),
    /// into `out`, with `hit(ray, k)` the triangle test. The rays are traversed together, a
    /// node of each in turn: their node and triangle loads do not depend on one another, so their cache
    /// misses overlap where one ray's would follow each other. The answers are those of
    /// [`Self::any_hit`].
    pub(super) fn any_hit_many(
        &self,
        rays: &[(Vec3A, Vec3A, f32)],
        hit: impl FnMut(usize, usize) -> bool,
        out: &mut [bool],
    ) {
        self.any_hit_many_with::<LANE_STACK>(rays, hit, out);
    }

    /// [`Self::any_hit_many`] with stacks of `N` nodes a lane.
    pub(super) fn any_hit_many_with<const N: usize>(
        &self,
        rays: &[(Vec3A, Vec3A, f32)],
        mut hit: impl FnMut(usize, usize) -> bool,
        out: &mut [bool],
    ) {
        assert!(
            rays.len() <= LANES && out.len() >= rays.len(),
            "a batch of at most {LANES}"
        );
        let mut lanes: [Traversal<N>; LANES] = std::array::from_fn(|r| {
            // Lanes past the batch are never stepped.
            let (origin, dir, t_max) =
                rays.get(r)
                    .copied()
                    .unwrap_or((Vec3A::ZERO, Vec3A::ONE, 0.0));
            Traversal::new(origin, dir, t_max)
        });
        let mut active = (1u32 << rays.len()) - 1;
        while active != 0 {
            let mut todo = active;
            while todo != 0 {
                let r = todo.trailing_zeros() as usize;
                todo &= todo - 1;
                let answer = match lanes[r].step(&self.nodes, &mut |k| hit(r, k)) {
                    Step::Continue => continue,
                    Step::Hit => true,
                    Step::Miss => false,
                    // A deep tree: this ray starts again alone, with the full stack.
                    Step::Overflow => {
                        let (origin, dir, t_max) = rays[r];
                        self.any_hit(origin, dir, t_max, |k| hit(r, k))
                    }
                };
                out[r] = answer;
                active &= !(1 << r);
            }
        }
    }
}

/// The most rays [`WideBvh::any_hit_many`] traverses together, and the stack each has there
/// (a ray that needs more starts again alone).
pub(super) const LANES: usize = 8;
const LANE_STACK: usize = 32;

/// What one traversal step found.
pub(super) enum Step {
    Continue,
    Hit,
    Miss,
    Overflow,
}

/// One ray's traversal: the ray set up for the slab test, and its stack of nodes to visit.
pub(super) struct Traversal<const N: usize> {
    origin: [Vec4; 3],
    inv_dir: [Vec4; 3],
    /// Per axis, the side (0: minima, 1: maxima) of the near bound.
    near: [usize; 3],
    t_max: Vec4,
    stack: [u32; N],
    len: usize,
}

impl<const N: usize> Traversal<N> {
    #[inline(always)]
    pub(super) fn new(origin: Vec3A, dir: Vec3A, t_max: f32) -> Self {
        let inv = dir.recip();
        let mut stack = [0; N];
        stack[0] = 0;
        Traversal {
            origin: [
                Vec4::splat(origin.x),
                Vec4::splat(origin.y),
                Vec4::splat(origin.z),
            ],
            inv_dir: [Vec4::splat(inv.x), Vec4::splat(inv.y), Vec4::splat(inv.z)],
            near: [
                usize::from(inv.x < 0.0),
                usize::from(inv.y < 0.0),
                usize::from(inv.z < 0.0),
            ],
            t_max: Vec4::splat(t_max),
            stack,
            len: 1,
        }
    }

    /// Visits the node on top of the stack: tests its leaf children's triangles with `hit` and
    /// pushes the inner children the ray enters.
    #[inline(always)]
    pub(super) fn step(&mut self, nodes: &[Node], hit: &mut impl FnMut(usize) -> bool) -> Step {
        let Some(top) = self.len.checked_sub(1) else {
            return Step::Miss;
        };
        self.len = top;
        let node = &nodes[self.stack[top] as usize];
        let mut mask = 0;
        for half in 0..2 {
            let slab = |axis: usize, side: usize| {
                (node.bounds[side][axis][half] - self.origin[axis]) * self.inv_dir[axis]
            };
            let (near, far) = (self.near, self.near.map(|n| 1 - n));
            let t0 = slab(0, near[0])
                .max(slab(1, near[1]))
                .max(slab(2, near[2]))
                .max(Vec4::ZERO);
            let t1 = slab(0, far[0])
                .min(slab(1, far[1]))
                .min(slab(2, far[2]))
                .min(self.t_max)
                * ROBUST_FAR;
            mask |= t0.cmple(t1).bitmask() << (4 * half);
        }
        while mask != 0 {
            let slot = mask.trailing_zeros() as usize;
            mask &= mask - 1;
            let code = node.child[slot];
            if code & LEAF == 0 {
                if self.len == N {
                    return Step::Overflow;
                }
                self.stack[self.len] = code;
                self.len += 1;
                continue;
            }
            let first = (code & INDEX_MASK) as usize;
            let count = ((code >> INDEX_BITS) & 3) as usize + 1;
            if (first..first + count).any(&mut *hit) {
                return Step::Hit;
            }
        }
        Step::Continue
    }
}

#[cfg(test)]
impl Node {
    /// The box of child `slot`.
    pub(super) fn slot_bounds(&self, slot: usize) -> (Vec3A, Vec3A) {
        let (half, lane) = (slot / 4, slot % 4);
        let axis = |side: usize| {
            Vec3A::new(
                self.bounds[side][0][half][lane],
                self.bounds[side][1][half][lane],
                self.bounds[side][2][half][lane],
            )
        };
        (axis(0), axis(1))
    }

    /// The first triangle and count of child `slot`, if it is a leaf (or empty).
    pub(super) fn leaf(&self, slot: usize) -> Option<(usize, usize)> {
        let code = self.child[slot];
        (code & LEAF != 0).then(|| {
            (
                (code & INDEX_MASK) as usize,
                ((code >> INDEX_BITS) & 3) as usize + 1,
            )
        })
    }
}

/// Fills node `node` (at depth `depth`, the root's 1) and the subtree under it, children
/// first, and returns the node's box: the exact bound of its leaves' triangles. `None` for a
/// tree deeper than [`MAX_DEPTH`] (which also ends a cycle) or a leaf that does not fit.
fn fill(
    nodes: &mut [Node],
    cwbvh: &CwBvh,
    leaf_triangles: &[[Vec3A; 3]],
    node: usize,
    depth: usize,
) -> Option<(Vec3A, Vec3A)> {
    if depth > MAX_DEPTH {
        return None;
    }
    let src = cwbvh.nodes.get(node)?;
    let (mut node_lo, mut node_hi) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
    for slot in 0..8 {
        let (code, (lo, hi)) = if src.is_child_empty(slot) {
            continue; // the slot keeps its empty box
        } else if src.is_leaf(slot) {
            let (first, count) = src.child_primitives(slot);
            let tris = leaf_triangles.get(first as usize..(first + count) as usize)?;
            if tris.is_empty() || count > 4 {
                return None;
            }
            let bound = tris
                .iter()
                .flatten()
                .fold((Vec3A::INFINITY, Vec3A::NEG_INFINITY), |(lo, hi), v| {
                    (lo.min(*v), hi.max(*v))
                });
            (LEAF | ((count - 1) << INDEX_BITS) | first, bound)
        } else {
            let child = src.child_node_index(slot);
            (
                child,
                fill(nodes, cwbvh, leaf_triangles, child as usize, depth + 1)?,
            )
        };
        nodes[node].child[slot] = code;
        set_slot(&mut nodes[node], slot, lo, hi);
        node_lo = node_lo.min(lo);
        node_hi = node_hi.max(hi);
    }
    Some((node_lo, node_hi))
}

fn set_slot(node: &mut Node, slot: usize, lo: Vec3A, hi: Vec3A) {
    let (half, lane) = (slot / 4, slot % 4);
    for axis in 0..3 {
        node.bounds[0][axis][half][lane] = lo[axis];
        node.bounds[1][axis][half][lane] = hi[axis];
    }
}
