//! Ray visibility over a [`TriangleMesh`]: an obvhs compressed wide BVH (CWBVH, 8-wide) with
//! closest-hit queries for primary rays, any-hit queries for shadow rays, a batched any-hit entry
//! point for throughput measurements, brute-force reference queries that test every triangle,
//! and the self-intersection-free ray origin offset of Wächter & Binder.
//!
//! ## References
//! * Ylitie, Karras, Laine, "Efficient incoherent ray traversal on GPUs through compressed wide
//!   BVHs", HPG 2017 (the CWBVH layout obvhs builds and traverses).
//! * Woop, Benthin, Wald, "Watertight Ray/Triangle Intersection", JCGT 2(1), 2013.
//! * Wächter, Binder, "A Fast and Robust Method for Avoiding Self-Intersection", in Ray Tracing
//!   Gems, ch. 6, 2019.

use std::time::Duration;

use glam::{Vec2, Vec3, Vec3A};
use obvhs::{
    BvhBuildParams,
    cwbvh::{CwBvh, builder::build_cwbvh_from_tris},
    ray::{Ray, RayHit},
    triangle::Triangle,
};

use super::mesh::TriangleMesh;
use super::wide::{LANES, WideBvh};

/// What a closest-hit query found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Distance along the (unit) ray direction: `position ≈ origin + t · dir`.
    pub t: f32,
    /// Index of the triangle in the scene's [`TriangleMesh`].
    pub triangle: u32,
    /// `(b1, b2)`: the weights of vertices 1 and 2; vertex 0 has weight `1 − b1 − b2`.
    pub barycentrics: Vec2,
    /// The hit point, `p0 + b1 (p1 − p0) + b2 (p2 − p0)` (more accurate than `origin + t dir`).
    pub position: Vec3,
    /// The unit geometric normal, turned to face the side the ray came from:
    /// `dot(geometric_normal, dir) ≤ 0`. Offset new rays leaving on this side with
    /// [`offset_ray_origin`]`(position, geometric_normal)`, and with `-geometric_normal` for
    /// rays going through the surface.
    pub geometric_normal: Vec3,
    /// The interpolated unit shading normal, turned together with the geometric normal (so a
    /// back-face hit flips both). It can lie below the geometric normal's horizon.
    pub shading_normal: Vec3,
    /// Interpolated texture coordinates.
    pub uv: Vec2,
    /// The triangle's material index.
    pub material: u32,
    /// Whether the ray hit the triangle's front side (counter-clockwise winding, the side the
    /// authored normals face), i.e. whether the normals were *not* flipped.
    pub front_face: bool,
}

/// One ray of a batched any-hit query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShadowRay {
    /// Ray origin (already offset off the surface).
    pub origin: Vec3,
    /// Unit ray direction.
    pub dir: Vec3,
    /// Hits at `t ≥ t_max` do not count (`f32::INFINITY` for environment rays).
    pub t_max: f32,
}

/// A ray prepared for the watertight test: with `kz` the axis of the direction's largest
/// component and `kx`, `ky` the other two (swapped when `d[kz] < 0` to keep the winding), the
/// shear that maps the direction onto +`kz` takes a point `q` (relative to the origin) to
/// `(q[kx] − (d[kx] / d[kz]) q[kz], q[ky] − (d[ky] / d[kz]) q[kz], q[kz] / d[kz])`. Each
/// coordinate is stored as a row (`row_x · q` etc.), so the test needs no per-axis branches.
#[derive(Clone, Copy, Debug)]
struct ShearedRay {
    origin: Vec3A,
    row_x: Vec3A,
    row_y: Vec3A,
    row_z: Vec3A,
}

