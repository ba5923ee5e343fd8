//! Per-frame importance sampling: environment-CDF sampling, BRDF sampling, and both combined by
//! multiple importance sampling with the balance heuristic.
//!
//! With `n_e` directions from the environment distribution `p_e` and `n_b` from the BRDF
//! `p_b`, the balance-heuristic estimator is
//!
//! ```text
//! F = Σ_{k over all n_e + n_b samples} f(ω_k) L(ω_k) cos θ_k V(ω_k) / (n_e p_e(ω_k) + n_b p_b(ω_k))
//! ```
//!
//! which reduces to plain environment sampling for `n_b = 0` and plain BRDF sampling for
//! `n_e = 0`. MIS splits a budget of `N` shadow rays as `n_e = ⌈N/2⌉`, `n_b = ⌊N/2⌋`.
//!
//! With [`LightSampler::Sobol`] the 2-D uniforms that place each technique's samples come from
//! one Owen-scrambled Sobol' net per pixel and technique, shared out among the pixel's shading
//! points (the BRDF's lobe choice stays independent); with [`LightSampler::Independent`] every
//! sample has its own stream.
//!
//! When the frame's distribution has the cosine-bounded tables (`--env-cosine`,
//! [`crate::sampling::cosine`]), `p_e` is theirs for the shading normal's cell, for the
//! environment's samples and for the BRDF samples' weights alike. A pixel's environment samples
//! are drawn together across its points ([`EnvDraws`]), the same samples each point would draw
//! alone, and a point's shadow rays are traced together ([`Bvh::occluded_many`]).
//!
//! ## Level Lambertian points
//! With those tables, environment sampling alone (`n_b = 0`) at a Lambertian point whose
//! normal is along `±Y` knows its unshadowed integral `U = ∫ L max(0, n·ω) dω` exactly
//! ([`crate::sampling::env::EnvDistribution::cosine_level_integral`], times `|n_y|`), and
//! estimates only the light that is blocked:
//!
//! ```text
//! F = k_d U − Σ_k k_d L(ω_k) cos θ_k (1 − V(ω_k)) / (n_e p_e(ω_k)),
//! ```
//!
//! unbiased because `E[F] = k_d U − ∫ k_d L cos (1 − V) = ∫ k_d L cos V` (`p_e` is positive
//! wherever `cos θ > 0`). A point that nothing blocks has no variance at all; one in shadow
//! pays for the blocked light only.
//!
//! ## References
//! E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//! SIGGRAPH 1995.

use super::{
    Estimator, EstimatorConfig, FrameInput, LightSampler, Method, NO_ENV_SAMPLE, PointEstimate,
    RenderStats, ShadingPoint, ShadingPoints, SurfacePoint, render_points, sample_rng,
};
use crate::brdf::Brdf;
use crate::frame::RenderedFrame;
use crate::sampling::cosine::NormalCell;
use crate::sampling::env::BATCH;
use crate::sampling::rng::SampleRng;
use crate::sampling::sobol::ScrambledSobol;
use crate::scene::bvh::{Bvh, ShadowRay};
use glam::{Vec2, Vec3};

/// The per-frame estimators `env`, `brdf` and `mis`.
#[derive(Clone, Debug)]
pub struct PerFrame {
    method: Method,
    config: EstimatorConfig,
}

impl PerFrame {
    /// A per-frame estimator; `method` must be [`Method::Env`], [`Method::Brdf`] or
    /// [`Method::Mis`].
    ///
    /// # Panics
    /// For any other method.
    pub fn new(method: Method, config: EstimatorConfig) -> Self {
        assert!(
            matches!(method, Method::Env | Method::Brdf | Method::Mis),
            "not a per-frame method: {method:?}"
        );
        PerFrame { method, config }
    }

