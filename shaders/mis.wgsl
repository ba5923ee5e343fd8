// The per-frame estimators `env`, `brdf` and `mis` (src/estimator/per_frame.rs): at each surface
// point, n_env directions from the environment distribution and n_brdf from the BRDF, combined
// with the balance heuristic,
//     F = Σ_k f(ω_k) L(ω_k) cos θ_k V(ω_k) / (n_env p_env(ω_k) + n_brdf p_brdf(ω_k)),
// each sample k drawing its random numbers from the counter-based generator keyed by
// (seed, position, point, k) as the CPU does, and tracing a shadow ray only where the term is
// non-zero.
//
// Group 1: 0 parameters, 1 shading points, 2 env_tables, 3 dist_texels, 4 env_texels,
// 5 per-point results (`main`, `bir`), 6 per-sample records (`probe`, for the parity tests).
//
// A dispatch covers one tile of consecutive points (`point_count` of them, the first being the
// image's point `first_point`): the buffers hold the tile's points, results and records, and
// the random numbers are keyed by the image's point index, `first_point + k`.
//
// `bir` is bidirectional importance resampling (src/estimator/bir.rs) in the same module.
//
// Reference: E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo
// Rendering", SIGGRAPH 1995.

struct MisParams {
    point_count: u32,
    seed: u32,
    position: u32,
    n_env: u32,
    n_brdf: u32,
    // BIR: candidates per point (M; the resampled count N is n_env + n_brdf) and their source
    // (0 environment, 1 BRDF, 2 the defensive mixture of both).
    candidates: u32,
    bir_source: u32,
    first_point: u32,
    env: EnvParams,
    // 0: every sample its own random numbers; 1: each technique's samples at a pixel's
    // `per_pixel` points are one Owen-scrambled Sobol' net (src/estimator/per_frame.rs).
    sampler: u32,
    per_pixel: u32,
    _pad0: u32,
    _pad1: u32,
}

// The technique tags of the pixels' nets (`NET_ENV`, `NET_BRDF` on the CPU).
const NET_ENV: u32 = 0x656e7600u;
const NET_BRDF: u32 = 0x62726400u;