impl ShearedRay {
    #[inline(always)]
    fn new(origin: Vec3A, d: Vec3A) -> Self {
        let a = d.abs();
        let kz = if a.x > a.y {
            if a.x > a.z { 0 } else { 2 }
        } else if a.y > a.z {
            1
        } else {
            2
        };
        let (mut kx, mut ky) = ((kz + 1) % 3, (kz + 2) % 3);
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        let sz = 1.0 / d[kz];
        let (sx, sy) = (d[kx] * sz, d[ky] * sz);
        let mut row_x = Vec3A::ZERO;
        row_x[kx] = 1.0;
        row_x[kz] = -sx;
        let mut row_y = Vec3A::ZERO;
        row_y[ky] = 1.0;
        row_y[kz] = -sy;
        let mut row_z = Vec3A::ZERO;
        row_z[kz] = sz;
        ShearedRay {
            origin,
            row_x,
            row_y,
            row_z,
        }
    }

    /// The watertight ray/triangle test of Woop, Benthin & Wald (2013). With the vertices
    /// translated to the ray origin and sheared so the ray is the +z axis, the 2-D edge functions
    /// `U = Cx By − Cy Bx`, `V = Ax Cy − Ay Cx`, `W = Bx Ay − By Ax` are the unnormalised
    /// barycentrics of A, B, C; a shared edge gets bit-identical (or exactly negated) values in
    /// both its triangles, and exact zeros are re-evaluated in f64, so no ray slips between
    /// triangles that share an edge or a vertex. `t = (U Az + V Bz + W Cz) / (U + V + W)` with
    /// `z` scaled by `1 / d[kz]`. Returns `(t, b1, b2) = (t, V / det, W / det)` for hits with
    /// `0 < t < t_max`, from either side; a ray in the triangle's plane misses.
    #[inline(always)]
    fn intersect(&self, tri: &[Vec3A; 3], t_max: f32) -> Option<(f32, f32, f32)> {
        let a = tri[0] - self.origin;
        let b = tri[1] - self.origin;
        let c = tri[2] - self.origin;
        let (ax, ay) = (self.row_x.dot(a), self.row_y.dot(a));
        let (bx, by) = (self.row_x.dot(b), self.row_y.dot(b));
        let (cx, cy) = (self.row_x.dot(c), self.row_y.dot(c));
        let mut u = cx * by - cy * bx;
        let mut v = ax * cy - ay * cx;
        let mut w = bx * ay - by * ax;
        if u == 0.0 || v == 0.0 || w == 0.0 {
            // Products of two f32 are exact in f64, so the sign of each difference is exact.
            let f = f64::from;
            u = (f(cx) * f(by) - f(cy) * f(bx)) as f32;
            v = (f(ax) * f(cy) - f(ay) * f(cx)) as f32;
            w = (f(bx) * f(ay) - f(by) * f(ax)) as f32;
        }
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 {
            return None;
        }
        let t_scaled = u * self.row_z.dot(a) + v * self.row_z.dot(b) + w * self.row_z.dot(c);
        let inv_det = 1.0 / det;
        let t = t_scaled * inv_det;
        // NaN fails both comparisons.
        if t > 0.0 && t < t_max {
            Some((t, v * inv_det, w * inv_det))
        } else {
            None
        }
    }
}

/// Direction components smaller than this in magnitude are raised to it, keeping their sign,
/// before a ray is traced (a tilt of at most 2^-20 rad, and the same ray for the BVH and the
/// brute-force queries). obvhs clamps `1 / d_i` to `±1 / f32::EPSILON` when `|d_i| ≤ ε`, which
/// makes its slab test miss boxes whose face lies within about `ε · t` of a ray parallel to it:
/// exactly what axis-aligned rays do along geometry at the origin (the centre row and column of
/// an axis-aligned camera looking at a sphere at the origin, say).
const MIN_DIRECTION_COMPONENT: f32 = 1.0 / 1_048_576.0;

#[inline(always)]
fn traversal_direction(d: Vec3) -> Vec3A {
    let raise = |c: f32| {
        if c.abs() < MIN_DIRECTION_COMPONENT {
            MIN_DIRECTION_COMPONENT.copysign(c)
        } else {
            c
        }
    };
    Vec3A::new(raise(d.x), raise(d.y), raise(d.z))
}

