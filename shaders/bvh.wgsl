// Ray queries over the scene's BVH: closest hit for primary rays, any hit for shadow rays.
//
// The nodes are obvhs's CWBVH (the CPU's own tree, `src/scene/bvh.rs`) with each child's
// quantised box decoded to floats, widened outwards by a few ulps, and its leaf triangles in
// the tree's leaf order. Triangles are tested with the watertight test of Woop, Benthin & Wald,
// "Watertight Ray/Triangle Intersection", JCGT 2(1), 2013, as on the CPU; where an edge function
// is exactly zero the CPU re-evaluates it in f64, here as an exact two-product difference.
//
// Bindings of group 0: 0 nodes, 1 leaf triangles. An empty scene is one node of empty slots.

struct BvhChild {
    lo: vec3<f32>,
    // 0 for an inner node or an empty slot, else the leaf's triangle count.
    count: u32,
    hi: vec3<f32>,
    // The inner node's index, or the leaf's first triangle; EMPTY_CHILD for an empty slot.
    index: u32,
}

struct BvhNode {
    children: array<BvhChild, 8>,
}

struct LeafTriangle {
    v0: vec3<f32>,
    // The triangle's index in the scene's mesh.
    mesh_index: u32,
    v1: vec3<f32>,
    _pad1: u32,
    v2: vec3<f32>,
    _pad2: u32,
}

const EMPTY_CHILD: u32 = 0xffffffffu;
const BVH_STACK: u32 = 128u;
const F32_MAX: f32 = 3.4028235e38;
// Direction components are raised to at least this magnitude before tracing, as on the CPU.
const MIN_DIRECTION_COMPONENT: f32 = 9.5367431640625e-7;

@group(0) @binding(0) var<storage, read> bvh_nodes: array<BvhNode>;
@group(0) @binding(1) var<storage, read> bvh_triangles: array<LeafTriangle>;

fn traversal_direction(d: vec3<f32>) -> vec3<f32> {
    var r = d;
    for (var k = 0u; k < 3u; k++) {
        if abs(r[k]) < MIN_DIRECTION_COMPONENT {
            r[k] = select(MIN_DIRECTION_COMPONENT, -MIN_DIRECTION_COMPONENT, r[k] < 0.0 || (r[k] == 0.0 && bitcast<u32>(r[k]) != 0u));
        }
    }
    return r;
}

// The ray sheared onto +kz (see `ShearedRay` in src/scene/bvh.rs).
struct ShearedRay {
    origin: vec3<f32>,
    row_x: vec3<f32>,
    row_y: vec3<f32>,
    row_z: vec3<f32>,
}

fn sheared_ray(origin: vec3<f32>, d: vec3<f32>) -> ShearedRay {
    let a = abs(d);
    var kz = 2u;
    if a.x > a.y {
        if a.x > a.z { kz = 0u; }
    } else if a.y > a.z {
        kz = 1u;
    }
    var kx = (kz + 1u) % 3u;
    var ky = (kz + 2u) % 3u;
    if d[kz] < 0.0 {
        let t = kx;
        kx = ky;
        ky = t;
    }
    let sz = 1.0 / d[kz];
    let sx = d[kx] * sz;
    let sy = d[ky] * sz;
    var row_x = vec3<f32>(0.0);
    row_x[kx] = 1.0;
    row_x[kz] = -sx;
    var row_y = vec3<f32>(0.0);
    row_y[ky] = 1.0;
    row_y[kz] = -sy;
    var row_z = vec3<f32>(0.0);
    row_z[kz] = sz;
    return ShearedRay(origin, row_x, row_y, row_z);
}

fn dot3(a: vec3<f32>, b: vec3<f32>) -> f32 {
    return a.x * b.x + a.y * b.y + a.z * b.z;
}

// a·b − c·d with the products kept exactly (fma gives each product's rounding error), so the
// sign is right even where the f32 difference rounds to zero.
fn exact_difference(a: f32, b: f32, c: f32, d: f32) -> f32 {
    let p = a * b;
    let q = c * d;
    let ep = fma(a, b, -p);
    let eq = fma(c, d, -q);
    return (p - q) + (ep - eq);
}