    /// How many of the `spp` samples come from the environment and from the BRDF.
    pub fn split(&self) -> (u32, u32) {
        let n = self.config.spp;
        match self.method {
            Method::Env => (n, 0),
            Method::Brdf => (0, n),
            _ => (n.div_ceil(2), n / 2),
        }
    }
}

/// The technique tags of the per-pixel nets ([`LightSampler::Sobol`]).
pub(crate) const NET_ENV: u32 = 0x656e_7600;
pub(crate) const NET_BRDF: u32 = 0x6272_6400;

/// The 2-D uniforms of one technique's `n` samples at the shading point with key `point`, one
/// of `per_pixel` points of its pixel: either each sample's own stream, or that point's share of
/// the pixel's net.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Uniforms {
    net: Option<(ScrambledSobol, u32)>,
}

impl Uniforms {
    #[inline]
    pub(crate) fn new(
        config: &EstimatorConfig,
        input: &FrameInput<'_>,
        (point, per_pixel): (u32, u32),
        technique: u32,
        n: u32,
    ) -> Self {
        let net = (config.sampler == LightSampler::Sobol && n > 0).then(|| {
            let per_pixel = per_pixel.max(1);
            let (pixel, sub) = (point / per_pixel, point % per_pixel);
            let net = ScrambledSobol::new(config.seed, input.position, pixel, technique);
            (net, sub.wrapping_mul(n))
        });
        Uniforms { net }
    }

    /// Sample `k`'s uniforms: the net's point, else the two drawn from `rng`. `rng` advances
    /// by two dimensions either way (without hashing for the net), so what it draws next is
    /// the same.
    #[inline]
    pub(crate) fn get(&self, k: u32, rng: &mut SampleRng) -> Vec2 {
        match self.net {
            Some((net, first)) => {
                *rng = rng.clone().at_dimension(rng.dimension() + 2);
                net.point(first.wrapping_add(k))
            }
            None => rng.next_vec2(),
        }
    }

