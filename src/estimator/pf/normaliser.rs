//! The particle filter's normaliser: an unbiased, per-channel estimate of the *unshadowed*
//! integral at a shading point,
//!
//! ```text
//! Z_c = ∫ f_c(ω → wo) cos θ · L_c(ω) dω        (c = R, G, B; over both horizons, no visibility)
//! ```
//!
//! that needs no shadow rays. The filter's estimate of each channel is `Ẑ_c · R̂_c`, with the
//! visible fraction `R̂_c` taken from the particles (see the parent module).
//!
//! ## Two parts
//! The BRDF is split into a Lambertian control variate and a residual,
//! `f = k_d + (f − k_d)` with `k_d` = [`Material::lambertian_part`] (exactly `f` for a Lambertian
//! material, whose residual is 0):
//!
//! * **Shared part** `k_d,c · E_c(n_s, n_g)`, `E_c = ∫ L_c(ω) max(0, n_s·ω) [n_g·ω > 0] dω`, from
//!   one set of `K = K_e + K_u` directions per frame shared by every shading point: `K_e` from
//!   the environment distribution `p_e` and `K_u` uniform on the sphere (`p_u = 1/4π`), each a
//!   randomly shifted rank-1 lattice (stratified in the sampler's `[0,1)²`), combined by the
//!   balance heuristic:
//!
//!   ```text
//!   Ê_c = Σ_j max(0, n_s·ω_j) [n_g·ω_j > 0] · L_c(ω_j) / (K_e p_e(ω_j) + K_u p_u)
//!   ```
//!
//!   Every point's `Ê` is unbiased (each lattice point is uniform under its random shift), the
//!   uniform share keeps the weights bounded where `p_e` is small, and the per-direction weight
//!   `L / (K_e p_e + K_u p_u)` is computed once per frame, so a point costs `K` multiply-adds
//!   per channel — and one cache hit for a run of points with the same normals (a plane).
//! * **Residual** `∫ (f − k_d) cos L dω` (glossy materials only), from `n` samples of the point
//!   itself, `⌊n/2⌋` from `p_e` and the rest from the BRDF, with the balance heuristic. It is small where
//!   the diffuse layer dominates, so few samples suffice.
//!
//! ## Common random numbers
//! The lattice shift and the residual's samples depend on the seed and the point but not on the
//! frame. Each frame's estimate is still unbiased on its own, while consecutive frames of a
//! slowly changing environment make nearly the same error: the normaliser adds little flicker.
//! The environment lattice is mapped through the binary-search (monotone) sampler, so a lattice
//! point moves continuously with the map.
//!
//! ## References
//! - E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//!   SIGGRAPH 1995 (the balance heuristic).
//! - R. Cranley, T. Patterson, "Randomization of number theoretic methods for multiple
//!   integration", SIAM J. Numer. Anal. 13, 1976 (randomly shifted lattices).

use super::kernel::{Texels, f_cos};
use crate::brdf::{Brdf, Material};
use crate::estimator::{FrameInput, SurfacePoint};
use crate::frame::EnvFrame;
use crate::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use crate::sampling::rng::SampleStream;
use glam::{Vec2, Vec3};

/// The sample counts of the normaliser.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NormaliserOptions {
    /// `K_e`: shared directions per frame from the environment distribution (default 192).
    pub shared_env: u32,
    /// `K_u`: shared directions per frame uniform on the sphere (default 64).
    pub shared_uniform: u32,
    /// Residual samples per glossy point and frame, half from the environment and half from the
    /// BRDF (default 8; unused at Lambertian points).
    pub residual: u32,
}

impl Default for NormaliserOptions {
    fn default() -> Self {
        NormaliserOptions {
            shared_env: 192,
            shared_uniform: 64,
            residual: 8,
        }
    }
}

impl NormaliserOptions {
    /// The most shared directions of either kind.
    pub const MAX_SHARED: u32 = 1 << 16;
    /// The most residual samples.
    pub const MAX_RESIDUAL: u32 = 1024;

    /// The counts clamped into their ranges (at least one shared direction in all).
    pub fn sanitised(self) -> Self {
        let shared_env = self.shared_env.min(Self::MAX_SHARED);
        let shared_uniform = self.shared_uniform.min(Self::MAX_SHARED);
        NormaliserOptions {
            shared_env,
            shared_uniform: if shared_env + shared_uniform == 0 {
                1
            } else {
                shared_uniform
            },
            residual: self.residual.min(Self::MAX_RESIDUAL),
        }
    }
}