fn vertices(t: &[Vec3; 3]) -> [Vec3A; 3] {
    t.map(Vec3A::from)
}

/// The visibility structure of a scene: it owns the [`TriangleMesh`], a CWBVH over it, and the
/// triangles in BVH leaf order for intersection.
#[derive(Clone, Debug)]
pub struct Bvh {
    mesh: TriangleMesh,
    /// `None` for an empty mesh (every ray misses).
    cwbvh: Option<CwBvh>,
    /// `leaf_triangles[k]` holds the vertices of mesh triangle `cwbvh.primitive_indices[k]`.
    leaf_triangles: Vec<[Vec3A; 3]>,
    /// The CWBVH's tree with exact uncompressed boxes, for shadow rays (`None` for an empty
    /// mesh or a tree too deep for its stack, which keep obvhs's traversal).
    wide: Option<WideBvh>,
}

impl Bvh {
    /// Builds the BVH over `mesh` with obvhs' PLOC builder (`BvhBuildParams::medium_build`,
    /// rayon-parallel) and converts it to a CWBVH.
    pub fn new(mesh: TriangleMesh) -> Self {
        if mesh.is_empty() {
            return Bvh {
                mesh,
                cwbvh: None,
                leaf_triangles: Vec::new(),
                wide: None,
            };
        }
        let obvhs_triangles: Vec<Triangle> = mesh
            .positions()
            .iter()
            .map(|t| Triangle {
                v0: t[0].into(),
                v1: t[1].into(),
                v2: t[2].into(),
            })
            .collect();
        let cwbvh = build_cwbvh_from_tris(
            &obvhs_triangles,
            BvhBuildParams::medium_build(),
            &mut Duration::default(),
        );
        let positions = mesh.positions();
        let leaf_triangles = cwbvh
            .primitive_indices
            .iter()
            .map(|&i| vertices(&positions[i as usize]))
            .collect::<Vec<_>>();
        let wide = WideBvh::new(&cwbvh, &leaf_triangles);
        Bvh {
            mesh,
            cwbvh: Some(cwbvh),
            leaf_triangles,
            wide,
        }
    }

    /// The obvhs CWBVH (`None` for an empty mesh): its leaves index
    /// `primitive_indices`, which holds mesh triangle indices. The GPU backend flattens it.
    pub fn cwbvh(&self) -> Option<&CwBvh> {
        self.cwbvh.as_ref()
    }

    /// The mesh the BVH was built over.
    pub fn mesh(&self) -> &TriangleMesh {
        &self.mesh
    }

    /// The nearest hit of the ray `origin + t · dir` with `0 < t < t_max`. `dir` should be unit
    /// length for `t` to be a distance.
    pub fn closest_hit(&self, origin: Vec3, dir: Vec3, t_max: f32) -> Option<Hit> {
        let cwbvh = self.cwbvh.as_ref()?;
        let ray = Ray::new(origin.into(), traversal_direction(dir), 0.0, t_max);
        let sheared = ShearedRay::new(ray.origin, ray.direction);
        let mut hit = RayHit::none();
        let mut barycentrics = Vec2::ZERO;
        let tris = &self.leaf_triangles;
        let found = cwbvh.ray_traverse(ray, &mut hit, |ray, k| {
            match sheared.intersect(&tris[k], ray.tmax) {
                Some((t, b1, b2)) => {
                    // obvhs accepts exactly the candidates with t < ray.tmax, so these are the
                    // barycentrics of the hit it keeps.
                    barycentrics = Vec2::new(b1, b2);
                    t
                }
                None => f32::INFINITY,
            }
        });
        if !found {
            return None;
        }
        let triangle = cwbvh.primitive_indices[hit.primitive_id as usize];
        Some(self.hit_record(triangle, hit.t, barycentrics, dir))
    }

