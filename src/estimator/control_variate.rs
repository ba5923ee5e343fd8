//! The per-frame estimators that share the particle filter's unshadowed integral: `mis-cv`,
//! a difference estimator, and `ratio`, the ratio estimator of Heitz, Hill & McGuire (2018).
//! They are the strongest per-frame competitors of `pf`: everything the filter knows without
//! its particles, with fresh light samples in place of them.
//!
//! For a shading point, write `g_c = f_c cos θ L_c` (channel `c`) and `V` the visibility. The
//! filter's normaliser ([`super::particle_filter::normaliser`]) estimates the unshadowed
//! integral `U_c = ∫ g_c dω` without rays, and, when the map's bright texels (a sun) hold at
//! least 10% of its luminance mass, takes them apart: `U'`
//! is then the integral over the rest of the map, and the bright texels' light that reaches
//! the point, `Σ_k g_k V(ω_k)`, has its own estimate from
//! [`super::particle_filter::PfOptions::bright_rays`] rays ([`super::particle_filter`], "The
//! bright texels apart"). With `n_e = ⌈N/2⌉` samples `ω_k` from the rest distribution `p'_e`
//! (the whole map's when nothing is split) and `n_b = ⌊N/2⌋` from the BRDF, balance-heuristic
//! terms `t_k,c = g'_c(ω_k) / (n_e p'_e(ω_k) + n_b p_b(ω_k))` (`g'` without the bright texels):
//!
//! ```text
//! mis-cv:  L̂_c = Û'_c − Σ_k t_k,c (1 − V(ω_k))                 + B̂_c
//! ratio:   L̂_c = Û'_c · Σ_k t_k,c V(ω_k) / Σ_k t_k,c          + B̂_c   (Û'_c where Σ_k t_k,c = 0)
//! ```
//!
//! `mis-cv` is unbiased: `Û'` is unbiased and its random numbers are independent of the
//! samples', and the sum is an unbiased MIS estimate of the blocked light `∫ g' (1 − V)`. A
//! point that nothing blocks has only the normaliser's small error; a point in shadow pays for
//! the blocked light, which MIS finds with the variance of plain sampling. Its estimate is not
//! clamped, so it can fall below 0 at nearly black points (the mean stays exact).
//!
//! `ratio` scales the unshadowed integral by the share of the sampled light that is visible.
//! It is exact where visibility is constant over the samples' support, and otherwise biased by
//! the ratio's `O(1/N)` term (Cochran 1977, ch. 6), but its error is bounded by `Û'` and it
//! never goes below 0. Evaluation tables mark it biased.
//!
//! Neither carries anything from frame to frame but the normaliser's own state: its residual
//! over the rest of the map at glossy points (the "carried residual",
//! [`super::particle_filter::NormaliserOptions::memory`], per point) and the shared
//! directions' common random numbers. With `--pf-residual-memory 0` they are per-frame
//! estimators in the strict sense. The shared tables are those of the filter, rebuilt per
//! frame by the same code as the filter's.
//!
//! With [`super::LightSampler::Sobol`] each technique's uniforms at a pixel's points form one
//! Owen-scrambled Sobol' net, as for `mis` ([`super::per_frame`]).
//!
//! ## References
//! - E. Heitz, S. Hill, M. McGuire, "Combining Analytic Direct Illumination and Stochastic
//!   Shadows", I3D 2018.
//! - W. G. Cochran, "Sampling Techniques", 3rd ed., Wiley 1977, ch. 6 (ratio estimators).
//! - E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//!   SIGGRAPH 1995.

use super::particle_filter::kernel::{Texels, brdf_sample_f_cos, f_cos};
use super::particle_filter::normaliser::{CosineCache, FrameNormaliser};
use super::particle_filter::{FramePlan, FrameTables, PfOptions, bright_light, sanitised};
use super::per_frame::{NET_BRDF, NET_ENV, Shadowed, Uniforms};
use super::{
    Estimator, EstimatorConfig, FrameInput, Method, PointEstimate, RenderStats, ShadingPoints,
    SurfacePoint, render_points_with_state, sample_rng,
};
use crate::brdf::Brdf;
use crate::frame::RenderedFrame;
use crate::scene::bvh::Bvh;
use glam::Vec3;

/// How the unshadowed integral and the fresh samples are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Combination {
    /// `Û − blocked` (`mis-cv`, unbiased).
    Difference,
    /// `Û · shadowed / unshadowed` (`ratio`, biased and consistent).
    Ratio,
}

/// `mis-cv` and `ratio` (module documentation).
#[derive(Debug)]
pub struct ControlVariate {
    combination: Combination,
    config: EstimatorConfig,
    options: PfOptions,
    tables: FrameTables,
    /// The normaliser's residual over the rest of the map per shading point, `R̂_{t−1}`.
    residuals: Vec<Vec3>,
    last_position: Option<u32>,
}

/// Per-worker scratch space.
#[derive(Default)]
struct Scratch {
    cache: CosineCache,
    bright: Vec<(Vec3, Vec3)>,
}

impl ControlVariate {
    /// The estimator with `config.spp` light samples per point and frame (MIS's split), and
    /// the normaliser and bright-texel options of `config.pf` (clamped into their ranges).
    pub fn new(combination: Combination, config: EstimatorConfig) -> Self {
        ControlVariate {
            combination,
            config,
            options: sanitised(config.pf),
            tables: FrameTables::default(),
            residuals: Vec::new(),
            last_position: None,
        }
    }

    /// The method this estimator is.
    pub fn method(&self) -> Method {
        match self.combination {
            Combination::Difference => Method::MisCv,
            Combination::Ratio => Method::Ratio,
        }
    }
}