/// The `frame` key of the normaliser's random streams: outside any sequence index, so the
/// numbers are the same in every frame (common random numbers).
const CRN_FRAME: u32 = u32::MAX;
/// The `point` key of the lattice shifts.
const LATTICE_POINT: u32 = u32::MAX;
/// The fractional part of the golden ratio: the generator of the rank-1 lattices.
const GOLDEN: f64 = 0.618_033_988_749_894_9;

/// The `i`-th of `n` points of a rank-1 (Fibonacci) lattice in `[0,1)²`, shifted by `shift`
/// modulo 1: `(frac(i φ + s.x), frac((i + ½)/n + s.y))`.
#[inline]
fn lattice(i: u32, n: u32, shift: Vec2) -> Vec2 {
    let a = (i as f64 * GOLDEN + shift.x as f64).fract();
    let b = ((i as f64 + 0.5) / n as f64 + shift.y as f64).fract();
    Vec2::new(a as f32, b as f32).min(Vec2::splat(1.0 - f32::EPSILON / 2.0))
}

/// One frame's shared directions and their weights, structure-of-arrays so that a point's sum
/// vectorises.
#[derive(Clone, Debug, Default)]
pub struct SharedDirections {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    /// `L_c / (K_e p_e + K_u p_u)` per channel.
    r: Vec<f32>,
    g: Vec<f32>,
    b: Vec<f32>,
    /// The binary-search distribution of the frame, when the input's is not one.
    own: Option<EnvDistribution>,
}

impl SharedDirections {
    /// Rebuilds the set for `env` (whose distribution `given` is used when it is a plain
    /// binary-search one of the same size, else one is built here), keyed by `seed`.
    pub fn rebuild(
        &mut self,
        env: &EnvFrame,
        given: &EnvDistribution,
        seed: u32,
        options: &NormaliserOptions,
    ) {
        let plain = EnvDistributionOptions {
            sampler: SamplerKind::BinarySearch,
            compensated: false,
        };
        let usable = given.options() == plain
            && (given.width(), given.height()) == (env.width(), env.height());
        let distribution = if usable {
            given
        } else {
            match &mut self.own {
                Some(d) if (d.width(), d.height()) == (env.width(), env.height()) => d.rebuild(env),
                other => *other = Some(EnvDistribution::with_options(env, plain)),
            }
            self.own.as_ref().expect("built above")
        };
        let (ke, ku) = (options.shared_env, options.shared_uniform);
        for v in [
            &mut self.x,
            &mut self.y,
            &mut self.z,
            &mut self.r,
            &mut self.g,
            &mut self.b,
        ] {
            v.clear();
        }
        let mut shifts = SampleStream::new(seed, CRN_FRAME, LATTICE_POINT, 0);
        let (shift_e, shift_u) = (shifts.next_vec2(), shifts.next_vec2());
        let uniform_pdf = 1.0 / (4.0 * std::f32::consts::PI);
        let mut push = |d: Vec3, radiance: Vec3, pdf_env: f32| {
            let denom = ke as f32 * pdf_env + ku as f32 * uniform_pdf;
            let w = if denom > 0.0 {
                radiance / denom
            } else {
                Vec3::ZERO
            };
            self.x.push(d.x);
            self.y.push(d.y);
            self.z.push(d.z);
            self.r.push(w.x);
            self.g.push(w.y);
            self.b.push(w.z);
        };
        for i in 0..ke {
            // `sample` draws the row from u.y: the lattice's regular coordinate.
            let s = distribution.sample(lattice(i, ke, shift_e));
            push(s.direction, s.radiance, s.pdf);
        }
        for i in 0..ku {
            let u = lattice(i, ku, shift_u);
            let cos_theta = 1.0 - 2.0 * u.y;
            let sin_theta = ((1.0 - cos_theta) * (1.0 + cos_theta)).max(0.0).sqrt();
            let (sin_phi, cos_phi) = (std::f32::consts::TAU * u.x).sin_cos();
            let d = Vec3::new(sin_phi * sin_theta, cos_theta, -cos_phi * sin_theta);
            let (ti, tj) =
                crate::sampling::latlong::direction_to_texel(d, env.width(), env.height());
            push(d, env.texel(ti, tj), distribution.texel_pdf(ti, tj));
        }
    }