    /// Whether anything lies on the ray `origin + t · dir` with `0 < t < t_max` (any-hit:
    /// traversal stops at the first hit found).
    pub fn occluded(&self, origin: Vec3, dir: Vec3, t_max: f32) -> bool {
        let Some(cwbvh) = self.cwbvh.as_ref() else {
            return false;
        };
        let (origin, dir) = (Vec3A::from(origin), traversal_direction(dir));
        if let Some(wide) = &self.wide {
            let mut sheared = None;
            return wide.any_hit(origin, dir, t_max, |k| {
                self.hits_leaf_triangle(&mut sheared, (origin, dir, t_max), k)
            });
        }
        let tris = &self.leaf_triangles;
        let ray = Ray::new(origin, dir, 0.0, t_max);
        let sheared = ShearedRay::new(origin, dir);
        !cwbvh.ray_traverse_miss(ray, |ray, k| match sheared.intersect(&tris[k], ray.tmax) {
            Some((t, _, _)) => t,
            None => f32::INFINITY,
        })
    }

    /// [`Self::occluded`] for each of `rays`, written to `out` (of the same length): the same
    /// answers, with the rays traversed several at a time so that their memory loads overlap.
    pub fn occluded_many(&self, rays: &[ShadowRay], out: &mut [bool]) {
        let Some(wide) = &self.wide else {
            for (o, r) in out.iter_mut().zip(rays) {
                *o = self.occluded(r.origin, r.dir, r.t_max);
            }
            return;
        };
        for (chunk, out) in rays.chunks(LANES).zip(out.chunks_mut(LANES)) {
            let mut prepared = [(Vec3A::ZERO, Vec3A::ONE, 0.0); LANES];
            for (p, r) in prepared.iter_mut().zip(chunk) {
                *p = (Vec3A::from(r.origin), traversal_direction(r.dir), r.t_max);
            }
            let prepared = &prepared[..chunk.len()];
            let mut sheared: [Option<ShearedRay>; LANES] = [None; LANES];
            wide.any_hit_many(
                prepared,
                |r, k| self.hits_leaf_triangle(&mut sheared[r], prepared[r], k),
                out,
            );
        }
    }

    /// Whether the ray `(origin, dir, t_max)` (`dir` as [`traversal_direction`] makes it) hits
    /// leaf triangle `k`, with the watertight test; the ray's shear is set up in `sheared` the
    /// first time it reaches a leaf, so rays that reach none never pay for it.
    #[inline(always)]
    fn hits_leaf_triangle(
        &self,
        sheared: &mut Option<ShearedRay>,
        (origin, dir, t_max): (Vec3A, Vec3A, f32),
        k: usize,
    ) -> bool {
        sheared
            .get_or_insert_with(|| ShearedRay::new(origin, dir))
            .intersect(&self.leaf_triangles[k], t_max)
            .is_some()
    }

    /// The number of occluded rays in `rays`, traced on the calling thread with
    /// [`Self::occluded_many`]: the raw traversal throughput with no per-ray overhead beyond
    /// setting the ray up. Split the slice across threads (e.g. `rayon`'s `par_chunks`) to
    /// measure parallel throughput.
    pub fn occluded_batch(&self, rays: &[ShadowRay]) -> usize {
        let mut out = [false; LANES];
        rays.chunks(LANES)
            .map(|chunk| {
                self.occluded_many(chunk, &mut out[..chunk.len()]);
                out[..chunk.len()].iter().filter(|&&o| o).count()
            })
            .sum()
    }

