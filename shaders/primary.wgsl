// Primary hits: each camera ray traced once to the closest surface and turned into a shading
// point exactly as `estimator::shading::shade_primary` does — the hit record of
// `Bvh::hit_record`, the silhouette fallback to the geometric normal, the Wächter-Binder
// shadow-ray origin, and the material with its base-colour texture (bilinear, wrapping).
//
// Group 1: 0 parameters, 1 triangle attributes (mesh order), 2 materials, 3 texels,
// 4 camera rays, 5 shading points (out).

struct PrimaryParams {
    count: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

struct TriangleAttributes {
    p0: vec3<f32>,
    material: u32,
    p1: vec3<f32>,
    _pad1: u32,
    p2: vec3<f32>,
    _pad2: u32,
    geometric_normal: vec3<f32>,
    _pad3: u32,
    n0: vec3<f32>,
    _pad4: u32,
    n1: vec3<f32>,
    _pad5: u32,
    n2: vec3<f32>,
    _pad6: u32,
    uv0: vec2<f32>,
    uv1: vec2<f32>,
    uv2: vec2<f32>,
    _pad7: vec2<u32>,
}

struct Material {
    base_color: vec3<f32>,
    metallic: f32,
    specular_color: vec3<f32>,
    roughness: f32,
    specular_factor: f32,
    texture_offset: u32,
    // 0 for no texture.
    texture_width: u32,
    texture_height: u32,
}

struct CameraRay {
    origin: vec3<f32>,
    _pad0: u32,
    dir: vec3<f32>,
    _pad1: u32,
}

@group(1) @binding(0) var<uniform> params: PrimaryParams;
@group(1) @binding(1) var<storage, read> attributes: array<TriangleAttributes>;
@group(1) @binding(2) var<storage, read> materials: array<Material>;
@group(1) @binding(3) var<storage, read> texels: array<vec4<f32>>;
@group(1) @binding(4) var<storage, read> rays: array<CameraRay>;
@group(1) @binding(5) var<storage, read_write> points: array<GpuPoint>;

// Rust's f32::rem_euclid(x, 1.0).
fn wrap_unit(x: f32) -> f32 {
    let r = x % 1.0;
    return select(r, r + 1.0, r < 0.0);
}

fn texel_at(m: Material, x: i32, y: i32) -> vec3<f32> {
    let w = i32(m.texture_width);
    let h = i32(m.texture_height);
    let i = ((x % w) + w) % w;
    let j = ((y % h) + h) % h;
    return texels[m.texture_offset + u32(j * w + i)].xyz;
}

fn base_color_at(m: Material, uv_in: vec2<f32>) -> vec3<f32> {
    if m.texture_width == 0u {
        return m.base_color;
    }
    // Non-finite coordinates read texel (0, 0)'s neighbourhood, as on the CPU.
    let finite = abs(uv_in.x) <= F32_MAX && abs(uv_in.y) <= F32_MAX;
    let uv = select(vec2<f32>(0.0), uv_in, finite);
    let x = wrap_unit(uv.x) * f32(m.texture_width) - 0.5;
    let y = wrap_unit(uv.y) * f32(m.texture_height) - 0.5;
    let x0 = floor(x);
    let y0 = floor(y);
    let fx = x - x0;
    let fy = y - y0;
    let i = i32(x0);
    let j = i32(y0);
    let a = texel_at(m, i, j);
    let b = texel_at(m, i + 1, j);
    let c = texel_at(m, i, j + 1);
    let d = texel_at(m, i + 1, j + 1);
    let top = a + (b - a) * fx;
    let bottom = c + (d - c) * fx;
    return m.base_color * (top + (bottom - top) * fy);
}

// `offset_ray_origin` of src/scene/bvh.rs (Wächter & Binder 2019).
fn offset_coordinate(x: f32, n: f32) -> f32 {
    if abs(x) < 1.0 / 32.0 {
        return x + (1.0 / 65536.0) * n;
    }
    var steps = i32(256.0 * n);
    if x < 0.0 {
        steps = -steps;
    }
    return bitcast<f32>(bitcast<i32>(x) + steps);
}

fn offset_ray_origin(p: vec3<f32>, n: vec3<f32>) -> vec3<f32> {
    return vec3<f32>(offset_coordinate(p.x, n.x), offset_coordinate(p.y, n.y), offset_coordinate(p.z, n.z));
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    let k = gid.x + gid.y * groups.x * 64u;
    if k >= params.count {
        return;
    }
    let ray = rays[k];
    var out: GpuPoint;
    let hit = closest_hit(ray.origin, ray.dir, F32_MAX);
    if hit.t < 0.0 {
        out.kind = POINT_BACKGROUND;
        out.origin = ray.dir;
        points[k] = out;
        return;
    }
    let tri = attributes[hit.triangle];
    let b1 = hit.barycentrics.x;
    let b2 = hit.barycentrics.y;
    let b0 = 1.0 - b1 - b2;
    let position = tri.p0 + b1 * (tri.p1 - tri.p0) + b2 * (tri.p2 - tri.p0);
    let ng = tri.geometric_normal;
    let interpolated = b0 * tri.n0 + b1 * tri.n1 + b2 * tri.n2;
    let inv_len = 1.0 / sqrt(dot_ordered(interpolated, interpolated));
    var shading = ng;
    if inv_len > 0.0 && inv_len <= F32_MAX {
        shading = interpolated * inv_len;
    }
    let sign = select(-1.0, 1.0, dot_ordered(ng, ray.dir) <= 0.0);
    let geometric_normal = sign * ng;
    let shading_normal = sign * shading;
    let uv = b0 * tri.uv0 + b1 * tri.uv1 + b2 * tri.uv2;
    let wo_world = -ray.dir;
    let n = select(geometric_normal, shading_normal, dot_ordered(shading_normal, wo_world) > 0.0);
    let basis = shading_basis(n);
    let m = materials[tri.material];
    out.kind = POINT_SURFACE;
    out.origin = offset_ray_origin(position, geometric_normal);
    out.geometric_normal = geometric_normal;
    out.material = tri.material;
    out.tangent = basis.tangent;
    out.bitangent = basis.bitangent;
    out.normal = basis.normal;
    out.wo = to_local(basis, wo_world);
    out.base_color = base_color_at(m, uv);
    out.metallic = m.metallic;
    out.specular_color = m.specular_color;
    out.roughness = m.roughness;
    out.specular_factor = m.specular_factor;
    points[k] = out;
}
