// Environment importance sampling, the GPU twin of `EnvDistribution::sample` / `texel_pdf`
// (src/sampling/env.rs) with the binary-search sampler: the row from the marginal CDF, the
// texel from the row's conditional CDF, a direction uniform in solid angle inside the texel
// (linear in cos θ and in φ), and positions within a margin of a texel's edge re-checked against
// the texel their direction maps to. The pdf per unit solid angle is
// max(luminance − offset, 0) / Σ weights, piecewise constant over texels.
//
// The render kernel's group 1 binds: `env` (the distribution's parameters, in its uniform),
// `env_tables` (marginal CDF, conditional CDFs, cos θ bounds, as f32 at the offsets in `env`),
// `dist_texels` (the frame the distribution was built from) and `env_texels` (the frame being
// rendered, whose resolution may differ).

struct EnvParams {
    // The distribution's resolution.
    width: u32,
    height: u32,
    // The rendered environment's resolution.
    env_width: u32,
    env_height: u32,
    conditional_offset: u32,
    cos_offset: u32,
    // 1 when the pdf is constant (an all-black frame).
    uniform_weights: u32,
    // 1 when both frames have the same resolution (a sample's radiance is then its texel's).
    same_resolution: u32,
    luminance_offset: f32,
    inv_weight_sum: f32,
    margin_frac_u: f32,
    edge_margin_cos: f32,
}

const PI: f32 = 3.14159265358979;
const TAU: f32 = 6.28318530717959;
const ONE_MINUS_EPSILON: f32 = 0.99999994;
const F32_MIN_POSITIVE: f32 = 1.17549435e-38;

fn luminance(c: vec3<f32>) -> f32 {
    return 0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z;
}

// Non-finite and subnormal or negative values count as zero (`distribution::sanitise`).
fn sanitise(x: f32) -> f32 {
    return select(0.0, x, abs(x) <= F32_MAX && x >= F32_MIN_POSITIVE);
}

fn direction_to_uv(d: vec3<f32>) -> vec2<f32> {
    var u = atan2(d.x, -d.z) * (0.5 / PI);
    if u < 0.0 {
        u += 1.0;
    }
    if u >= 1.0 {
        u = 0.0;
    }
    let v = acos(clamp(d.y, -1.0, 1.0)) * (1.0 / PI);
    return vec2<f32>(u, v);
}

fn direction_to_texel(d: vec3<f32>, w: u32, h: u32) -> vec2<u32> {
    let uv = direction_to_uv(d);
    return vec2<u32>(min(u32(uv.x * f32(w)), w - 1u), min(u32(uv.y * f32(h)), h - 1u));
}

fn direction_at(cos_theta: f32, phi: f32) -> vec3<f32> {
    let sin_theta = sqrt(max((1.0 - cos_theta) * (1.0 + cos_theta), 0.0));
    let sc = sin_cos(phi);
    return vec3<f32>(sc.s * sin_theta, cos_theta, -sc.c * sin_theta);
}

fn dist_texel(i: u32, j: u32) -> vec3<f32> {
    return dist_texels[j * env.width + i].xyz;
}

fn env_radiance(d: vec3<f32>) -> vec3<f32> {
    let t = direction_to_texel(d, env.env_width, env.env_height);
    return env_texels[t.y * env.env_width + t.x].xyz;
}

fn pdf_of_radiance(radiance: vec3<f32>) -> f32 {
    if env.uniform_weights != 0u {
        return env.inv_weight_sum;
    }
    return max(sanitise(luminance(radiance)) - env.luminance_offset, 0.0) * env.inv_weight_sum;
}

// The solid-angle pdf of direction `d` (`EnvDistribution::pdf`).
fn env_pdf(d: vec3<f32>) -> f32 {
    let t = direction_to_texel(d, env.width, env.height);
    return pdf_of_radiance(dist_texel(t.x, t.y));
}

struct CdfPick {
    index: u32,
    frac: f32,
}

// `distribution::sample_cdf` over env_tables[offset .. offset + n + 1].
fn sample_cdf(offset: u32, n: u32, u: f32) -> CdfPick {
    var lo = 0u;
    var len = n;
    while len > 1u {
        let half = len / 2u;
        let mid = lo + half;
        if env_tables[offset + mid] <= u {
            lo = mid;
        }
        len -= half;
    }
    let c0 = env_tables[offset + lo];
    let width = env_tables[offset + lo + 1u] - c0;
    var du = 0.0;
    if width > 0.0 {
        du = (u - c0) / width;
    }
    return CdfPick(lo, clamp(du, 0.0, ONE_MINUS_EPSILON));
}

struct InTexel {
    direction: vec3<f32>,
    safe: bool,
}

fn direction_in_texel(i: u32, j: u32, frac: vec2<f32>) -> InTexel {
    let c0 = env_tables[env.cos_offset + j];
    let c1 = env_tables[env.cos_offset + j + 1u];
    let cos_theta = c0 + (c1 - c0) * frac.y;
    let phi = TAU * ((f32(i) + frac.x) / f32(env.width));
    let d = direction_at(cos_theta, phi);
    let m = env.margin_frac_u;
    let safe = frac.x > m && frac.x < 1.0 - m && cos_theta < c0 - env.edge_margin_cos
        && cos_theta > c1 + env.edge_margin_cos;
    return InTexel(d, safe);
}

struct EnvSample {
    direction: vec3<f32>,
    pdf: f32,
    // The distribution frame's radiance of the texel sampled.
    radiance: vec3<f32>,
    // That texel, (i, j) in the distribution's resolution.
    texel: vec2<u32>,
}

fn sample_env(u: vec2<f32>) -> EnvSample {
    let row = sample_cdf(0u, env.height, u.y);
    let j = row.index;
    let col = sample_cdf(env.conditional_offset + j * (env.width + 1u), env.width, u.x);
    let i = col.index;
    var frac = vec2<f32>(col.frac, row.frac);
    var at = direction_in_texel(i, j, frac);
    var texel = vec2<u32>(i, j);
    if !at.safe {
        // `sample_near_edge`: pull the position towards the texel's centre until its direction
        // maps back to the texel.
        let span_cos = env_tables[env.cos_offset + j] - env_tables[env.cos_offset + j + 1u];
        var margin = min(vec2<f32>(0.1 * env.margin_frac_u, 0.1 * env.edge_margin_cos / span_cos), vec2<f32>(0.5));
        texel = direction_to_texel(at.direction, env.width, env.height);
        for (var n = 0u; n < 40u; n++) {
            if all(texel == vec2<u32>(i, j)) {
                break;
            }
            frac = clamp(frac, margin, vec2<f32>(1.0) - margin);
            margin = min(margin * 2.0, vec2<f32>(0.5));
            at = direction_in_texel(i, j, frac);
            texel = direction_to_texel(at.direction, env.width, env.height);
        }
    }
    let radiance = dist_texel(texel.x, texel.y);
    return EnvSample(at.direction, pdf_of_radiance(radiance), radiance, texel);
}