    /// Sample `k`'s uniforms when nothing else is drawn from its stream (`key` = `(config,
    /// input, point)`): the net's point, else the first two numbers of sample `k`'s stream.
    #[inline]
    pub(crate) fn get_alone(&self, k: u32, key: (&EstimatorConfig, &FrameInput<'_>, u32)) -> Vec2 {
        match self.net {
            Some((net, first)) => net.point(first.wrapping_add(k)),
            None => sample_rng(key.0, key.1, key.2, k).next_vec2(),
        }
    }
}

/// Estimates one point with `n_env` environment and `n_brdf` BRDF samples, balance heuristic.
/// `(point, per_pixel)` are the point's key and the number of shading points per pixel (which
/// [`LightSampler::Sobol`] shares a pixel's nets among).
pub fn estimate_point(
    p: &SurfacePoint,
    bvh: &Bvh,
    input: &FrameInput<'_>,
    config: &EstimatorConfig,
    (point, per_pixel): (u32, u32),
    (n_env, n_brdf): (u32, u32),
) -> PointEstimate {
    let mut draws = EnvDraws::default();
    let drawn = draws.of_point_alone(p, input, config, (point, per_pixel), (n_env, n_brdf));
    estimate_drawn(p, bvh, input, config, (point, per_pixel), n_brdf, drawn)
}

/// [`estimate_point`] with the point's environment samples already drawn (`drawn`, one per
/// environment sample, as [`EnvDraws`] draws them) and `n_brdf` BRDF samples.
fn estimate_drawn(
    p: &SurfacePoint,
    bvh: &Bvh,
    input: &FrameInput<'_>,
    config: &EstimatorConfig,
    (point, per_pixel): (u32, u32),
    n_brdf: u32,
    drawn: &[(Vec3, f32, Vec3)],
) -> PointEstimate {
    let n_env = drawn.len() as u32;
    let (ne, nb) = (n_env as f32, n_brdf as f32);
    let brdf_uniforms = Uniforms::new(config, input, (point, per_pixel), NET_BRDF, n_brdf);
    let mut out = PointEstimate::default();
    // With the cosine-bounded tables, the BRDF samples' environment pdf is theirs for the
    // shading normal's cell, as the environment's samples were drawn.
    let cell = input
        .distribution
        .has_cosine()
        .then(|| env_cell(p.basis.normal, n_brdf));
    // A Lambertian point on a level surface, lit by environment samples alone: its unshadowed
    // integral is known exactly, so the samples estimate only the light that is blocked. (A
    // point seen from below its horizon reflects nothing, as `eval` says, and takes the plain
    // sum.)
    let level = cell
        .filter(|_| n_brdf == 0 && p.wo.z > 0.0 && p.material.is_lambertian())
        .and_then(|cell| input.distribution.cosine_level_integral(cell));
    // The terms f L cos V / (n_e p_e + n_b p_b) of the balance-heuristic sum wait here for
    // their shadow rays, which are traced together; they are added in the order they came
    // (or, at a level point, the blocked ones subtracted).
    let mut shadowed = Shadowed::new(p, bvh, level.is_some());
    let mut add =
        |wi_world: Vec3, cos: f32, f: Vec3, l: Vec3, denom: f32, out: &mut PointEstimate| {
            if cos <= 0.0 || denom <= 0.0 || f == Vec3::ZERO || l == Vec3::ZERO {
                return;
            }
            out.shadow_rays += 1;
            shadowed.push(wi_world, f * l * (cos / denom), out);
        };
    if let Some(unshadowed) = level {
        // The samples below then subtract their blocked terms (`eval` is `k_d` here).
        out.radiance = p.material.lambertian_part() * unshadowed * p.basis.normal.y.abs();
    }
    for &(wi_world, pdf_env, l) in drawn {
        if (pdf_env, l) == (NO_ENV_SAMPLE.1, NO_ENV_SAMPLE.2) {
            // A cell that sees no radiance drew nothing.
            continue;
        }
        out.shading_samples += 1;
        let wi = p.basis.to_local(wi_world);
        if wi.z <= 0.0 {
            continue;
        }
        let f = p.material.eval(p.wo, wi);
        let pdf_brdf = if nb > 0.0 {
            p.material.pdf(p.wo, wi)
        } else {
            0.0
        };
        add(wi_world, wi.z, f, l, ne * pdf_env + nb * pdf_brdf, &mut out);
    }
    for k in 0..n_brdf {
        let mut rng = sample_rng(config, input, point, n_env + k);
        let u = brdf_uniforms.get(k, &mut rng);
        let Some(s) = p.material.sample(p.wo, u, rng.next_f32()) else {
            continue;
        };
        out.shading_samples += 1;
        let wi_world = p.basis.to_world(s.wi);
        let (l, pdf_env) = if ne > 0.0 {
            match cell {
                Some(cell) => input.radiance_and_cosine_pdf(cell, wi_world),
                None => input.radiance_and_pdf(wi_world),
            }
        } else {
            (input.env.radiance(wi_world), 0.0)
        };
        add(
            wi_world,
            s.wi.z,
            s.f,
            l,
            ne * pdf_env + nb * s.pdf,
            &mut out,
        );
    }
    shadowed.flush(&mut out);
    out
}

/// The shadow rays of one point traced together.
const LANES: usize = 8;

/// Terms of one point's estimate waiting for their shadow rays: up to [`LANES`] of them are
/// traced together ([`Bvh::occluded_many`]), and the visible ones added to the estimate in the
/// order they were pushed, so the sum is the one of tracing each at once.
pub(crate) struct Shadowed<'a> {
    p: &'a SurfacePoint,
    bvh: &'a Bvh,
    rays: [ShadowRay; LANES],
    terms: [Vec3; LANES],
    len: usize,
    /// Subtract the terms whose direction is blocked, rather than add the visible ones.
    blocked: bool,
}