impl Estimator for ControlVariate {
    fn name(&self) -> &'static str {
        self.method().name()
    }

    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        let n = points.points().len();
        let fresh = self.residuals.len() != n
            || !self.tables.has_previous()
            || self.last_position.is_none_or(|last| input.position <= last);
        if fresh {
            self.residuals.clear();
            self.residuals.resize(n, Vec3::ZERO);
        }
        let plan = self
            .tables
            .advance(input, self.config.seed, &self.options, fresh, false);
        let frame = PointContext {
            combination: self.combination,
            config: &self.config,
            options: &self.options,
            input,
            bvh,
            plan: &plan,
            per_pixel: points.per_pixel(),
        };
        let out = render_points_with_state::<_, Scratch>(
            points,
            input,
            &mut self.residuals,
            |p, index, residual, scratch| frame.estimate(p, index, &mut residual[0], scratch),
        );
        self.last_position = Some(input.position);
        self.tables.commit(input.env);
        out
    }
}

/// Everything a point's estimate reads in one frame.
struct PointContext<'a> {
    combination: Combination,
    config: &'a EstimatorConfig,
    options: &'a PfOptions,
    input: &'a FrameInput<'a>,
    bvh: &'a Bvh,
    plan: &'a FramePlan<'a>,
    per_pixel: u32,
}

impl PointContext<'_> {
    /// The estimate at surface point `p` (key `index`), updating its carried residual.
    fn estimate(
        &self,
        p: &SurfacePoint,
        index: u32,
        residual: &mut Vec3,
        scratch: &mut Scratch,
    ) -> PointEstimate {
        let (config, input, plan) = (self.config, self.input, self.plan);
        let normaliser = FrameNormaliser {
            input,
            shared: plan.shared,
            seed: config.seed,
            frame_key: plan.residual_frame,
            residual: plan.residual_samples,
            include_bright: !plan.split,
            carry: plan.carry,
        };
        let normalised = normaliser.estimate(p, index, &mut scratch.cache, *residual);
        *residual = normalised.rest_residual;
        let mut out = PointEstimate {
            shading_samples: normalised.evaluations,
            ..PointEstimate::default()
        };
        let unshadowed = normalised.z;

        // The fresh samples' balance-heuristic terms t_k, over the rest of the map when the
        // bright texels are apart (their radiance reads as 0 there).
        let texels: &Texels<'_> = &plan.texels;
        let spp = config.spp;
        let (n_env, n_brdf) = (spp.div_ceil(2), spp / 2);
        let (ne, nb) = (n_env as f32, n_brdf as f32);
        let key = (config, input, index);
        let env_uniforms = Uniforms::new(config, input, (index, self.per_pixel), NET_ENV, n_env);
        let brdf_uniforms = Uniforms::new(config, input, (index, self.per_pixel), NET_BRDF, n_brdf);
        let difference = self.combination == Combination::Difference;
        // mis-cv subtracts the blocked terms; ratio adds the visible ones (Σ t V).
        let mut shadowed = Shadowed::new(p, self.bvh, difference);
        let mut total = Vec3::ZERO;
        let mut add = |wi: Vec3, term: Vec3, out: &mut PointEstimate| {
            if !term.is_finite() || term.max_element() <= 0.0 {
                return;
            }
            total += term;
            out.shadow_rays += 1;
            shadowed.push(wi, term, out);
        };
        if p.wo.z > 0.0 {
            for k in 0..n_env {
                let Some(s) = texels.sample(env_uniforms.get_alone(k, key)) else {
                    continue;
                };
                out.shading_samples += 1;
                let f = f_cos(p, s.direction);
                if f == Vec3::ZERO || s.radiance == Vec3::ZERO {
                    continue;
                }
                let pdf_brdf = if nb > 0.0 {
                    p.material.pdf(p.wo, p.basis.to_local(s.direction))
                } else {
                    0.0
                };
                let denom = ne * s.pdf + nb * pdf_brdf;
                if denom > 0.0 {
                    add(s.direction, f * s.radiance / denom, &mut out);
                }
            }
            for k in 0..n_brdf {
                let mut rng = sample_rng(config, input, index, n_env + k);
                let u = brdf_uniforms.get(k, &mut rng);
                let Some(b) = p.material.sample(p.wo, u, rng.next_f32()) else {
                    continue;
                };
                out.shading_samples += 1;
                let (wi, f) = brdf_sample_f_cos(p, &b);
                if f == Vec3::ZERO {
                    continue;
                }
                let texel = texels.index(wi);
                let radiance = texels.radiance(texel);
                if radiance == Vec3::ZERO {
                    continue;
                }
                let pdf_env = if ne > 0.0 { texels.pdf(texel, wi) } else { 0.0 };
                let denom = ne * pdf_env + nb * b.pdf;
                if denom > 0.0 {
                    add(wi, f * radiance / denom, &mut out);
                }
            }
        }
        shadowed.flush(&mut out);
        let rest = if difference {
            // `out.radiance` holds −Σ t (1 − V).
            unshadowed + out.radiance
        } else {
            let visible = out.radiance;
            let ratio = |u: f32, v: f32, t: f32| if t > 0.0 { u * (v / t) } else { u };
            Vec3::new(
                ratio(unshadowed.x, visible.x, total.x),
                ratio(unshadowed.y, visible.y, total.y),
                ratio(unshadowed.z, visible.z, total.z),
            )
        };
        let bright = if plan.split {
            let (light, traced) = bright_light(
                plan.shared,
                p,
                index,
                config.seed,
                self.options.bright_rays,
                self.bvh,
                &mut scratch.bright,
            );
            out.shadow_rays += traced;
            light
        } else {
            Vec3::ZERO
        };
        out.radiance = rest + bright;
        out
    }
}