    /// The closest hit found by testing every triangle, without the BVH: the O(n) oracle
    /// [`Self::closest_hit`] is tested against. Ties keep the lowest triangle index.
    pub fn closest_hit_reference(&self, origin: Vec3, dir: Vec3, t_max: f32) -> Option<Hit> {
        let sheared = ShearedRay::new(origin.into(), traversal_direction(dir));
        let mut best: Option<(u32, f32, Vec2)> = None;
        let mut t_best = t_max;
        for (i, tri) in self.mesh.positions().iter().enumerate() {
            if let Some((t, b1, b2)) = sheared.intersect(&vertices(tri), t_best) {
                t_best = t;
                best = Some((i as u32, t, Vec2::new(b1, b2)));
            }
        }
        best.map(|(i, t, b)| self.hit_record(i, t, b, dir))
    }

    /// Whether any triangle lies on the ray, testing every triangle: the oracle of
    /// [`Self::occluded`].
    pub fn occluded_reference(&self, origin: Vec3, dir: Vec3, t_max: f32) -> bool {
        let sheared = ShearedRay::new(origin.into(), traversal_direction(dir));
        self.mesh
            .positions()
            .iter()
            .any(|tri| sheared.intersect(&vertices(tri), t_max).is_some())
    }

    fn hit_record(&self, triangle: u32, t: f32, barycentrics: Vec2, dir: Vec3) -> Hit {
        let i = triangle as usize;
        let [p0, p1, p2] = self.mesh.positions()[i];
        let [n0, n1, n2] = self.mesh.normals()[i];
        let [uv0, uv1, uv2] = self.mesh.uvs()[i];
        let (b1, b2) = (barycentrics.x, barycentrics.y);
        let b0 = 1.0 - b1 - b2;
        let position = p0 + b1 * (p1 - p0) + b2 * (p2 - p0);
        let ng = self.mesh.geometric_normal(i);
        let shading = (b0 * n0 + b1 * n1 + b2 * n2).normalize_or(ng);
        let front_face = ng.dot(dir) <= 0.0;
        let sign = if front_face { 1.0 } else { -1.0 };
        Hit {
            t,
            triangle,
            barycentrics,
            position,
            geometric_normal: sign * ng,
            shading_normal: sign * shading,
            uv: b0 * uv0 + b1 * uv1 + b2 * uv2,
            material: self.mesh.material_ids()[i],
            front_face,
        }
    }
}