impl<'a> Shadowed<'a> {
    /// With `blocked`, the terms of blocked directions (below the geometric horizon, or
    /// occluded) are subtracted instead of the visible ones added: the estimate of
    /// `∫ f L cos (V − 1)` that a known unshadowed integral needs.
    pub(crate) fn new(p: &'a SurfacePoint, bvh: &'a Bvh, blocked: bool) -> Self {
        let ray = ShadowRay {
            origin: p.origin,
            dir: Vec3::Y,
            t_max: f32::INFINITY,
        };
        Shadowed {
            p,
            bvh,
            rays: [ray; LANES],
            terms: [Vec3::ZERO; LANES],
            len: 0,
            blocked,
        }
    }

    /// The term `term` of direction `wi_world`, counted if the environment is visible there
    /// (below the geometric horizon it is not, and no ray is traced).
    #[inline]
    pub(crate) fn push(&mut self, wi_world: Vec3, term: Vec3, out: &mut PointEstimate) {
        if wi_world.dot(self.p.geometric_normal) <= 0.0 {
            if self.blocked {
                out.radiance -= term;
            }
            return;
        }
        self.rays[self.len].dir = wi_world;
        self.terms[self.len] = term;
        self.len += 1;
        if self.len == LANES {
            self.flush(out);
        }
    }

    pub(crate) fn flush(&mut self, out: &mut PointEstimate) {
        let mut occluded = [false; LANES];
        let n = self.len;
        self.bvh.occluded_many(&self.rays[..n], &mut occluded[..n]);
        for (term, o) in self.terms[..n].iter().zip(occluded) {
            match (self.blocked, o) {
                (false, false) => out.radiance += *term,
                (true, true) => out.radiance -= *term,
                _ => {}
            }
        }
        self.len = 0;
    }
}

/// The cosine-bounded tables' cell for a point of shading normal `n` with `n_brdf` BRDF
/// samples: a level cell for a normal along ±Y under environment sampling alone (where it
/// comes with the exact unshadowed integral), else the grid cell. Under MIS the grid cell's
/// broader bound measured better on a level floor (`evaluate` on `city.exr`).
#[inline]
fn env_cell(n: Vec3, n_brdf: u32) -> NormalCell {
    if n_brdf == 0 {
        NormalCell::level_or_grid(n)
    } else {
        NormalCell::of(n)
    }
}

/// The most environment samples of one pixel that [`EnvDraws`] draws together; beyond, each
/// point draws its own.
const PIXEL_DRAWS_MAX: u64 = 4096;

/// The environment samples of one point, or of all of one pixel's surface points together:
/// batches of [`BATCH`] across the points, where each point alone would draw only its own few
/// samples, so that more of their table lookups overlap. A sample depends only on its point
/// and index, not on what it was drawn with, so the estimates are the same bit for bit.
#[derive(Debug, Default)]
pub struct EnvDraws {
    /// The pixel drawn for (its first point's key divided by the points per pixel); `None`
    /// after a point drawn alone.
    pixel: Option<u32>,
    /// `n_env` samples per point drawn, in order (a background point's unused).
    samples: Vec<(Vec3, f32, Vec3)>,
}

impl EnvDraws {
    /// The `n_env` environment samples of the point with key `point` (of a split `(n_env,
    /// n_brdf)`), drawing its whole pixel's first if they are not the pixel last drawn for.
    fn of_point(
        &mut self,
        points: &ShadingPoints,
        input: &FrameInput<'_>,
        config: &EstimatorConfig,
        point: u32,
        (n_env, n_brdf): (u32, u32),
    ) -> &[(Vec3, f32, Vec3)] {
        let per_pixel = points.per_pixel().max(1);
        let (pixel, k) = (point / per_pixel, point % per_pixel);
        if self.pixel != Some(pixel) {
            let surfaces = (0..per_pixel).filter_map(|k| {
                let key = pixel * per_pixel + k;
                match points.index_of_key(key).map(|i| &points.points()[i]) {
                    Some(ShadingPoint::Surface(p)) => Some((k, key, p)),
                    _ => None,
                }
            });
            self.draw(
                input,
                config,
                (per_pixel, per_pixel),
                (n_env, n_brdf),
                surfaces,
            );
            self.pixel = Some(pixel);
        }
        let first = (k * n_env) as usize;
        &self.samples[first..first + n_env as usize]
    }

