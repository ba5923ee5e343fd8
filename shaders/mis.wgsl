// The per-frame estimators `env`, `brdf` and `mis` (src/estimator/per_frame.rs): at each surface
// point, n_env directions from the environment distribution and n_brdf from the BRDF, combined
// with the balance heuristic,
//     F = Σ_k f(ω_k) L(ω_k) cos θ_k V(ω_k) / (n_env p_env(ω_k) + n_brdf p_brdf(ω_k)),
// each sample k drawing its random numbers from the stream (seed, frame, point, k) as the CPU
// does, and tracing a shadow ray only where the term is non-zero.
//
// Group 1: 0 parameters, 1 shading points, 2 env_tables, 3 dist_texels, 4 env_texels,
// 5 per-point results (`main`), 6 per-sample records (`probe`, for the parity tests).
//
// Reference: E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo
// Rendering", SIGGRAPH 1995.

struct MisParams {
    point_count: u32,
    seed: u32,
    sequence_index: u32,
    n_env: u32,
    n_brdf: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
    env: EnvParams,
}

struct PointResult {
    radiance: vec3<f32>,
    shadow_rays: u32,
    shading_samples: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

// One sample as drawn, before visibility (`probe`).
struct SampleRecord {
    wi: vec3<f32>,
    // 0: the technique gave no sample; 1: a sample; 2: a sample whose shadow ray is traced and
    // reaches the environment; 3: traced and blocked.
    status: u32,
    f: vec3<f32>,
    pdf_env: f32,
    radiance: vec3<f32>,
    pdf_brdf: f32,
}

@group(1) @binding(0) var<uniform> params: MisParams;
// The distribution's parameters, copied from `params` at the start of each entry point (env.wgsl
// reads them by this name).
var<private> env: EnvParams;
@group(1) @binding(1) var<storage, read> points: array<GpuPoint>;
@group(1) @binding(2) var<storage, read> env_tables: array<f32>;
@group(1) @binding(3) var<storage, read> dist_texels: array<vec4<f32>>;
@group(1) @binding(4) var<storage, read> env_texels: array<vec4<f32>>;
@group(1) @binding(5) var<storage, read_write> results: array<PointResult>;
@group(1) @binding(6) var<storage, read_write> records: array<SampleRecord>;

fn point_frame(p: GpuPoint) -> Frame {
    return Frame(p.tangent, p.bitangent, p.normal);
}

fn any_nonzero(v: vec3<f32>) -> bool {
    return v.x != 0.0 || v.y != 0.0 || v.z != 0.0;
}

// The environment's radiance and the distribution's pdf in world direction d
// (`FrameInput::radiance_and_pdf`).
fn radiance_and_pdf(d: vec3<f32>) -> vec4<f32> {
    if env.same_resolution != 0u {
        let t = direction_to_texel(d, env.width, env.height);
        return vec4<f32>(env_texels[t.y * env.width + t.x].xyz, pdf_of_radiance(dist_texel(t.x, t.y)));
    }
    return vec4<f32>(env_radiance(d), env_pdf(d));
}

// Sample `s` of point `k`: technique env for s < n_env, else BRDF. The term's integrand parts.
fn draw(k: u32, p: GpuPoint, m: MaterialParams, s: u32) -> SampleRecord {
    var rec = SampleRecord(vec3<f32>(0.0), 0u, vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0.0);
    let frame = point_frame(p);
    var rng = sample_stream(params.seed, params.sequence_index, k, s);
    if s < params.n_env {
        let e = sample_env(next_vec2(&rng));
        rec.status = 1u;
        rec.wi = e.direction;
        rec.pdf_env = e.pdf;
        if env.same_resolution != 0u {
            rec.radiance = e.radiance;
        } else {
            rec.radiance = env_radiance(e.direction);
        }
        let wi = to_local(frame, e.direction);
        if wi.z > 0.0 {
            rec.f = material_eval(m, p.wo, wi);
            if params.n_brdf > 0u {
                rec.pdf_brdf = material_pdf(m, p.wo, wi);
            }
        }
        return rec;
    }
    let u = next_vec2(&rng);
    let b = material_sample(m, p.wo, u, next_f32(&rng));
    if !b.valid {
        return rec;
    }
    rec.status = 1u;
    rec.wi = to_world(frame, b.wi);
    rec.f = b.f;
    rec.pdf_brdf = b.pdf;
    if params.n_env > 0u {
        let lp = radiance_and_pdf(rec.wi);
        rec.radiance = lp.xyz;
        rec.pdf_env = lp.w;
    } else {
        rec.radiance = env_radiance(rec.wi);
    }
    return rec;
}

fn visible(p: GpuPoint, wi: vec3<f32>) -> bool {
    return dot_ordered(wi, p.geometric_normal) > 0.0 && !occluded(p.origin, wi, F32_MAX);
}

fn linear_index(gid: vec3<u32>, groups: vec3<u32>) -> u32 {
    return gid.x + gid.y * groups.x * 64u;
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    env = params.env;
    let k = linear_index(gid, groups);
    if k >= params.point_count {
        return;
    }
    let p = points[k];
    var out = PointResult(vec3<f32>(0.0), 0u, 0u, 0u, 0u, 0u);
    if p.kind != POINT_SURFACE {
        results[k] = out;
        return;
    }
    let m = material_params(p);
    let ne = f32(params.n_env);
    let nb = f32(params.n_brdf);
    let frame = point_frame(p);
    for (var s = 0u; s < params.n_env + params.n_brdf; s++) {
        let rec = draw(k, p, m, s);
        if rec.status == 0u {
            continue;
        }
        out.shading_samples += 1u;
        let cos = to_local(frame, rec.wi).z;
        let denom = ne * rec.pdf_env + nb * rec.pdf_brdf;
        if cos <= 0.0 || denom <= 0.0 || !any_nonzero(rec.f) || !any_nonzero(rec.radiance) {
            continue;
        }
        out.shadow_rays += 1u;
        if visible(p, rec.wi) {
            out.radiance += rec.f * rec.radiance * (cos / denom);
        }
    }
    results[k] = out;
}

// Every sample of every point as drawn, with its visibility: thread t is sample t % spp of
// point t / spp.
@compute @workgroup_size(64)
fn probe(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
    env = params.env;
    let t = linear_index(gid, groups);
    let spp = params.n_env + params.n_brdf;
    if spp == 0u || t >= params.point_count * spp {
        return;
    }
    let k = t / spp;
    let p = points[k];
    var rec = SampleRecord(vec3<f32>(0.0), 0u, vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0.0);
    if p.kind == POINT_SURFACE {
        rec = draw(k, p, material_params(p), t % spp);
        if rec.status == 1u {
            rec.status = select(3u, 2u, visible(p, rec.wi));
        }
    }
    records[t] = rec;
}
