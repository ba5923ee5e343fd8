// The glTF metallic-roughness material of src/brdf/material.rs in the shading basis's local
// coordinates (normal = +Z): a GGX specular lobe with separable Smith masking-shadowing and Schlick's
// Fresnel (src/brdf/ggx.rs), and a Lambertian diffuse lobe (src/brdf/lambert.rs), sampled one
// lobe at a time with the one-sample mixture density. Same operations in the same order as
// the CPU, so the same random numbers give the same directions up to rounding.

const FRAC_1_PI: f32 = 0.318309886183791;
const FRAC_PI_2: f32 = 1.57079632679490;
const FRAC_PI_4: f32 = 0.785398163397448;
const MIN_ALPHA: f32 = 1e-3;
const DIELECTRIC_F0: f32 = 0.04;
const MIN_LOBE_PROBABILITY: f32 = 0.1;

struct MaterialParams {
    base_color: vec3<f32>,
    metallic: f32,
    specular_factor: f32,
    f0_dielectric: vec3<f32>,
    alpha: f32,
    has_specular: bool,
    has_diffuse: bool,
}

fn unit_interval(x: f32) -> f32 {
    return select(0.0, min(x, 1.0), x > 0.0);
}

fn max_element(v: vec3<f32>) -> f32 {
    return max(max(v.x, v.y), v.z);
}

fn material_params(p: GpuPoint) -> MaterialParams {
    let base_color = min(max(p.base_color, vec3<f32>(0.0)), vec3<f32>(1.0));
    let metallic = unit_interval(p.metallic);
    let specular_factor = unit_interval(p.specular_factor);
    let f0 = min(max(p.specular_color, vec3<f32>(0.0)) * DIELECTRIC_F0, vec3<f32>(1.0));
    let r = unit_interval(p.roughness);
    return MaterialParams(
        base_color, metallic, specular_factor, f0, max(r * r, MIN_ALPHA),
        metallic > 0.0 || specular_factor > 0.0,
        metallic < 1.0 && max_element(base_color) > 0.0,
    );
}

fn fresnel_schlick(f0: vec3<f32>, cos_theta: f32) -> vec3<f32> {
    let m = 1.0 - clamp(cos_theta, 0.0, 1.0);
    let m2 = m * m;
    let m5 = m2 * m2 * m;
    return f0 + (vec3<f32>(1.0) - f0) * m5;
}

fn ggx_s(alpha: f32, w: vec3<f32>) -> f32 {
    let a2 = alpha * alpha;
    return sqrt(w.z * w.z + a2 * (w.x * w.x + w.y * w.y));
}

fn ggx_d(alpha: f32, h: vec3<f32>) -> f32 {
    if h.z <= 0.0 {
        return 0.0;
    }
    let a2 = alpha * alpha;
    let t = h.x * h.x + h.y * h.y + a2 * h.z * h.z;
    return a2 * FRAC_1_PI / (t * t);
}

struct MicrofacetEval {
    valid: bool,
    cos_theta_h: f32,
    f_unit_fresnel: f32,
    pdf_wi: f32,
}

fn eval_reflection(alpha: f32, wo: vec3<f32>, wi: vec3<f32>) -> MicrofacetEval {
    var out = MicrofacetEval(false, 0.0, 0.0, 0.0);
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return out;
    }
    let sum = wo + wi;
    let len_sq = dot_ordered(sum, sum);
    if len_sq <= 0.0 {
        return out;
    }
    let h = sum / sqrt(len_sq);
    let d = ggx_d(alpha, h);
    let so = ggx_s(alpha, wo);
    let si = ggx_s(alpha, wi);
    out.valid = true;
    out.f_unit_fresnel = d / ((wo.z + so) * (wi.z + si));
    out.pdf_wi = d / (2.0 * (wo.z + so));
    out.cos_theta_h = clamp(0.5 * (dot_ordered(wo, h) + dot_ordered(wi, h)), 0.0, 1.0);
    return out;
}

fn sample_visible_normal(alpha: f32, wo: vec3<f32>, u: vec2<f32>) -> vec3<f32> {
    let a = alpha;
    let vh = unit_vector(vec3<f32>(a * wo.x, a * wo.y, wo.z));
    let len_sq = vh.x * vh.x + vh.y * vh.y;
    var t1 = vec3<f32>(1.0, 0.0, 0.0);
    if len_sq > 0.0 {
        t1 = vec3<f32>(-vh.y, vh.x, 0.0) / sqrt(len_sq);
    }
    let t2 = vec3<f32>(vh.y * t1.z - t1.y * vh.z, vh.z * t1.x - t1.z * vh.x, vh.x * t1.y - t1.x * vh.y);
    let r = sqrt(u.x);
    let sc = sin_cos(TAU * u.y);
    let p1 = r * sc.c;
    let p2_disk = r * sc.s;
    let blend = 0.5 * (1.0 + vh.z);
    let p2 = (1.0 - blend) * sqrt(max(1.0 - p1 * p1, 0.0)) + blend * p2_disk;
    let nh = t1 * p1 + t2 * p2 + vh * sqrt(max(1.0 - p1 * p1 - p2 * p2, 0.0));
    return unit_vector(vec3<f32>(a * nh.x, a * nh.y, max(nh.z, 0.0)));
}

