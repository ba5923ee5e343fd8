// The particle filter (src/estimator/particle_filter/), one thread per shading point: the GPU
// twin of `FrameContext::step_point`. Each point's particles and state stay in storage buffers
// from frame to frame; the host rebuilds the frame's shared tables (the normaliser's shared
// directions, the bright texels, the rest distribution, the carried residual's weight) exactly as
// the CPU filter does and uploads them, so the kernel runs the per-point steps only:
//   normaliser Ẑ_c (shared cosine sum + glossy residual, carried over as a control variate),
//   BIR initialisation (frame 0, or a point whose particles lost all weight),
//   reweighting by the capped incremental weight, births for the appearing mass, resampling of
//   particles ∪ births, Metropolis-Hastings moves (random walk, environment, BRDF), and the
//   estimate L̂_c = Ẑ_c − lum(Ẑ) Σ W (1 − V) h_c (+ the bright texels' part when they are apart).
// The random numbers are the CPU's, stream for stream (same keys and sample indices), so a GPU
// frame and a CPU frame agree point by point until rounding flips a decision; statistically
// they are the same filter (tests/gpu_pf.rs).
//
// Differences from the CPU, none of which changes what is estimated: sums are in f32 (the CPU
// adds some in f64), the BIR candidates of an initialisation are drawn twice (once for the
// total, once while resampling) instead of being kept, and a dead log-weight is a large negative
// number rather than −∞ (WGSL does not promise infinities).
//
// Group 1 (per tile of points): 0 parameters, 1 shading points, 2 f32 tables, 3 distribution texels, 4 environment
// texels, 5 the previous frame's texels, 6 shared directions, 7 u32 words (bright masks, bright
// texels), 8 particles, 9 point states, 10 per-point results.

struct PfParams {
    env: EnvParams,
    point_count: u32,
    seed: u32,
    position: u32,
    // Particles per point, N.
    n: u32,
    // BIR candidates at initialisation, M.
    candidates: u32,
    // 1: every point initialises (no previous frame).
    initialise: u32,
    // 1: the bright texels are apart (the particles' texels are the rest of the map).
    split: u32,
    // 1: the previous frame had this frame's size (the particles' texel indices hold).
    same_size: u32,
    moves: u32,
    // 0 systematic, 1 stratified, 2 residual.
    resampling: u32,
    bright_rays: u32,
    residual_samples: u32,
    residual_frame: u32,
    // 1: the distribution is MIS-compensated.
    compensated: u32,
    // The normaliser's shared directions per lattice set (the bright texels' first).
    shared_count: u32,
    bright_count: u32,
    // 1: the rest of the map carries no light.
    rest_empty: u32,
    // Offsets in `tables`: the rest distribution's marginal CDF (H/b + 1), its conditional
    // CDFs (H/b × (W/b + 1)) over its blocks of `rest_block` texels a side, its density per
    // texel, per-row `1 / (W H Ω_j)`, and the bright texels' masses.
    rest_marginal: u32,
    rest_conditional: u32,
    rest_pdf: u32,
    pdf_scale: u32,
    bright_masses: u32,
    // Offsets in `words`: the previous frame's bright mask, the bright texels.
    previous_mask: u32,
    bright_texels: u32,
    previous_width: u32,
    previous_height: u32,
    // 1: the previous frame took its bright texels apart (its target left them out).
    previous_split: u32,
    // 1: the last frame's residual is carried over with weight `carry_alpha`.
    carry: u32,
    move_fraction: f32,
    p_walk: f32,
    p_env: f32,
    p_brdf: f32,
    target_acceptance: f32,
    ess_threshold: f32,
    birth_fraction: f32,
    carry_alpha: f32,
    bright_mass: f32,
    // The tile's first point's index in the image (the random numbers' point key), and in the
    // tile's buffer of shading points.
    first_point: u32,
    point_offset: u32,
    // The shared directions that stand for the bright texels (the first ones).
    bright_directions: u32,
    // The side in texels of the rest distribution's blocks (the texels of a W/b × H/b map).
    rest_block: u32,
    // 1: births are drawn also from where the map gained light (`normaliser::Appearing`), by
    // the CDFs at these offsets in `tables` (over the rest's blocks) and its density per block.
    appearing: u32,
    appearing_marginal: u32,
    appearing_conditional: u32,
    appearing_density: u32,
    // The normaliser's lattice sets, each of `shared_count` directions, and the seed that picks
    // a point's (`lattice_set`).
    lattice_sets: u32,
    lattice_seed: u32,
    _pad0: u32,
}

struct Particle {
    wi: vec3<f32>,
    log_weight: f32,
    f_cos: vec3<f32>,
    target_value: f32,
    unshadowed: vec3<f32>,
    // The texel's linear index in the low 30 bits, the visibility in the top two.
    texel_visibility: u32,
}

struct PointState {
    residual: vec3<f32>,
    z: f32,
    walk_angle: f32,
    appearing_share: f32,
    _pad0: u32,
    _pad1: u32,
}