    /// The number of shared directions.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether the set is empty.
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// `Ê_c(n_s, n_g) = Σ_j max(0, n_s·ω_j) [n_g·ω_j > 0] w_j,c` (module documentation).
    pub fn cosine_sum(&self, shading_normal: Vec3, geometric_normal: Vec3) -> Vec3 {
        let (mut r, mut g, mut b) = (0.0f32, 0.0f32, 0.0f32);
        let n = shading_normal;
        let m = geometric_normal;
        for j in 0..self.x.len() {
            let (x, y, z) = (self.x[j], self.y[j], self.z[j]);
            let cos_s = n.x * x + n.y * y + n.z * z;
            let cos_g = m.x * x + m.y * y + m.z * z;
            let c = if cos_s > 0.0 && cos_g > 0.0 {
                cos_s
            } else {
                0.0
            };
            r += c * self.r[j];
            g += c * self.g[j];
            b += c * self.b[j];
        }
        Vec3::new(r, g, b)
    }
}

/// A per-worker cache of the shared part for the last normals seen: points of one flat
/// surface share it exactly.
#[derive(Clone, Copy, Debug, Default)]
pub struct CosineCache {
    key: Option<(Vec3, Vec3)>,
    value: Vec3,
}

impl CosineCache {
    /// `shared.cosine_sum(n_s, n_g)`, from the cache when the normals are bit-for-bit the last
    /// ones.
    #[inline]
    pub fn get(&mut self, shared: &SharedDirections, n_s: Vec3, n_g: Vec3) -> Vec3 {
        if self.key != Some((n_s, n_g)) {
            self.value = shared.cosine_sum(n_s, n_g);
            self.key = Some((n_s, n_g));
        }
        self.value
    }

    /// Forgets the cached value (a new frame).
    pub fn clear(&mut self) {
        self.key = None;
    }
}

/// `Ẑ_c` at surface point `p` with index `point` (module documentation), and the number of
/// integrand evaluations it made beyond the shared set.
pub fn estimate(
    p: &SurfacePoint,
    point: u32,
    input: &FrameInput<'_>,
    texels: &Texels<'_>,
    shared: &SharedDirections,
    cache: &mut CosineCache,
    seed: u32,
    residual_samples: u32,
) -> (Vec3, u32) {
    if p.wo.z <= 0.0 {
        return (Vec3::ZERO, 0);
    }
    let kd = p.material.lambertian_part();
    let base = if kd == Vec3::ZERO {
        Vec3::ZERO
    } else {
        kd * cache.get(shared, p.frame.normal, p.geometric_normal)
    };
    if p.material.is_lambertian() || residual_samples == 0 {
        return (base, 0);
    }
    (
        base + residual(p, &p.material, kd, point, input, texels, seed, residual_samples),
        residual_samples,
    )
}

/// The balance-heuristic estimate of `∫ (f − k_d) cos θ L dω` from `n` samples: the first
/// `⌊n/2⌋` from the environment distribution, the rest from the BRDF (which covers every
/// direction the BRDF reflects into, so one sample is enough even for a compensated
/// environment distribution).
#[allow(clippy::too_many_arguments)]
fn residual(
    p: &SurfacePoint,
    material: &Material,
    kd: Vec3,
    point: u32,
    input: &FrameInput<'_>,
    texels: &Texels<'_>,
    seed: u32,
    n: u32,
) -> Vec3 {
    let n_env = n / 2;
    let n_brdf = n - n_env;
    let (ne, nb) = (n_env as f32, n_brdf as f32);
    let mut sum = Vec3::ZERO;
    for s in 0..n {
        let mut rng = SampleStream::new(seed, CRN_FRAME, point, s);
        let u = rng.next_vec2();
        let (wi, radiance, pdf_env, pdf_brdf) = if s < n_env {
            let (wi, pdf_env, radiance) = input.sample_env(u);
            (wi, radiance, pdf_env, material.pdf(p.wo, p.frame.to_local(wi)))
        } else {
            let Some(b) = material.sample(p.wo, u, rng.next_f32()) else {
                continue;
            };
            let wi = p.frame.to_world(b.wi);
            let t = texels.index(wi);
            (wi, texels.radiance(t), texels.pdf(t, wi), b.pdf)
        };
        let f = f_cos(p, wi);
        if f == Vec3::ZERO {
            continue;
        }
        let cos_s = p.frame.normal.dot(wi);
        let r = (f - kd * cos_s) * radiance;
        let denom = ne * pdf_env + nb * pdf_brdf;
        if denom > 0.0 {
            sum += r / denom;
        }
    }
    sum
}