// (t, b1, b2) of a hit with 0 < t < t_max, or t = -1 for a miss.
fn intersect_triangle(r: ShearedRay, v0: vec3<f32>, v1: vec3<f32>, v2: vec3<f32>, t_max: f32) -> vec3<f32> {
    let miss = vec3<f32>(-1.0, 0.0, 0.0);
    let a = v0 - r.origin;
    let b = v1 - r.origin;
    let c = v2 - r.origin;
    let ax = dot3(r.row_x, a);
    let ay = dot3(r.row_y, a);
    let bx = dot3(r.row_x, b);
    let by = dot3(r.row_y, b);
    let cx = dot3(r.row_x, c);
    let cy = dot3(r.row_y, c);
    var u = cx * by - cy * bx;
    var v = ax * cy - ay * cx;
    var w = bx * ay - by * ax;
    if u == 0.0 || v == 0.0 || w == 0.0 {
        u = exact_difference(cx, by, cy, bx);
        v = exact_difference(ax, cy, ay, cx);
        w = exact_difference(bx, ay, by, ax);
    }
    if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
        return miss;
    }
    let det = u + v + w;
    if det == 0.0 {
        return miss;
    }
    let t_scaled = u * dot3(r.row_z, a) + v * dot3(r.row_z, b) + w * dot3(r.row_z, c);
    let inv_det = 1.0 / det;
    let t = t_scaled * inv_det;
    if t > 0.0 && t < t_max {
        return vec3<f32>(t, v * inv_det, w * inv_det);
    }
    return miss;
}

// Whether the ray enters the box at some t in [0, t_max].
fn hits_box(origin: vec3<f32>, inv_dir: vec3<f32>, lo: vec3<f32>, hi: vec3<f32>, t_max: f32) -> bool {
    let t0 = (lo - origin) * inv_dir;
    let t1 = (hi - origin) * inv_dir;
    let near = min(t0, t1);
    let far = max(t0, t1);
    let t_in = max(max(near.x, near.y), max(near.z, 0.0));
    let t_out = min(min(far.x, far.y), min(far.z, t_max));
    return t_in <= t_out;
}

struct ClosestHit {
    // t of the hit, or -1 for none.
    t: f32,
    // The triangle's index in the mesh.
    triangle: u32,
    barycentrics: vec2<f32>,
}

fn closest_hit(origin: vec3<f32>, dir: vec3<f32>, t_max: f32) -> ClosestHit {
    var best = ClosestHit(-1.0, 0u, vec2<f32>(0.0));
    let d = traversal_direction(dir);
    let r = sheared_ray(origin, d);
    let inv_dir = 1.0 / d;
    var t_best = t_max;
    var stack: array<u32, BVH_STACK>;
    var top = 1u;
    stack[0] = 0u;
    while top > 0u {
        top -= 1u;
        let node = stack[top];
        for (var k = 0u; k < 8u; k++) {
            let c = bvh_nodes[node].children[k];
            if c.index == EMPTY_CHILD || !hits_box(origin, inv_dir, c.lo, c.hi, t_best) {
                continue;
            }
            if c.count == 0u {
                if top < BVH_STACK {
                    stack[top] = c.index;
                    top += 1u;
                }
                continue;
            }
            for (var p = c.index; p < c.index + c.count; p++) {
                let tri = bvh_triangles[p];
                let h = intersect_triangle(r, tri.v0, tri.v1, tri.v2, t_best);
                if h.x > 0.0 {
                    t_best = h.x;
                    best = ClosestHit(h.x, tri.mesh_index, h.yz);
                }
            }
        }
    }
    return best;
}

fn occluded(origin: vec3<f32>, dir: vec3<f32>, t_max: f32) -> bool {
    let d = traversal_direction(dir);
    let r = sheared_ray(origin, d);
    let inv_dir = 1.0 / d;
    var stack: array<u32, BVH_STACK>;
    var top = 1u;
    stack[0] = 0u;
    while top > 0u {
        top -= 1u;
        let node = stack[top];
        for (var k = 0u; k < 8u; k++) {
            let c = bvh_nodes[node].children[k];
            if c.index == EMPTY_CHILD || !hits_box(origin, inv_dir, c.lo, c.hi, t_max) {
                continue;
            }
            if c.count == 0u {
                if top < BVH_STACK {
                    stack[top] = c.index;
                    top += 1u;
                }
                continue;
            }
            for (var p = c.index; p < c.index + c.count; p++) {
                let tri = bvh_triangles[p];
                if intersect_triangle(r, tri.v0, tri.v1, tri.v2, t_max).x > 0.0 {
                    return true;
                }
            }
        }
    }
    return false;
}