struct PointResult {
    radiance: vec3<f32>,
    shadow_rays: u32,
    shading_samples: u32,
    // Bit 0: initialised by BIR this frame; bit 1: resampled.
    flags: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(1) @binding(0) var<uniform> params: PfParams;
var<private> env: EnvParams;
@group(1) @binding(1) var<storage, read> points: array<GpuPoint>;
@group(1) @binding(2) var<storage, read> env_tables: array<f32>;
@group(1) @binding(3) var<storage, read> dist_texels: array<vec4<f32>>;
@group(1) @binding(4) var<storage, read> env_texels: array<vec4<f32>>;
@group(1) @binding(5) var<storage, read> previous_texels: array<vec4<f32>>;
@group(1) @binding(6) var<storage, read> shared_dirs: array<vec4<f32>>;
@group(1) @binding(7) var<storage, read> words: array<u32>;
@group(1) @binding(8) var<storage, read_write> particles: array<Particle>;
@group(1) @binding(9) var<storage, read_write> states: array<PointState>;
@group(1) @binding(10) var<storage, read_write> results: array<PointResult>;

// The most particles per point on the GPU (`gpu::particle_filter::MAX_PARTICLES`).
const MAX_N: u32 = 64u;
const VIS_UNKNOWN: u32 = 0u;
const VIS_VISIBLE: u32 = 1u;
const VIS_BLOCKED: u32 = 2u;
const TEXEL_MASK: u32 = 0x3fffffffu;
// A log-weight of a particle without weight (−∞ on the CPU).
const DEAD: f32 = -3.0e38;
const HUGE: f32 = 3.0e38;
const KIND_NONE: u32 = 3u;
const KIND_WALK: u32 = 0u;
const KIND_ENV: u32 = 1u;
const KIND_BRDF: u32 = 2u;

const SAMPLE_MOVES: u32 = 0x40000000u;
const SAMPLE_FRESH: u32 = 0x80000000u;
const SAMPLE_INIT_RESAMPLE: u32 = 0xffffffffu;
const SAMPLE_RESAMPLE: u32 = 0xfffffffeu;
const SAMPLE_COMPONENTS: u32 = 0xfffffffdu;
const SAMPLE_BRIGHT: u32 = 0xfffffffcu;
const CRN_FRAME: u32 = 0xffffffffu;
const RESIDUAL_SAMPLE: u32 = 0xc0000000u;
const WALK_MIN: f32 = 1.74532925e-4;
const WALK_MAX: f32 = 1.57079633;
const WALK_INITIAL_MIN: f32 = 8.72664626e-3;

var<private> births: array<Particle, MAX_N>;
var<private> copies: array<Particle, MAX_N>;
var<private> weights: array<f32, 128>;
var<private> ancestors: array<u32, MAX_N>;
var<private> kinds: array<u32, MAX_N>;
var<private> move_dimensions: array<u32, MAX_N>;

// What a point's steps read, gathered once.
struct Surface {
    p: GpuPoint,
    m: MaterialParams,
    basis: ShadingBasis,
    index: u32,
}

fn point_basis(p: GpuPoint) -> ShadingBasis {
    return ShadingBasis(p.tangent, p.bitangent, p.normal);
}

fn is_zero(v: vec3<f32>) -> bool {
    return v.x == 0.0 && v.y == 0.0 && v.z == 0.0;
}

fn is_finite(x: f32) -> bool {
    return abs(x) <= F32_MAX;
}

fn texel_of(x: Particle) -> u32 {
    return x.texel_visibility & TEXEL_MASK;
}

fn visibility_of(x: Particle) -> u32 {
    return x.texel_visibility >> 30u;
}

fn with_visibility(texel: u32, visibility: u32) -> u32 {
    return (texel & TEXEL_MASK) | (visibility << 30u);
}

fn bit_set(offset: u32, t: u32) -> bool {
    return ((words[offset + (t >> 5u)] >> (t & 31u)) & 1u) != 0u;
}

fn is_bright(t: u32) -> bool {
    return bit_set(0u, t);
}

fn was_bright(t: u32) -> bool {
    return bit_set(params.previous_mask, t);
}

// ---- Texel lookups (`kernel::Texels`): the whole map, or the rest of it when split. ----

fn texel_index(wi: vec3<f32>) -> u32 {
    let t = direction_to_texel(wi, env.env_width, env.env_height);
    return t.y * env.env_width + t.x;
}

fn rest_radiance(t: u32) -> vec3<f32> {
    if is_bright(t) {
        return vec3<f32>(0.0);
    }
    return env_texels[t].xyz;
}

fn texel_radiance(t: u32) -> vec3<f32> {
    if params.split != 0u {
        return rest_radiance(t);
    }
    return env_texels[t].xyz;
}

// `SharedDirections::rest_pdf`, per texel (0 on a bright texel).
fn rest_pdf(t: u32) -> f32 {
    return env_tables[params.rest_pdf + t];
}

fn texel_pdf(t: u32, wi: vec3<f32>) -> f32 {
    if params.split != 0u {
        return rest_pdf(t);
    }
    if env.same_resolution != 0u {
        return pdf_of_radiance(dist_texels[t].xyz);
    }
    return env_pdf(wi);
}

struct TexelSample {
    valid: bool,
    direction: vec3<f32>,
    texel: u32,
    pdf: f32,
    radiance: vec3<f32>,
}

// The direction at `frac` inside texel (i, j), uniform in solid angle (`normaliser::in_texel`).
fn in_texel(i: u32, j: u32, frac: vec2<f32>) -> vec3<f32> {
    return in_texel_of(i, j, frac, env.env_width, env.env_height);
}

// The same inside texel (i, j) of a `w × h` map (the rest distribution's blocks).
fn in_texel_of(i: u32, j: u32, frac: vec2<f32>, w: u32, h: u32) -> vec3<f32> {
    let c0 = sin_cos(PI * f32(j) / f32(h)).c;
    let c1 = sin_cos(PI * f32(j + 1u) / f32(h)).c;
    let cos_theta = c0 + (c1 - c0) * frac.y;
    return direction_at(cos_theta, TAU * (f32(i) + frac.x) / f32(w));
}

// `SharedDirections::sample_rest`.
fn sample_rest(u: vec2<f32>) -> TexelSample {
    var s = TexelSample(false, vec3<f32>(0.0), 0u, 0.0, vec3<f32>(0.0));
    if params.rest_empty != 0u {
        return s;
    }
    let w = env.env_width / params.rest_block;
    let h = env.env_height / params.rest_block;
    let row = sample_cdf(params.rest_marginal, h, u.y);
    let col = sample_cdf(params.rest_conditional + row.index * (w + 1u), w, u.x);
    let d = in_texel_of(col.index, row.index, vec2<f32>(col.frac, row.frac), w, h);
    let t = texel_index(d);
    let pdf = rest_pdf(t);
    if pdf > 0.0 {
        s = TexelSample(true, d, t, pdf, rest_radiance(t));
    }
    return s;
}

// `Texels::sample`.
fn texel_sample(u: vec2<f32>) -> TexelSample {
    if params.split != 0u {
        return sample_rest(u);
    }
    let e = sample_env(u);
    var t: u32;
    if env.same_resolution != 0u {
        t = e.texel.y * env.env_width + e.texel.x;
    } else {
        t = texel_index(e.direction);
    }
    return TexelSample(true, e.direction, t, e.pdf, env_texels[t].xyz);
}

// L_{t−1} as the previous frame's target saw it (`births`' `previous_radiance`).
fn previous_radiance(texel: u32, wi: vec3<f32>) -> vec3<f32> {
    var t = texel;
    if params.same_size == 0u {
        let pt = direction_to_texel(wi, params.previous_width, params.previous_height);
        t = pt.y * params.previous_width + pt.x;
    }
    if params.previous_split != 0u && was_bright(t) {
        return vec3<f32>(0.0);
    }
    return previous_texels[t].xyz;
}

// ---- BRDF helpers (`kernel::f_cos`, `brdf_sample_f_cos`). ----

fn f_cos(s: Surface, wi: vec3<f32>) -> vec3<f32> {
    if dot_ordered(wi, s.p.geometric_normal) <= 0.0 {
        return vec3<f32>(0.0);
    }
    let local = to_local(s.basis, wi);
    if local.z <= 0.0 {
        return vec3<f32>(0.0);
    }
    return material_eval(s.m, s.p.wo, local) * local.z;
}

fn lambertian_part(m: MaterialParams) -> vec3<f32> {
    if !m.has_specular {
        return m.base_color * FRAC_1_PI;
    }
    let f0 = max_element(m.f0_dielectric) * m.specular_factor;
    return m.base_color * (FRAC_1_PI * (1.0 - m.metallic) * (1.0 - f0));
}

fn visible_from(s: Surface, wi: vec3<f32>) -> bool {
    return dot_ordered(wi, s.p.geometric_normal) > 0.0 && !occluded(s.p.origin, wi, F32_MAX);
}

// ---- Shared directions. ----

fn shared_direction(j: u32) -> vec3<f32> {
    return shared_dirs[2u * j].xyz;
}

fn shared_weight(j: u32) -> vec3<f32> {
    return shared_dirs[2u * j + 1u].xyz;
}

// `normaliser::lattice_set`: the lattice set of point `point`.
fn lattice_set(point: u32) -> u32 {
    if params.lattice_sets <= 1u {
        return 0u;
    }
    var x = point ^ (params.lattice_seed * 0x9e3779b9u);
    x ^= x >> 16u;
    x *= 0x7feb352du;
    x ^= x >> 15u;
    x *= 0x846ca68bu;
    x ^= x >> 16u;
    return x % params.lattice_sets;
}

// `SharedDirections::cosine_sum_from(set, start, …)`.
fn cosine_sum(lattice: u32, start: u32, n_s: vec3<f32>, n_g: vec3<f32>) -> vec3<f32> {
    var sum = vec3<f32>(0.0);
    let first = lattice * params.shared_count;
    for (var j = first + start; j < first + params.shared_count; j++) {
        let d = shared_direction(j);
        let cos_s = dot_ordered(n_s, d);
        let cos_g = dot_ordered(n_g, d);
        if cos_s > 0.0 && cos_g > 0.0 {
            sum += cos_s * shared_weight(j);
        }
    }
    return sum;
}

fn bright_texel(k: u32) -> u32 {
    return words[params.bright_texels + k];
}

fn bright_mass_of(k: u32) -> f32 {
    return env_tables[params.bright_masses + k];
}

// `SharedDirections::sample_bright`: (direction, texel) in xyz and w (bitcast); w = 0xffffffff
// without bright texels.
struct BrightSample {
    valid: bool,
    direction: vec3<f32>,
    texel: u32,
}

fn sample_bright(u: vec2<f32>) -> BrightSample {
    var out = BrightSample(false, vec3<f32>(0.0), 0u);
    if params.bright_count == 0u || !(params.bright_mass > 0.0) {
        return out;
    }
    let target_mass = u.x * params.bright_mass;
    var cumulative = 0.0;
    var pick = params.bright_count - 1u;
    for (var k = 0u; k < params.bright_count; k++) {
        let m = bright_mass_of(k);
        if cumulative + m > target_mass {
            pick = k;
            break;
        }
        cumulative += m;
    }
    let t = bright_texel(pick);
    let m = bright_mass_of(pick);
    let frac_x = clamp((target_mass - cumulative) / m, 0.0, ONE_MINUS_EPSILON);
    let w = env.env_width;
    let d = in_texel(t % w, t / w, vec2<f32>(frac_x, u.y));
    return BrightSample(true, d, texel_index(d));
}

// `SharedDirections::bright_pdf`.
fn bright_pdf(t: u32) -> f32 {
    if !is_bright(t) {
        return 0.0;
    }
    for (var k = 0u; k < params.bright_count; k++) {
        if bright_texel(k) == t {
            let j = t / env.env_width;
            let omega = 1.0 / (f32(env.env_width * env.env_height) * env_tables[params.pdf_scale + j]);
            return bright_mass_of(k) / omega / params.bright_mass;
        }
    }
    return 0.0;
}

// ---- The normaliser (`normaliser::FrameNormaliser::estimate`). ----

struct Normalised {
    z: vec3<f32>,
    evaluations: u32,
    rest_residual: vec3<f32>,
}

struct ResidualTerm {
    valid: bool,
    term: vec3<f32>,
    pdf: f32,
}

fn residual_at(s: Surface, kd: vec3<f32>, wi: vec3<f32>) -> ResidualTerm {
    let local = to_local(s.basis, wi);
    if local.z <= 0.0 || dot_ordered(wi, s.p.geometric_normal) <= 0.0 {
        return ResidualTerm(false, vec3<f32>(0.0), 0.0);
    }
    let f = material_eval(s.m, s.p.wo, local);
    let pdf = material_pdf(s.m, s.p.wo, local);
    return ResidualTerm(true, (f - kd) * local.z, pdf);
}

fn normalise(s: Surface, carried: vec3<f32>) -> Normalised {
    var out = Normalised(vec3<f32>(0.0), 0u, vec3<f32>(0.0));
    if s.p.wo.z <= 0.0 {
        return out;
    }
    let include_bright = params.split == 0u;
    let kd = lambertian_part(s.m);
    var base = vec3<f32>(0.0);
    if !is_zero(kd) {
        var start = params.bright_directions;
        if include_bright {
            start = 0u;
        }
        base = kd * cosine_sum(lattice_set(s.index), start, s.p.normal, s.p.geometric_normal);
    }
    let n = params.residual_samples;
    if !s.m.has_specular || n == 0u {
        out.z = base;
        return out;
    }
    // The bright texels, one direction each.
    var bright = vec3<f32>(0.0);
    if include_bright {
        for (var j = 0u; j < params.bright_directions; j++) {
            let r = residual_at(s, kd, shared_direction(j));
            if r.valid {
                bright += r.term * shared_weight(j);
            }
        }
    }
    // The rest by the balance heuristic over the rest distribution and the BRDF.
    let n_env = n / 2u;
    let n_brdf = n - n_env;
    let ne = f32(n_env);
    let nb = f32(n_brdf);
    var now = vec3<f32>(0.0);
    var before = vec3<f32>(0.0);
    for (var k = 0u; k < n; k++) {
        var rng = sample_rng(params.seed, params.residual_frame, s.index, RESIDUAL_SAMPLE + k);
        let u = next_vec2(&rng);
        let v = next_vec2(&rng);
        var wi: vec3<f32>;
        var texel: u32;
        var pdf_env: f32;
        var term: ResidualTerm;
        if k < n_env {
            let e = sample_rest(u);
            if !e.valid {
                continue;
            }
            wi = e.direction;
            texel = e.texel;
            pdf_env = e.pdf;
            term = residual_at(s, kd, wi);
        } else {
            let b = material_sample(s.m, s.p.wo, u, v.x);
            if !b.valid {
                continue;
            }
            wi = to_world(s.basis, b.wi);
            texel = texel_index(wi);
            pdf_env = rest_pdf(texel);
            if b.wi.z <= 0.0 || dot_ordered(wi, s.p.geometric_normal) <= 0.0 {
                continue;
            }
            term = ResidualTerm(true, (b.f - kd) * b.wi.z, b.pdf);
        }
        let radiance = rest_radiance(texel);
        var previous = vec3<f32>(0.0);
        if params.carry != 0u && !was_bright(texel) {
            previous = previous_texels[texel].xyz;
        }
        if (is_zero(radiance) && is_zero(previous)) || !term.valid {
            continue;
        }
        let denom = ne * pdf_env + nb * term.pdf;
        if denom > 0.0 {
            now += term.term * radiance / denom;
            before += term.term * previous / denom;
        }
    }
    var rest = now;
    if params.carry != 0u && params.carry_alpha > 0.0 {
        rest = now + params.carry_alpha * (carried - before);
    }
    out.z = base + bright + rest;
    out.evaluations = n;
    out.rest_residual = rest;
    return out;
}

// ---- Independent draws (`FrameContext::draw`, `draw_bright`, `drawn_at`). ----

struct Drawn {
    valid: bool,
    wi: vec3<f32>,
    texel: u32,
    f_cos: vec3<f32>,
    radiance: vec3<f32>,
    pdf_env: f32,
    pdf_brdf: f32,
}

fn no_draw() -> Drawn {
    return Drawn(false, vec3<f32>(0.0), 0u, vec3<f32>(0.0), vec3<f32>(0.0), 0.0, 0.0);
}

fn drawn_at(s: Surface, wi: vec3<f32>, texel: u32, pdf_env: f32, with_brdf_pdf: bool) -> Drawn {
    let f = f_cos(s, wi);
    var pdf_brdf = 0.0;
    if !is_zero(f) && with_brdf_pdf {
        pdf_brdf = material_pdf(s.m, s.p.wo, to_local(s.basis, wi));
    }
    return Drawn(true, wi, texel, f, texel_radiance(texel), pdf_env, pdf_brdf);
}

fn draw(s: Surface, from_env: bool, with_brdf_pdf: bool, rng: ptr<function, SampleRng>) -> Drawn {
    let u = next_vec2(rng);
    if from_env {
        let e = texel_sample(u);
        if !e.valid {
            return no_draw();
        }
        return drawn_at(s, e.direction, e.texel, e.pdf, with_brdf_pdf);
    }
    let b = material_sample(s.m, s.p.wo, u, next_f32(rng));
    if !b.valid {
        return no_draw();
    }
    let wi = to_world(s.basis, b.wi);
    var f = vec3<f32>(0.0);
    if dot_ordered(wi, s.p.geometric_normal) > 0.0 {
        f = b.f * b.wi.z;
    }
    let t = texel_index(wi);
    return Drawn(true, wi, t, f, texel_radiance(t), texel_pdf(t, wi), b.pdf);
}

fn draw_bright(s: Surface, with_brdf_pdf: bool, rng: ptr<function, SampleRng>) -> Drawn {
    let b = sample_bright(next_vec2(rng));
    if !b.valid {
        return no_draw();
    }
    return drawn_at(s, b.direction, b.texel, texel_pdf(b.texel, b.direction), with_brdf_pdf);
}

// `Appearing::pdf`: the density of the texel's block.
fn appearing_pdf(t: u32) -> f32 {
    if params.appearing == 0u {
        return 0.0;
    }
    let w = env.env_width;
    let b = params.rest_block;
    return env_tables[params.appearing_density + ((t / w) / b) * (w / b) + (t % w) / b];
}

// `FrameContext::draw_appearing`: a direction from where the map gained light.
fn draw_appearing(s: Surface, with_brdf_pdf: bool, rng: ptr<function, SampleRng>) -> Drawn {
    let u = next_vec2(rng);
    if params.appearing == 0u {
        return no_draw();
    }
    let w = env.env_width / params.rest_block;
    let h = env.env_height / params.rest_block;
    let row = sample_cdf(params.appearing_marginal, h, u.y);
    let col = sample_cdf(params.appearing_conditional + row.index * (w + 1u), w, u.x);
    let d = in_texel_of(col.index, row.index, vec2<f32>(col.frac, row.frac), w, h);
    let t = texel_index(d);
    return drawn_at(s, d, t, texel_pdf(t, d), with_brdf_pdf);
}

fn particle_from(wi: vec3<f32>, f: vec3<f32>, radiance: vec3<f32>, texel: u32) -> Particle {
    let unshadowed = f * radiance;
    return Particle(wi, 0.0, f, luminance(unshadowed), unshadowed, with_visibility(texel, VIS_UNKNOWN));
}

// ---- Initialisation by BIR (`FrameContext::initialise`). ----

struct Candidate {
    weight: f32,
    x: Particle,
}

fn bir_candidate(s: Surface, j: u32) -> Candidate {
    var c = Candidate(0.0, Particle(vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0.0, vec3<f32>(0.0), 0u));
    var rng = sample_rng(params.seed, params.position, s.index, j);
    let from_env = next_f32(&rng) < 0.5;
    let d = draw(s, from_env, true, &rng);
    if !d.valid {
        return c;
    }
    let q = 0.5 * (d.pdf_env + d.pdf_brdf);
    let x = particle_from(d.wi, d.f_cos, d.radiance, d.texel);
    if !(x.target_value > 0.0 && q > 0.0) {
        return c;
    }
    let w = x.target_value / q;
    if !is_finite(w) {
        return c;
    }
    return Candidate(w, x);
}

fn initial_walk_angle(base: u32, n: u32) -> f32 {
    var mean = vec3<f32>(0.0);
    var count = 0u;
    for (var i = 0u; i < n; i++) {
        let x = particles[base + i];
        if x.log_weight > DEAD {
            mean += x.wi;
            count++;
        }
    }
    if count < 2u || dot_ordered(mean, mean) < 1e-12 {
        return max(WALK_INITIAL_MIN, 0.25 * WALK_MAX);
    }
    mean = unit_vector(mean);
    var sum2 = 0.0;
    for (var i = 0u; i < n; i++) {
        let x = particles[base + i];
        if x.log_weight > DEAD {
            let angle = 2.0 * asin(min(0.5 * length(x.wi - mean), 1.0));
            sum2 += angle * angle;
        }
    }
    return clamp(sqrt(sum2 / f32(count)), WALK_INITIAL_MIN, WALK_MAX);
}

// Returns the shading samples drawn.
fn initialise(s: Surface, base: u32, n: u32, state: ptr<function, PointState>) -> u32 {
    let m = max(params.candidates, 1u);
    // The total and the last candidate of positive weight; the candidates are drawn again below
    // (their random numbers are keyed by candidate), so none is stored.
    var total = 0.0;
    var last = 0u;
    var found = false;
    for (var j = 0u; j < m; j++) {
        let c = bir_candidate(s, j);
        if c.weight > 0.0 {
            total += c.weight;
            last = j;
            found = true;
        }
    }
    if !found || !(total > 0.0) {
        for (var i = 0u; i < n; i++) {
            particles[base + i] = Particle(s.p.geometric_normal, DEAD, vec3<f32>(0.0), 0.0, vec3<f32>(0.0), with_visibility(0u, VIS_BLOCKED));
        }
        *state = PointState(vec3<f32>(0.0), 0.0, WALK_INITIAL_MIN, 0.0, 0u, 0u);
        return m;
    }
    // Systematic resampling of N from the candidates (`resample::walk`).
    var rng = sample_rng(params.seed, params.position, s.index, SAMPLE_INIT_RESAMPLE);
    let u = next_f32(&rng);
    var c = 0u;
    var current = bir_candidate(s, 0u);
    var upper = current.weight;
    for (var k = 0u; k < n; k++) {
        let pos = (f32(k) + u) / f32(n) * total;
        while c < last && (pos >= upper || current.weight <= 0.0) {
            c++;
            current = bir_candidate(s, c);
            upper += current.weight;
        }
        particles[base + k] = current.x;
    }
    *state = PointState(vec3<f32>(0.0), total / f32(m), initial_walk_angle(base, n), 0.0, 0u, 0u);
    return 2u * m;
}

// ---- Resampling (`resample::resample`) over `weights[0..count]` into `ancestors[0..n]`. ----

fn clean(w: f32) -> f32 {
    return select(0.0, w, w > 0.0 && is_finite(w));
}

fn resample_walk(count_last: u32, total: f32, n: u32, first: u32, offsets: u32, rng: ptr<function, SampleRng>, fixed_u: f32) {
    // offsets: 0 systematic (one uniform `fixed_u`), 1 stratified (a uniform per position),
    // 2 midpoints (k + ½).
    var c = 0u;
    var upper = clean(weights[0]);
    for (var k = 0u; k < n; k++) {
        var o = fixed_u;
        if offsets == 1u {
            o = next_f32(rng);
        } else if offsets == 2u {
            o = 0.5;
        }
        let pos = (f32(k) + o) / f32(n) * total;
        while c < count_last && (pos >= upper || clean(weights[c]) <= 0.0) {
            c++;
            upper += clean(weights[c]);
        }
        ancestors[first + k] = c;
    }
}

fn resample(count: u32, n: u32, rng: ptr<function, SampleRng>) -> bool {
    var last = 0u;
    var found = false;
    var total = 0.0;
    for (var i = 0u; i < count; i++) {
        let w = clean(weights[i]);
        if w > 0.0 {
            last = i;
            found = true;
        }
        total += w;
    }
    if !found {
        return false;
    }
    if params.resampling == 0u {
        resample_walk(last, total, n, 0u, 0u, rng, next_f32(rng));
    } else if params.resampling == 1u {
        resample_walk(last, total, n, 0u, 1u, rng, 0.0);
    } else {
        let scale = f32(n) / total;
        var filled = 0u;
        for (var i = 0u; i <= last; i++) {
            let copy_count = min(u32(floor(clean(weights[i]) * scale)), n - filled);
            for (var k = 0u; k < copy_count; k++) {
                ancestors[filled + k] = i;
            }
            filled += copy_count;
        }
        let rest = n - filled;
        if rest > 0u {
            var residual_total = 0.0;
            for (var i = 0u; i <= last; i++) {
                let x = clean(weights[i]) * scale;
                residual_total += max(x - floor(x), 0.0);
            }
            if residual_total > 0.0 {
                var c = 0u;
                let x0 = clean(weights[0]) * scale;
                var upper = max(x0 - floor(x0), 0.0);
                for (var k = 0u; k < rest; k++) {
                    let pos = (f32(k) + next_f32(rng)) / f32(rest) * residual_total;
                    loop {
                        if c >= last {
                            break;
                        }
                        let xc = clean(weights[c]) * scale;
                        let rc = max(xc - floor(xc), 0.0);
                        if !(pos >= upper || rc <= 0.0) {
                            break;
                        }
                        c++;
                        let xn = clean(weights[c]) * scale;
                        upper += max(xn - floor(xn), 0.0);
                    }
                    ancestors[filled + k] = c;
                }
            } else {
                resample_walk(last, total, rest, filled, 2u, rng, 0.0);
            }
        }
    }
    return true;
}

// ---- One frame after the first (`FrameContext::advance`). ----

struct Work {
    samples: u32,
    resampled: bool,
}

fn fresh_count(n: u32, fraction: f32) -> u32 {
    if fraction > 0.0 {
        return max(u32(ceil(fraction * f32(n))), 1u);
    }
    return 0u;
}

fn pick_kind(fraction: f32, u_in: f32) -> u32 {
    if u_in >= fraction {
        return KIND_NONE;
    }
    let u = u_in / fraction;
    if u < params.p_walk {
        return KIND_WALK;
    }
    if u < params.p_walk + params.p_env || params.p_brdf <= 0.0 {
        return KIND_ENV;
    }
    return KIND_BRDF;
}

// A direction uniform in the cap about `axis` (`kernel::sample_cone`).
fn sample_cone(axis: vec3<f32>, one_minus_cos_max: f32, u: vec2<f32>) -> vec3<f32> {
    let d = u.x * clamp(one_minus_cos_max, 0.0, 2.0);
    let sin_a = sqrt(max(d * (2.0 - d), 0.0));
    let sc = sin_cos(TAU * u.y);
    let frame = shading_basis(axis);
    return unit_vector(to_world(frame, vec3<f32>(sin_a * sc.c, sin_a * sc.s, 1.0 - d)));
}

struct MoveOutcome {
    proposed: bool,
    accepted: bool,
}

// One Metropolis-Hastings move of particle `slot` (`kernel::mh_move`, unshadowed target).
fn mh_move(s: Surface, kind: u32, slot: u32, walk_one_minus_cos: f32, rng: ptr<function, SampleRng>) -> MoveOutcome {
    var out = MoveOutcome(false, false);
    let x = particles[slot];
    var y: vec3<f32>;
    var texel_y = 0u;
    var f_y: vec3<f32>;
    var radiance_y = vec3<f32>(0.0);
    var q_ratio = 1.0;
    if kind == KIND_WALK {
        y = sample_cone(x.wi, walk_one_minus_cos, next_vec2(rng));
        f_y = f_cos(s, y);
        if !is_zero(f_y) {
            texel_y = texel_index(y);
            radiance_y = texel_radiance(texel_y);
        }
    } else if kind == KIND_ENV {
        let e = texel_sample(next_vec2(rng));
        if !e.valid {
            next_f32(rng);
            return out;
        }
        y = e.direction;
        texel_y = e.texel;
        f_y = f_cos(s, y);
        radiance_y = e.radiance;
        q_ratio = texel_pdf(texel_of(x), x.wi) / e.pdf;
    } else {
        let u = next_vec2(rng);
        let u_lobe = next_f32(rng);
        let b = material_sample(s.m, s.p.wo, u, u_lobe);
        if !b.valid {
            next_f32(rng);
            return out;
        }
        y = to_world(s.basis, b.wi);
        f_y = vec3<f32>(0.0);
        if dot_ordered(y, s.p.geometric_normal) > 0.0 {
            f_y = b.f * b.wi.z;
        }
        texel_y = texel_index(y);
        radiance_y = texel_radiance(texel_y);
        let pdf_brdf_x = material_pdf(s.m, s.p.wo, to_local(s.basis, x.wi));
        q_ratio = pdf_brdf_x / b.pdf;
    }
    let unshadowed = f_y * radiance_y;
    let target_y = luminance(unshadowed);
    out.proposed = true;
    let u = next_f32(rng);
    if !(target_y > 0.0) {
        return out;
    }
    var ratio = HUGE;
    if x.target_value > 0.0 {
        ratio = target_y * q_ratio / x.target_value;
    }
    if u < ratio {
        particles[slot] = Particle(y, x.log_weight, f_y, target_y, unshadowed, with_visibility(texel_y, VIS_UNKNOWN));
        out.accepted = true;
    }
    return out;
}

fn move_particles(s: Surface, base: u32, n: u32, state: ptr<function, PointState>) -> u32 {
    let rounds = params.moves;
    if rounds == 0u {
        return 0u;
    }
    let half_sin = sin_cos(0.5 * (*state).walk_angle).s;
    let walk_one_minus_cos = 2.0 * half_sin * half_sin;
    for (var i = 0u; i < n; i++) {
        move_dimensions[i] = 0u;
    }
    var choice = sample_rng(params.seed, params.position, s.index, SAMPLE_COMPONENTS);
    var walk_proposed = 0u;
    var walk_accepted = 0u;
    var samples = 0u;
    for (var r = 0u; r < rounds; r++) {
        // Stratum σ(i) of [0, 1) for the particle at position i, σ a uniform permutation.
        let o = next_f32(&choice);
        for (var i = 0u; i < n; i++) {
            kinds[i] = pick_kind(params.move_fraction, (f32(i) + o) / f32(n));
        }
        for (var i = n - 1u; i >= 1u; i--) {
            let j = min(u32(next_f32(&choice) * f32(i + 1u)), i);
            let t = kinds[i];
            kinds[i] = kinds[j];
            kinds[j] = t;
        }
        for (var i = 0u; i < n; i++) {
            let kind = kinds[i];
            if kind == KIND_NONE {
                continue;
            }
            var rng = sample_rng(params.seed, params.position, s.index, SAMPLE_MOVES + i);
            rng.dimension = move_dimensions[i];
            let outcome = mh_move(s, kind, base + i, walk_one_minus_cos, &rng);
            move_dimensions[i] = rng.dimension;
            samples += u32(outcome.proposed);
            if kind == KIND_WALK {
                walk_proposed++;
                walk_accepted += u32(outcome.accepted);
            }
        }
    }
    if walk_proposed > 0u {
        let rate = f32(walk_accepted) / f32(walk_proposed);
        (*state).walk_angle = clamp((*state).walk_angle * exp(rate - params.target_acceptance), WALK_MIN, WALK_MAX);
    }
    return samples;
}

// Reweight, births, resampling, moves; `advanced == false` when nothing carries mass.
struct Advance {
    advanced: bool,
    samples: u32,
    resampled: bool,
}

fn advance(s: Surface, base: u32, n: u32, state: ptr<function, PointState>, growth: f32) -> Advance {
    var out = Advance(false, 0u, false);
    // Reweighting: capped incremental weights at the particles before they move.
    var max_log = DEAD;
    for (var i = 0u; i < n; i++) {
        max_log = max(max_log, particles[base + i].log_weight);
    }
    if max_log <= DEAD {
        return out;
    }
    var sum_e = 0.0;
    var sum_em = 0.0;
    for (var i = 0u; i < n; i++) {
        var x = particles[base + i];
        var t = texel_of(x);
        if params.same_size == 0u {
            t = texel_index(x.wi);
        }
        x.unshadowed = x.f_cos * texel_radiance(t);
        let before = x.target_value;
        x.target_value = luminance(x.unshadowed);
        var m = 0.0;
        if before > 0.0 {
            m = min(x.target_value / before, 1.0);
        }
        let relative = x.log_weight - max_log;
        var e = 1.0;
        if relative != 0.0 {
            e = exp(relative);
        }
        sum_e += e;
        sum_em += e * m;
        let e_new = e * m;
        weights[i] = e_new;
        if e_new > 0.0 {
            if m == 1.0 {
                x.log_weight = relative;
            } else {
                x.log_weight = relative + log(m);
            }
        } else {
            x.log_weight = DEAD;
        }
        x.texel_visibility = with_visibility(t, visibility_of(x));
        particles[base + i] = x;
    }
    out.samples += n;
    let transported = max((*state).z * sum_em / sum_e, 0.0);

    // Births: fresh directions carrying the mass that appeared since the last frame.
    var fresh = 0u;
    if params.birth_fraction > 0.0 {
        fresh = fresh_count(n, max(max(params.birth_fraction, min((*state).appearing_share, 1.0)), growth));
    }
    fresh = min(fresh, MAX_N);
    var fresh_bright = 0u;
    if params.split == 0u && params.bright_count > 0u {
        fresh_bright = fresh / 2u;
    }
    let others = fresh - fresh_bright;
    var fresh_env = others;
    if params.split == 0u && params.compensated != 0u {
        fresh_env = (others + 1u) / 2u;
    }
    // As many more from where the map gained light as from the environment, at least one, at
    // most min(2N, MAX_N) births in all.
    var fresh_appearing = 0u;
    if params.appearing != 0u && fresh > 0u {
        let room = min(2u * n, MAX_N) - min(fresh, min(2u * n, MAX_N));
        fresh_appearing = min(max((fresh_env + 1u) / 2u, 1u), room);
    }
    let own = vec4<f32>(f32(fresh_env), f32(others - fresh_env), f32(fresh_bright), f32(fresh_appearing));
    var birth_count = 0u;
    var birth_total = 0.0;
    for (var j = 0u; j < fresh + fresh_appearing; j++) {
        var rng = sample_rng(params.seed, params.position, s.index, SAMPLE_FRESH + j);
        out.samples++;
        var d: Drawn;
        if j < fresh_bright {
            d = draw_bright(s, own.y > 0.0, &rng);
        } else if j >= fresh {
            d = draw_appearing(s, own.y > 0.0, &rng);
        } else {
            let from_env = j < fresh_bright + fresh_env;
            d = draw(s, from_env, own.y > 0.0, &rng);
        }
        if !d.valid {
            continue;
        }
        let x = particle_from(d.wi, d.f_cos, d.radiance, d.texel);
        if !(x.target_value > 0.0) {
            continue;
        }
        let before = luminance(d.f_cos * previous_radiance(d.texel, d.wi));
        var pdf_bright = 0.0;
        if own.z > 0.0 {
            pdf_bright = bright_pdf(d.texel);
        }
        let denom_own = own.x * d.pdf_env + own.y * d.pdf_brdf + own.z * pdf_bright
            + own.w * appearing_pdf(d.texel);
        if !(denom_own > 0.0) {
            continue;
        }
        let appearing = max(x.target_value - before, 0.0) / denom_own;
        if appearing > 0.0 && is_finite(appearing) {
            birth_total += appearing;
            births[birth_count] = x;
            weights[n + birth_count] = appearing;
            birth_count++;
        }
    }

    // The union of particles (weights scaled to total A) and births (total D).
    let scale = (*state).z / sum_e;
    let total = transported + birth_total;
    if !(total > 0.0 && is_finite(total)) {
        return out;
    }
    var sum_u2 = 0.0;
    for (var k = 0u; k < n + birth_count; k++) {
        if k < n {
            weights[k] = weights[k] * scale;
        }
        sum_u2 += weights[k] * weights[k];
    }
    let ess = total * total / sum_u2;
    if birth_total > 0.0 || ess < params.ess_threshold * f32(n) {
        var rng = sample_rng(params.seed, params.position, s.index, SAMPLE_RESAMPLE);
        if resample(n + birth_count, n, &rng) {
            for (var i = 0u; i < n; i++) {
                copies[i] = particles[base + i];
            }
            for (var i = 0u; i < n; i++) {
                let a = ancestors[i];
                var x: Particle;
                if a < n {
                    x = copies[a];
                } else {
                    x = births[a - n];
                }
                x.log_weight = 0.0;
                particles[base + i] = x;
            }
        }
        out.resampled = true;
    } else {
        let log_norm = log(sum_em);
        for (var i = 0u; i < n; i++) {
            particles[base + i].log_weight -= log_norm;
        }
    }
    (*state).appearing_share = birth_total / total;
    out.samples += move_particles(s, base, n, state);
    out.advanced = true;
    return out;
}

// ---- The estimate (`FrameContext::estimate`, `bright_estimate`). ----

struct Estimate {
    radiance: vec3<f32>,
    rays: u32,
}

fn bright_term(s: Surface, j: u32) -> vec3<f32> {
    return f_cos(s, shared_direction(j)) * shared_weight(j);
}

fn next_nonzero_bright(s: Surface, start: u32) -> u32 {
    var j = start;
    while j < params.bright_directions && is_zero(bright_term(s, j)) {
        j++;
    }
    return j;
}

fn bright_estimate(s: Surface) -> Estimate {
    var total = vec3<f32>(0.0);
    var nonzero = 0u;
    for (var j = 0u; j < params.bright_directions; j++) {
        let g = bright_term(s, j);
        if !is_zero(g) {
            total += g;
            nonzero++;
        }
    }
    let lum_total = luminance(total);
    if !(lum_total > 0.0) {
        return Estimate(max(total, vec3<f32>(0.0)), 0u);
    }
    let rays = params.bright_rays;
    var offset_rng = sample_rng(params.seed, CRN_FRAME, s.index, SAMPLE_BRIGHT);
    let offset = next_f32(&offset_rng);
    let step = lum_total / f32(rays);
    var blocked = vec3<f32>(0.0);
    var k = 0u;
    var j = next_nonzero_bright(s, 0u);
    var g = bright_term(s, j);
    var cumulative = 0.0;
    var traced = 0u;
    for (var r = 0u; r < rays; r++) {
        let target_mass = (f32(r) + offset) * step;
        while k + 1u < nonzero && cumulative + luminance(g) <= target_mass {
            cumulative += luminance(g);
            k++;
            j = next_nonzero_bright(s, j + 1u);
            g = bright_term(s, j);
        }
        let lum = luminance(g);
        if !(lum > 0.0) {
            continue;
        }
        traced++;
        if !visible_from(s, shared_direction(j)) {
            blocked += g * (step / lum);
        }
    }
    return Estimate(total - blocked, traced);
}

fn estimate(s: Surface, base: u32, n: u32, z: vec3<f32>, state: ptr<function, PointState>) -> Estimate {
    (*state).z = max(luminance(z), 0.0);
    var blocked = vec3<f32>(0.0);
    var sum_w = 0.0;
    var rays = 0u;
    for (var i = 0u; i < n; i++) {
        var x = particles[base + i];
        let w = exp(x.log_weight);
        if !(w > 0.0 && x.target_value > 0.0) {
            continue;
        }
        sum_w += w;
        var v = visibility_of(x);
        if v == VIS_UNKNOWN {
            var copied = false;
            if i > 0u {
                let prev = particles[base + i - 1u];
                if all(prev.wi == x.wi) && visibility_of(prev) != VIS_UNKNOWN {
                    v = visibility_of(prev);
                    copied = true;
                }
            }
            if !copied {
                rays++;
                v = select(VIS_BLOCKED, VIS_VISIBLE, visible_from(s, x.wi));
            }
            x.texel_visibility = with_visibility(texel_of(x), v);
            particles[base + i] = x;
        }
        if v != VIS_VISIBLE {
            blocked += x.unshadowed * (w / x.target_value);
        }
    }
    var e = z;
    if sum_w > 0.0 {
        e = z - blocked * ((*state).z / sum_w);
    }
    if params.split != 0u {
        let b = bright_estimate(s);
        e += b.radiance;
        rays += b.rays;
    }
    return Estimate(max(e, vec3<f32>(0.0)), rays);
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
    let p = points[params.point_offset + k];
    var out = PointResult(vec3<f32>(0.0), 0u, 0u, 0u, 0u, 0u);
    if p.kind != POINT_SURFACE || params.n == 0u {
        results[k] = out;
        return;
    }
    let s = Surface(p, material_params(p), point_basis(p), params.first_point + k);
    let n = min(params.n, MAX_N);
    let base = k * params.n;
    var state = states[k];
    // The normaliser first: how much the unshadowed light grew sets a floor under the births.
    let normalised = normalise(s, state.residual);
    let z = normalised.z;
    out.shading_samples += normalised.evaluations;
    let z_lum = luminance(z);
    var growth = 0.0;
    if z_lum > 0.0 {
        growth = clamp(1.0 - state.z / z_lum, 0.0, 1.0);
    }
    var advanced = false;
    if params.initialise == 0u {
        let a = advance(s, base, n, &state, growth);
        advanced = a.advanced;
        out.shading_samples += a.samples;
        if a.resampled {
            out.flags |= 2u;
        }
    }
    if !advanced {
        out.shading_samples += initialise(s, base, n, &state);
        out.flags |= 1u;
    }
    state.residual = normalised.rest_residual;
    let e = estimate(s, base, n, z, &state);
    out.radiance = e.radiance;
    out.shadow_rays = e.rays;
    states[k] = state;
    results[k] = out;
}