fn sample_concentric_disk(u: vec2<f32>) -> vec2<f32> {
    let a = 2.0 * u.x - 1.0;
    let b = 2.0 * u.y - 1.0;
    if a == 0.0 && b == 0.0 {
        return vec2<f32>(0.0);
    }
    var r = b;
    var phi = FRAC_PI_2 - FRAC_PI_4 * (a / b);
    if abs(a) > abs(b) {
        r = a;
        phi = FRAC_PI_4 * (b / a);
    }
    let sc = sin_cos(phi);
    return vec2<f32>(r * sc.c, r * sc.s);
}

fn sample_cosine_hemisphere(u: vec2<f32>) -> vec3<f32> {
    let d = sample_concentric_disk(u);
    return vec3<f32>(d.x, d.y, sqrt(max(1.0 - (d.x * d.x + d.y * d.y), 0.0)));
}

fn specular_probability(p: MaterialParams, wo: vec3<f32>) -> f32 {
    if !p.has_specular {
        return 0.0;
    }
    if !p.has_diffuse {
        return 1.0;
    }
    let cos_o = wo.z;
    let one_minus_metallic = 1.0 - p.metallic;
    let fresnel_dielectric = fresnel_schlick(p.f0_dielectric, cos_o) * p.specular_factor;
    let fresnel_metal = fresnel_schlick(p.base_color, cos_o);
    let albedo_specular = luminance(fresnel_dielectric * one_minus_metallic + fresnel_metal * p.metallic);
    let albedo_diffuse = one_minus_metallic * (1.0 - max_element(fresnel_dielectric)) * luminance(p.base_color);
    let total = albedo_specular + albedo_diffuse;
    var share = 0.5;
    if total > 0.0 {
        share = albedo_specular / total;
    }
    return clamp(share, MIN_LOBE_PROBABILITY, 1.0 - MIN_LOBE_PROBABILITY);
}

fn eval_with(p: MaterialParams, m: MicrofacetEval) -> vec3<f32> {
    let one_minus_metallic = 1.0 - p.metallic;
    let fresnel_dielectric = fresnel_schlick(p.f0_dielectric, m.cos_theta_h) * p.specular_factor;
    let fresnel_metal = fresnel_schlick(p.base_color, m.cos_theta_h);
    let specular = (fresnel_dielectric * one_minus_metallic + fresnel_metal * p.metallic) * m.f_unit_fresnel;
    let diffuse_weight = FRAC_1_PI * one_minus_metallic * (1.0 - max_element(fresnel_dielectric));
    return specular + p.base_color * diffuse_weight;
}

// f_r(wo, wi) without the cosine (`Brdf::eval`).
fn material_eval(p: MaterialParams, wo: vec3<f32>, wi: vec3<f32>) -> vec3<f32> {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return vec3<f32>(0.0);
    }
    if !p.has_specular {
        return p.base_color * FRAC_1_PI;
    }
    let m = eval_reflection(p.alpha, wo, wi);
    if !m.valid {
        return vec3<f32>(0.0);
    }
    return eval_with(p, m);
}

// The mixture's solid-angle density of wi (`Brdf::pdf`).
fn material_pdf(p: MaterialParams, wo: vec3<f32>, wi: vec3<f32>) -> f32 {
    if wo.z <= 0.0 || wi.z <= 0.0 {
        return 0.0;
    }
    let p_spec = specular_probability(p, wo);
    let pdf_diffuse = (1.0 - p_spec) * (max(wi.z, 0.0) * FRAC_1_PI);
    if p.has_specular && p_spec > 0.0 {
        let m = eval_reflection(p.alpha, wo, wi);
        var pdf_spec = 0.0;
        if m.valid {
            pdf_spec = m.pdf_wi;
        }
        return pdf_diffuse + p_spec * pdf_spec;
    }
    return pdf_diffuse;
}

struct BrdfSample {
    valid: bool,
    wi: vec3<f32>,
    pdf: f32,
    f: vec3<f32>,
}

// `Brdf::sample`: the lobe chosen with u_lobe, the direction with u.
fn material_sample(p: MaterialParams, wo: vec3<f32>, u: vec2<f32>, u_lobe: f32) -> BrdfSample {
    var out = BrdfSample(false, vec3<f32>(0.0), 0.0, vec3<f32>(0.0));
    if wo.z <= 0.0 {
        return out;
    }
    let p_spec = specular_probability(p, wo);
    var wi: vec3<f32>;
    if u_lobe < p_spec {
        let h = sample_visible_normal(p.alpha, wo, u);
        wi = 2.0 * dot_ordered(wo, h) * h - wo;
        if wi.z <= 0.0 {
            return out;
        }
    } else {
        wi = sample_cosine_hemisphere(u);
    }
    // `Params::eval_pdf`.
    if wi.z <= 0.0 {
        return out;
    }
    let pdf_diffuse = (1.0 - p_spec) * (max(wi.z, 0.0) * FRAC_1_PI);
    var f = p.base_color * FRAC_1_PI;
    var pdf = pdf_diffuse;
    if p.has_specular {
        let m = eval_reflection(p.alpha, wo, wi);
        if !m.valid {
            return out;
        }
        if p_spec > 0.0 {
            pdf = pdf_diffuse + p_spec * m.pdf_wi;
        }
        f = eval_with(p, m);
    }
    if pdf > 0.0 {
        out = BrdfSample(true, wi, pdf, f);
    }
    return out;
}
