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
//! ## References
//! E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//! SIGGRAPH 1995.

use super::{
    Estimator, EstimatorConfig, FrameInput, Method, PointEstimate, RenderStats, ShadingPoints,
    SurfacePoint, render_points, sample_rng, visible,
};
use crate::brdf::Brdf;
use crate::frame::RenderedFrame;
use crate::scene::bvh::Bvh;
use glam::Vec3;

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

/// Estimates one point with `n_env` environment and `n_brdf` BRDF samples, balance heuristic.
pub fn estimate_point(
    p: &SurfacePoint,
    bvh: &Bvh,
    input: &FrameInput<'_>,
    config: &EstimatorConfig,
    point: u32,
    (n_env, n_brdf): (u32, u32),
) -> PointEstimate {
    let (ne, nb) = (n_env as f32, n_brdf as f32);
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
    for k in 0..n_env {
        let mut rng = sample_rng(config, input, point, k);
        let (wi_world, pdf_env, l) = input.sample_env(rng.next_vec2());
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
        let u = rng.next_vec2();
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
        render_points::<()>(points, input, |p, index, _| {
            estimate_point(p, bvh, input, &self.config, index, split)
        })
    }
}