    /// The `n_env` environment samples of surface point `p` with key `point`, one of
    /// `per_pixel` points of its pixel, drawn alone.
    fn of_point_alone(
        &mut self,
        p: &SurfacePoint,
        input: &FrameInput<'_>,
        config: &EstimatorConfig,
        (point, per_pixel): (u32, u32),
        split: (u32, u32),
    ) -> &[(Vec3, f32, Vec3)] {
        self.draw(input, config, (1, per_pixel), split, [(0, point, p)]);
        self.pixel = None;
        &self.samples
    }

    /// Draws the samples of `surfaces`, `(slot, key, point)` each, into slots
    /// `slot · n_env ..` of `slots · n_env` (`per_pixel`: the points per pixel the keys count),
    /// from each point's [`env_cell`].
    fn draw<'p>(
        &mut self,
        input: &FrameInput<'_>,
        config: &EstimatorConfig,
        (slots, per_pixel): (u32, u32),
        (n_env, n_brdf): (u32, u32),
        surfaces: impl IntoIterator<Item = (u32, u32, &'p SurfacePoint)>,
    ) {
        let n = n_env as usize;
        self.samples.clear();
        self.samples.resize(slots as usize * n, NO_ENV_SAMPLE);
        if n == 0 {
            return;
        }
        let cosine = input.distribution.has_cosine();
        let mut us = [Vec2::ZERO; BATCH];
        let mut cells = [NormalCell::of(Vec3::Y); BATCH];
        let mut slot_of = [0usize; BATCH];
        let mut drawn = [NO_ENV_SAMPLE; BATCH];
        let mut fill = 0;
        let mut flush = |fill: usize, us: &[Vec2], cells: &[NormalCell], slot_of: &[usize]| {
            if cosine {
                input.sample_env_cosine_batch(&cells[..fill], &us[..fill], &mut drawn);
            } else {
                input.sample_env_batch(&us[..fill], &mut drawn);
            }
            for (&slot, &d) in slot_of[..fill].iter().zip(&drawn) {
                self.samples[slot] = d;
            }
        };
        for (k, key, p) in surfaces {
            let uniforms = Uniforms::new(config, input, (key, per_pixel), NET_ENV, n_env);
            let cell = env_cell(p.basis.normal, n_brdf);
            for j in 0..n_env {
                us[fill] = uniforms.get_alone(j, (config, input, key));
                cells[fill] = cell;
                slot_of[fill] = k as usize * n + j as usize;
                fill += 1;
                if fill == BATCH {
                    flush(fill, &us, &cells, &slot_of);
                    fill = 0;
                }
            }
        }
        if fill > 0 {
            flush(fill, &us, &cells, &slot_of);
        }
    }
}

impl Estimator for PerFrame {
    fn name(&self) -> &'static str {
        self.method.name()
    }

    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        let split = self.split();
        let per_pixel = points.per_pixel();
        let config = &self.config;
        // Drawing a pixel's samples together pays for few samples per point; a pixel's worth of
        // many thousands would only hold memory.
        let together = u64::from(per_pixel) * u64::from(split.0) <= PIXEL_DRAWS_MAX;
        render_points::<EnvDraws>(points, input, |p, index, draws| {
            let drawn = if together {
                draws.of_point(points, input, config, index, split)
            } else {
                draws.of_point_alone(p, input, config, (index, per_pixel), split)
            };
            estimate_drawn(p, bvh, input, config, (index, per_pixel), split.1, drawn)
        })
    }
}