// The uniforms of sample `j` of `n` of one technique at the tile's point `k`: `own` (the
// sample's stream) or, with the Sobol' sampler, point `sub · n + j` of the pixel's net.
fn light_uniforms(k: u32, technique: u32, n: u32, j: u32, own: vec2<f32>) -> vec2<f32> {
    if params.sampler == 0u {
        return own;
    }
    let key = params.first_point + k;
    let per_pixel = max(params.per_pixel, 1u);
    let net = scrambled_sobol(params.seed, params.position, key / per_pixel, technique);
    return sobol_point(net, (key % per_pixel) * n + j);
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

fn point_basis(p: GpuPoint) -> ShadingBasis {
    return ShadingBasis(p.tangent, p.bitangent, p.normal);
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

// Sample `s` of the tile's point `k`: technique env for s < n_env, else BRDF. The term's
// integrand parts.
fn draw(k: u32, p: GpuPoint, m: MaterialParams, s: u32) -> SampleRecord {
    var rec = SampleRecord(vec3<f32>(0.0), 0u, vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0.0);
    let basis = point_basis(p);
    var rng = sample_rng(params.seed, params.position, params.first_point + k, s);
    if s < params.n_env {
        let own = next_vec2(&rng);
        let e = sample_env(light_uniforms(k, NET_ENV, params.n_env, s, own));
        rec.status = 1u;
        rec.wi = e.direction;
        rec.pdf_env = e.pdf;
        if env.same_resolution != 0u {
            rec.radiance = e.radiance;
        } else {
            rec.radiance = env_radiance(e.direction);
        }
        let wi = to_local(basis, e.direction);
        if wi.z > 0.0 {
            rec.f = material_eval(m, p.wo, wi);
            if params.n_brdf > 0u {
                rec.pdf_brdf = material_pdf(m, p.wo, wi);
            }
        }
        return rec;
    }
    let own = next_vec2(&rng);
    let u = light_uniforms(k, NET_BRDF, params.n_brdf, s - params.n_env, own);
    let b = material_sample(m, p.wo, u, next_f32(&rng));
    if !b.valid {
        return rec;
    }
    rec.status = 1u;
    rec.wi = to_world(basis, b.wi);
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
    let basis = point_basis(p);
    for (var s = 0u; s < params.n_env + params.n_brdf; s++) {
        let rec = draw(k, p, m, s);
        if rec.status == 0u {
            continue;
        }
        out.shading_samples += 1u;
        let cos = to_local(basis, rec.wi).z;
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

// ---- Bidirectional importance resampling (src/estimator/bir.rs) ----
//
// M candidates x_j ~ q from the environment, the BRDF or their mixture, weighted by the
// unshadowed target p̂ = lum(f L cos) over q; N of them resampled systematically (one offset, N
// evenly spaced points on the weights' CDF) and only those traced:
//     F = (W / M) · (1/N) Σ_k f(y_k) L(y_k) cos θ_k V(y_k) / p̂(y_k),   W = Σ_j p̂(x_j) / q(x_j).
// The CPU keeps the candidates in a list; here they are drawn twice from their counter-based
// random numbers (once for W, once while walking the CDF), with the same arithmetic in the same
// order, so no per-point storage is needed.
//
// References: D. Burke, A. Ghosh, W. Heidrich, "Bidirectional Importance Sampling for Direct
// Illumination", EGSR 2005; J. Talbot, D. Cline, P. Egbert, "Importance Resampling for Global
// Illumination", EGSR 2005.

struct BirCandidate {
    // 0: no candidate (q = 0 or no BRDF sample); 1: a candidate of zero target; 2: a candidate
    // with p̂ > 0.
    status: u32,
    wi: vec3<f32>,
    unshadowed: vec3<f32>,
    target_value: f32,
    q: f32,
}

fn bir_candidate(k: u32, p: GpuPoint, m: MaterialParams, j: u32) -> BirCandidate {
    var c = BirCandidate(0u, vec3<f32>(0.0), vec3<f32>(0.0), 0.0, 0.0);
    let basis = point_basis(p);
    var rng = sample_rng(params.seed, params.position, params.first_point + k, j);
    let u = next_vec2(&rng);
    var from_env = params.bir_source == 0u;
    if params.bir_source == 2u {
        from_env = next_f32(&rng) < 0.5;
    }
    var radiance: vec3<f32>;
    if from_env {
        let e = sample_env(u);
        c.wi = e.direction;
        c.q = e.pdf;
        if params.bir_source == 2u {
            c.q = 0.5 * (e.pdf + material_pdf(m, p.wo, to_local(basis, e.direction)));
        }
        if env.same_resolution != 0u {
            radiance = e.radiance;
        } else {
            radiance = env_radiance(e.direction);
        }
    } else {
        let b = material_sample(m, p.wo, u, next_f32(&rng));
        if !b.valid {
            return c;
        }
        c.wi = to_world(basis, b.wi);
        if params.bir_source == 2u {
            let lp = radiance_and_pdf(c.wi);
            radiance = lp.xyz;
            c.q = 0.5 * (lp.w + b.pdf);
        } else {
            radiance = env_radiance(c.wi);
            c.q = b.pdf;
        }
    }
    if !(c.q > 0.0) {
        return c;
    }
    c.status = 1u;
    let wi = to_local(basis, c.wi);
    if wi.z <= 0.0 {
        return c;
    }
    c.unshadowed = material_eval(m, p.wo, wi) * radiance * wi.z;
    c.target_value = luminance(c.unshadowed);
    if c.target_value > 0.0 {
        c.status = 2u;
    }
    return c;
}

@compute @workgroup_size(64)
fn bir(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) groups: vec3<u32>) {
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
    let big_m = max(params.candidates, 1u);
    let n = params.n_env + params.n_brdf;
    // Pass 1: W and the number of candidates with p̂ > 0.
    var total = 0.0;
    var count = 0u;
    for (var j = 0u; j < big_m; j++) {
        let c = bir_candidate(k, p, m, j);
        if c.status == 0u {
            continue;
        }
        out.shading_samples += 1u;
        if c.status == 2u {
            total += c.target_value / c.q;
            count += 1u;
        }
    }
    if count == 0u || n == 0u || total != total || total <= 0.0 {
        results[k] = out;
        return;
    }
    var rng = sample_rng(params.seed, params.position, params.first_point + k, big_m);
    let offset = next_f32(&rng);
    // Pass 2: walk the CDF of the same candidates. `cur` is the `index`-th candidate with
    // p̂ > 0 and `cumulative` the weights' sum up to it; `next_j` the next raw draw.
    var next_j = 0u;
    var running = 0.0;
    var cur = BirCandidate(0u, vec3<f32>(0.0), vec3<f32>(0.0), 0.0, 0.0);
    loop {
        cur = bir_candidate(k, p, m, next_j);
        next_j += 1u;
        if cur.status == 2u {
            break;
        }
    }
    running += cur.target_value / cur.q;
    var index = 0u;
    var sum = vec3<f32>(0.0);
    for (var s = 0u; s < n; s++) {
        let t = (f32(s) + offset) / f32(n) * total;
        while index + 1u < count && running <= t {
            loop {
                cur = bir_candidate(k, p, m, next_j);
                next_j += 1u;
                if cur.status == 2u {
                    break;
                }
            }
            running += cur.target_value / cur.q;
            index += 1u;
        }
        out.shadow_rays += 1u;
        if visible(p, cur.wi) {
            sum += cur.unshadowed / cur.target_value;
        }
    }
    out.radiance = sum * (total / (f32(big_m) * f32(n)));
    results[k] = out;
}
