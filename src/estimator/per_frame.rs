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
//! ## References
//! E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//! SIGGRAPH 1995.

use super::{
    Estimator, EstimatorConfig, FrameInput, LightSampler, Method, PointEstimate, RenderStats,
    ShadingPoints, SurfacePoint, render_points, sample_rng, visible,
};
use crate::brdf::Brdf;
use crate::frame::RenderedFrame;
use crate::sampling::env::BATCH;
use crate::sampling::rng::SampleRng;
use crate::sampling::sobol::ScrambledSobol;
use crate::scene::bvh::Bvh;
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
const NET_ENV: u32 = 0x656e_7600;
const NET_BRDF: u32 = 0x6272_6400;

/// The 2-D uniforms of one technique's `n` samples at the shading point with key `point`, one
/// of `per_pixel` points of its pixel: either each sample's own stream, or that point's share of
/// the pixel's net.
#[derive(Clone, Copy, Debug)]
struct Uniforms {
    net: Option<(ScrambledSobol, u32)>,
}

impl Uniforms {
    #[inline]
    fn new(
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
    fn get(&self, k: u32, rng: &mut SampleRng) -> Vec2 {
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
    fn get_alone(&self, k: u32, key: (&EstimatorConfig, &FrameInput<'_>, u32)) -> Vec2 {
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
    let (ne, nb) = (n_env as f32, n_brdf as f32);
    let env_uniforms = Uniforms::new(config, input, (point, per_pixel), NET_ENV, n_env);
    let brdf_uniforms = Uniforms::new(config, input, (point, per_pixel), NET_BRDF, n_brdf);
    let mut out = PointEstimate::default();
    // One term f L cos V / (n_e p_e + n_b p_b) of the balance-heuristic sum.
    let add = |wi_world: Vec3, cos: f32, f: Vec3, l: Vec3, denom: f32, out: &mut PointEstimate| {
        if cos <= 0.0 || denom <= 0.0 || f == Vec3::ZERO || l == Vec3::ZERO {
            return;
        }
        out.shadow_rays += 1;
        if visible(p, bvh, wi_world) {
            out.radiance += f * l * (cos / denom);
        }
    };
    // The environment's samples in batches, whose table lookups overlap.
    let mut us = [Vec2::ZERO; BATCH];
    let mut drawn = [(Vec3::ZERO, 0.0, Vec3::ZERO); BATCH];
    for first in (0..n_env).step_by(BATCH) {
        let batch = (n_env - first).min(BATCH as u32) as usize;
        for (b, u) in us[..batch].iter_mut().enumerate() {
            let k = first + b as u32;
            *u = env_uniforms.get_alone(k, (config, input, point));
        }
        input.sample_env_batch(&us[..batch], &mut drawn);
        for &(wi_world, pdf_env, l) in &drawn[..batch] {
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
            input.radiance_and_pdf(wi_world)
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
    out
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
        render_points::<()>(points, input, |p, index, _| {
            estimate_point(p, bvh, input, &self.config, (index, per_pixel), split)
        })
    }
}