/// The origin for a new ray leaving the surface point `p` on the side of the unit geometric
/// normal `n` (Wächter & Binder 2019): far from the world origin each coordinate moves by
/// `256 · n_i` units in the last place (integer steps of its bit pattern, towards `sign(n_i)`),
/// so the offset scales with the coordinate's magnitude, the size of the rounding error of a
/// computed hit point; within `1/32` of zero, where floats are dense, it moves by the fixed
/// `n_i / 65536` instead. The result lies outside the surface by more than the error of the hit
/// point and of the intersection test, so the new ray cannot hit the surface it starts on, and
/// it stays close enough that contact shadows do not leak.
///
/// ## References
/// Wächter, Binder, "A Fast and Robust Method for Avoiding Self-Intersection", Ray Tracing Gems,
/// ch. 6, 2019.
#[inline]
pub fn offset_ray_origin(p: Vec3, n: Vec3) -> Vec3 {
    const NEAR_ZERO: f32 = 1.0 / 32.0;
    const FLOAT_SCALE: f32 = 1.0 / 65536.0;
    const ULP_SCALE: f32 = 256.0;
    let offset = |x: f32, n_i: f32| -> f32 {
        if x.abs() < NEAR_ZERO {
            return x + FLOAT_SCALE * n_i;
        }
        // The ULP step count, truncated towards zero; stepping the bit pattern of x up moves
        // away from zero, so for negative x the step's sign is reversed.
        let steps = (ULP_SCALE * n_i) as i32;
        let steps = if x < 0.0 { -steps } else { steps };
        f32::from_bits((x.to_bits() as i32).wrapping_add(steps) as u32)
    };
    Vec3::new(offset(p.x, n.x), offset(p.y, n.y), offset(p.z, n.z))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::wide::{Step, Traversal};

    /// Slivers at `x = 0, 1, …`: each one's box holds the x axis, but the sliver passes beside
    /// it (`z − y` is 0.01 to 0.02 on the sliver, 0 on the axis); `crossing` adds one at `x =
    /// count` that the axis goes through.
    fn slivers(count: usize, crossing: bool) -> Bvh {
        let mut mesh = TriangleMesh::new();
        for k in 0..count {
            let x = k as f32;
            let tri = [
                Vec3::new(x, -0.1, -0.09),
                Vec3::new(x + 0.5, 0.1, 0.11),
                Vec3::new(x, 0.1, 0.12),
            ];
            assert!(mesh.push(tri, None, [Vec2::ZERO; 3], 0));
        }
        if crossing {
            let x = count as f32;
            let tri = [
                Vec3::new(x, -0.1, -0.1),
                Vec3::new(x, 0.1, -0.1),
                Vec3::new(x, 0.0, 0.1),
            ];
            assert!(mesh.push(tri, None, [Vec2::ZERO; 3], 0));
        }
        Bvh::new(mesh)
    }

    #[test]
    fn a_lane_whose_stack_overflows_is_answered_alone() {
        const SHORT: usize = 4;
        for crossing in [false, true] {
            let bvh = slivers(2000, crossing);
            let wide = bvh.wide.as_ref().expect("a shallow tree");
            let (origin, dir) = (Vec3A::new(-1.0, 0.0, 0.0), traversal_direction(Vec3::X));
            // A stack of four does overflow on this ray, which enters every box …
            let mut lane = Traversal::<SHORT>::new(origin, dir, f32::INFINITY);
            let overflowed = loop {
                match lane.step(&wide.nodes, &mut |_| false) {
                    Step::Continue => {}
                    Step::Overflow => break true,
                    Step::Hit | Step::Miss => break false,
                }
            };
            assert!(overflowed, "the test ray must fill a short stack");
            // … and the lanes still give the answer of one ray and of every triangle.
            let expected =
                bvh.occluded_reference(Vec3::new(-1.0, 0.0, 0.0), Vec3::X, f32::INFINITY);
            assert_eq!(expected, crossing);
            assert_eq!(
                bvh.occluded(Vec3::new(-1.0, 0.0, 0.0), Vec3::X, f32::INFINITY),
                expected
            );
            let rays = [(origin, dir, f32::INFINITY); 3];
            let tris = &bvh.leaf_triangles;
            let mut out = [!expected; 3];
            wide.any_hit_many_with::<SHORT>(
                &rays,
                |_, k| {
                    ShearedRay::new(origin, dir)
                        .intersect(&tris[k], f32::INFINITY)
                        .is_some()
                },
                &mut out,
            );
            assert_eq!(out, [expected; 3]);
        }
    }

    #[test]
    fn boxes_are_exact_bounds_of_their_triangles() {
        let bvh = slivers(1000, true);
        let wide = bvh.wide.as_ref().expect("a shallow tree");
        let mut leaves = 0;
        for node in &wide.nodes {
            for slot in 0..8 {
                let (lo, hi) = wide_slot(node, slot);
                let Some((first, count)) = leaf_of(node, slot) else {
                    continue;
                };
                if lo.x > hi.x {
                    continue; // an empty slot
                }
                let (mut tlo, mut thi) = (Vec3A::INFINITY, Vec3A::NEG_INFINITY);
                for v in bvh.leaf_triangles[first..first + count].iter().flatten() {
                    tlo = tlo.min(*v);
                    thi = thi.max(*v);
                }
                assert_eq!((lo, hi), (tlo, thi));
                leaves += count;
            }
        }
        assert_eq!(leaves, 1001, "every triangle in exactly one leaf");
    }

    fn wide_slot(node: &crate::scene::wide::Node, slot: usize) -> (Vec3A, Vec3A) {
        node.slot_bounds(slot)
    }

    fn leaf_of(node: &crate::scene::wide::Node, slot: usize) -> Option<(usize, usize)> {
        node.leaf(slot)
    }
}
