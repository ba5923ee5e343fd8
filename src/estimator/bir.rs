//! Bidirectional importance resampling (BIR): draw `M` candidate directions from one factor of
//! the integrand, weight them by the unshadowed target, resample `N ≪ M` of them with
//! replacement, and trace shadow rays for those `N` only.
//!
//! With candidates `x_j ~ q`, target `p̂(ω) = lum(f(ω) L(ω)) cos θ` (no visibility), weights
//! `w_j = p̂(x_j) / q(x_j)` and their sum `W`, the `N` resampled directions `y_k` give the
//! unbiased resampled-importance-sampling estimate
//!
//! ```text
//! F = (W / M) · (1/N) Σ_k f(y_k) L(y_k) cos θ_k V(y_k) / p̂(y_k)
//! ```
//!
//! (Talbot et al. 2005). It is unbiased wherever `q > 0` covers `p̂ > 0`: environment
//! candidates cover every lit direction, BRDF candidates every direction the BRDF reflects, and
//! the defensive mixture `½ p_env + ½ p_brdf` both. The `N` are drawn by systematic resampling
//! (one uniform, `N` evenly spaced points on the weights' CDF), which leaves each draw
//! marginally proportional to the weights.
//!
//! ## References
//! D. Burke, A. Ghosh, W. Heidrich, "Bidirectional Importance Sampling for Direct Illumination",
//! EGSR 2005. J. Talbot, D. Cline, P. Egbert, "Importance Resampling for Global Illumination",
//! EGSR 2005.

use super::{
    Estimator, EstimatorConfig, FrameInput, Method, PointEstimate, RenderStats, ShadingPoints,
    SurfacePoint, render_points, sample_rng, visible,
};
use crate::brdf::Brdf;
use crate::frame::{RenderedFrame, luminance};
use crate::scene::bvh::Bvh;
use glam::Vec3;

/// Where BIR's candidates come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CandidateSource {
    /// The environment distribution (weights from the BRDF).
    Env,
    /// The BRDF (weights from the environment).
    Brdf,
    /// The even mixture of both.
    Both,
}

/// A candidate kept for resampling: the scratch space of [`estimate_point`].
#[derive(Clone, Copy, Debug)]
pub struct Candidate {
    wi_world: Vec3,
    /// The unshadowed integrand `f L cos` (RGB).
    unshadowed: Vec3,
    /// The target `p̂`, luminance of `unshadowed`.
    target: f32,
    /// Running sum of resampling weights up to and including this candidate.
    cumulative_weight: f32,
}

/// The BIR estimator.
#[derive(Clone, Debug)]
pub struct Bir {
    source: CandidateSource,
    config: EstimatorConfig,
}

impl Bir {
    /// BIR with `config.candidates` candidates and `config.spp` resampled shadow rays per point.
    pub fn new(source: CandidateSource, config: EstimatorConfig) -> Self {
        Bir { source, config }
    }
}

/// Draws one candidate from `source` with the stream for candidate `j`; returns its world
/// direction, its source density and the environment's radiance from it, or `None` if the
/// draw produced no direction.
pub(crate) fn draw(
    source: CandidateSource,
    p: &SurfacePoint,
    input: &FrameInput<'_>,
    config: &EstimatorConfig,
    point: u32,
    j: u32,
) -> Option<(Vec3, f32, Vec3)> {
    let mut rng = sample_rng(config, input, point, j);
    let u = rng.next_vec2();
    let from_env = match source {
        CandidateSource::Env => true,
        CandidateSource::Brdf => false,
        CandidateSource::Both => rng.next_f32() < 0.5,
    };
    let (wi_world, q, radiance) = if from_env {
        let (wi_world, pdf_env, radiance) = input.sample_env(u);
        let q = match source {
            CandidateSource::Both => {
                0.5 * (pdf_env + p.material.pdf(p.wo, p.basis.to_local(wi_world)))
            }
            _ => pdf_env,
        };
        (wi_world, q, radiance)
    } else {
        let s = p.material.sample(p.wo, u, rng.next_f32())?;
        let wi_world = p.basis.to_world(s.wi);
        match source {
            CandidateSource::Both => {
                let (radiance, pdf_env) = input.radiance_and_pdf(wi_world);
                (wi_world, 0.5 * (pdf_env + s.pdf), radiance)
            }
            _ => (wi_world, s.pdf, input.env.radiance(wi_world)),
        }
    };
    (q > 0.0).then_some((wi_world, q, radiance))
}

/// Estimates one point by BIR, reusing `candidates` as scratch space.
pub fn estimate_point(
    source: CandidateSource,
    p: &SurfacePoint,
    bvh: &Bvh,
    input: &FrameInput<'_>,
    config: &EstimatorConfig,
    point: u32,
    candidates: &mut Vec<Candidate>,
) -> PointEstimate {
    let m = config.candidates.max(1);
    let n = config.spp;
    let mut out = PointEstimate::default();
    candidates.clear();
    let mut total = 0.0f32;
    for j in 0..m {
        let Some((wi_world, q, radiance)) = draw(source, p, input, config, point, j) else {
            continue;
        };
        out.shading_samples += 1;
        let wi = p.basis.to_local(wi_world);
        if wi.z <= 0.0 {
            continue;
        }
        let unshadowed = p.material.eval(p.wo, wi) * radiance * wi.z;
        let target = luminance(unshadowed);
        if target <= 0.0 {
            continue;
        }
        total += target / q;
        candidates.push(Candidate {
            wi_world,
            unshadowed,
            target,
            cumulative_weight: total,
        });
    }
    if candidates.is_empty() || n == 0 || total.is_nan() || total <= 0.0 {
        return out;
    }
    // Systematic resampling: N evenly spaced points, one random offset, on the weights' CDF.
    let mut rng = sample_rng(config, input, point, m);
    let offset = rng.next_f32();
    let mut sum = Vec3::ZERO;
    let mut c = 0usize;
    for k in 0..n {
        let t = (k as f32 + offset) / n as f32 * total;
        while c + 1 < candidates.len() && candidates[c].cumulative_weight <= t {
            c += 1;
        }
        let y = candidates[c];
        out.shadow_rays += 1;
        if visible(p, bvh, y.wi_world) {
            sum += y.unshadowed / y.target;
        }
    }
    out.radiance = sum * (total / (m as f32 * n as f32));
    out
}

impl Estimator for Bir {
    fn name(&self) -> &'static str {
        Method::Bir(self.source).name()
    }

    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        render_points::<Vec<Candidate>>(points, input, |p, index, scratch| {
            estimate_point(self.source, p, bvh, input, &self.config, index, scratch)
        })
    }
}
