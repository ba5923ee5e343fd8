//! Spatiotemporal weighted-reservoir resampling (ReSTIR-style), the reservoir baseline of the
//! particle filter: per shading point `spp` reservoirs, each fed every frame by fresh candidates
//! from the environment and the BRDF, merged with its own reservoir of the previous frame
//! (whose sample is re-weighted under the current frame's target), and then, in
//! [`Estimator::render`], resampled together with the temporal results of `k` neighbour points
//! on the image grid (the spatial pass). [`Restir::render_surface_points`] has no image grid and
//! stays temporal-only.
//!
//! ## Notation
//! Shading point `x` (static: the camera and scene do not move), frame `t`, direction `ω`:
//!
//! ```text
//! f̃_t(ω) = f_r(ω → wo) · L_t(ω) · cos θ       (RGB, unshadowed integrand)
//! p̂_t(ω) = lum(f̃_t(ω))                         (target, no visibility)
//! I_t    = ∫ f̃_t(ω) V(ω) dω                     (what each channel estimates)
//! ```
//!
//! ## One frame of one reservoir
//! **1. Candidates (streaming RIS).** `M = config.candidates` candidates: the first
//! `n_e = ⌈M/2⌉` from the environment distribution `p_e`, the other `n_b = ⌊M/2⌋` from the BRDF
//! `p_b` (a deterministic split, as the per-frame MIS estimator uses). With the balance
//! heuristic over the two techniques this is RIS with the mixture density
//!
//! ```text
//! q(ω) = (n_e p_e(ω) + n_b p_b(ω)) / M
//! w_j  = p̂_t(x_j) / (M q(x_j)) = p̂_t(x_j) / (n_e p_e(x_j) + n_b p_b(x_j))
//! ```
//!
//! and `q > 0` wherever `p̂_t > 0` (the environment covers every lit direction, the BRDF every
//! reflecting one; with `M = 1` there is no BRDF candidate, so a MIS-compensated environment
//! distribution then needs `M ≥ 2`). Weighted reservoir sampling keeps candidate `j` with probability
//! `w_j / Σ_{i≤j} w_i` (one uniform per candidate), so the kept `y_c` is drawn `∝ w_j`, and
//! `W_c = Σ_j w_j / p̂_t(y_c)` is its unbiased contribution weight: `E[g(y_c) W_c] = ∫ g` for
//! every `g` vanishing where `p̂_t` does (Talbot et al. 2005; Bitterli et al. 2020, Sec. 3). The
//! current reservoir's confidence is `M`.
//!
//! **2. Temporal merge.** The previous frame's reservoir holds `(y_p, W_p, H, p̂_{t−1}(y_p))`
//! with its confidence `H ≤ cap · M` (`cap = history_cap`, default 20: the history clamp of
//! Bitterli et al.). Both reservoirs are resampled once more (generalized RIS, Lin et al. 2022),
//! the previous sample's weight RE-EVALUATED under the current target `p̂_t`:
//!
//! ```text
//! w_c = m_c(y_c) · p̂_t(y_c) · W_c
//! w_p = m_p(y_p) · p̂_t(y_p) · W_p
//! y   = y_p with probability w_p / (w_c + w_p), else y_c
//! W   = (w_c + w_p) / p̂_t(y),        stored confidence min(M + H, cap · M)
//! ```
//!
//! This is unbiased (`E[g(y) W] = ∫ g`) when `m_c(ω) + m_p(ω) = 1` for every `ω` where the
//! integrand is non-zero, with `m_i` vanishing where input `i` cannot produce `ω` (Lin et al.
//! 2022, the GRIS unbiasedness condition). The two variants differ only in `m`:
//!
//! * **biased** (`restir`): the constant weights `m_c = M/(M+H)`, `m_p = H/(M+H)` — the paper's
//!   `1/M` normalisation, `W = (Σ_j w_j + H p̂_t(y_p) W_p) / ((M+H) p̂_t(y))`. Its expectation is
//!   right only where the previous reservoir can produce every direction lit now
//!   (`supp p̂_t V ⊆ supp p̂_{t−1} V`); where the environment was black at `t − 1` and is lit at
//!   `t` (a light switching on, a sun moving over a black sky) it is darkened by `M/(M+H)`, at
//!   worst `1/(1 + cap)`. Over a dim but positive sky the condition holds formally, but the
//!   previous reservoir reaches a newly lit texel only through the sky's tiny probability with
//!   a huge weight: the mean converges through rare fireflies, and in practice a moving sun
//!   renders too dark (measured in `tests/restir.rs`).
//! * **unbiased** (`restir-unbiased`): the generalized balance heuristic with each input's
//!   target as the proxy of its density and the confidences as counts,
//!
//!   ```text
//!   m_c(ω) = M p̂_t(ω)     / (M p̂_t(ω) + H p̂_{t−1}(ω))
//!   m_p(ω) = H p̂_{t−1}(ω) / (M p̂_t(ω) + H p̂_{t−1}(ω))
//!   ```
//!
//!   (Bitterli et al. 2020, the unbiased combination with MIS weights; Lin et al. 2022, the
//!   generalized balance heuristic). These sum to 1 wherever `p̂_t + p̂_{t−1} > 0`, and
//!   `m_p = 0` where the previous reservoir cannot have a sample (`p̂_{t−1} = 0`), so no
//!   direction lit now is under-counted. It needs `p̂_{t−1}(y_c)`: the estimator keeps a copy of
//!   the previous environment frame, and `p̂_{t−1}(y_p)` is stored in the reservoir. For a
//!   static environment `m` equals the biased weights. Visibility needs no extra rays: the
//!   previous reservoir's domain is `supp p̂_{t−1} V` with the same `V` (the point is static),
//!   and where `V(ω) = 0` the integrand vanishes anyway, so using `p̂` instead of `p̂ V` in `m`
//!   changes nothing that is counted. The unbiased variant therefore traces exactly as many
//!   shadow rays as the biased one (no Z counting with visibility checks is needed).
//!
//! **3. Spatial pass** (`k = spatial_neighbours > 0`, [`Estimator::render`] only). The temporal
//! results of all points are computed first into a read-only buffer; then each reservoir of
//! point `x_0` draws `k` neighbour pixels uniformly in a disk of `spatial_radius` pixels (a
//! random shading point of each), skipping points off the image, background, duplicates, and
//! points whose shading normal is more than about 25° off or whose roughness or metalness
//! differs by more than 0.1 (a test of geometry and material only, never of the samples, so
//! it keeps the unbiased variant unbiased). Inputs `l = 0..n` (the point itself and the
//! accepted neighbours, slot `k` of each) hold `(y_l, W_l, c_l, p̂_l(y_l))` with the temporal
//! confidence `c_l = M + H_l`. Every `y_l` is a world direction and the environment is
//! distant, so it is valid at `x_0`; it is re-weighted under `x_0`'s target `p̂_0` (its BRDF,
//! normal and `wo`):
//!
//! ```text
//! w_l = m̃_l(y_l) · p̂_0(y_l) · W_l,        select s ∝ w_l,        W = Σ_l w_l / p̂_0(y_s)
//! ```
//!
//! * **biased**: `m̃_l = c_l / Σ_j c_j` (constant; it darkens where a neighbour's domain lacks
//!   directions lit at `x_0`, e.g. near shadow edges, and with visibility reuse that deficit
//!   compounds over frames: measured −17 % in a penumbra and −4.5 % on lit points near it in
//!   `tests/restir.rs`).
//! * **unbiased**: the generalised balance heuristic `m̃_l(y) = c_l p̂_l(y) / Σ_j c_j p̂_j(y)`
//!   (Lin et al. 2022; Bitterli et al. 2020, Sec. 4), `p̂_j` the unshadowed target of point
//!   `j`. With visibility reuse (default) the inputs do not cover the same domain: a
//!   neighbour's temporal reservoir lost, through its previous reservoir, the directions
//!   occluded *at the neighbour*, so it only estimates `∫ g` for `g` vanishing where `V_j = 0`.
//!   The contribution weight of the selected input is therefore taken with visibility,
//!   `m_s(y) = c_s p̂_s(y) V_s(y) / Σ_j c_j p̂_j(y) V_j(y)`: since `w_s = m̃_s p̂_0 W_s`, setting
//!   `W = m_s(y_s) W_s Σ_l w_l / w_s` gives
//!
//!   ```text
//!   W = Σ_l w_l / p̂_0(y_s) · V_s(y_s) · Σ_j c_j p̂_j(y_s) / Σ_j c_j p̂_j(y_s) V_j(y_s)
//!   ```
//!
//!   and `E[g(Y) W] = Σ_s E[g(y_s) m_s(y_s) W_s] = Σ_s ∫ g m_s = ∫ g` for every `g` vanishing
//!   where `p̂_0 V_0 = 0` (the ratio `w_s / Σ w` of the selection cancels; the argument needs
//!   only the marginal of each input, so the correlation between neighbours' reservoirs does
//!   not matter, and `m_s` vanishes wherever input `s` cannot produce `y`). `V_0(y_s)` is the
//!   shading ray; `V_j(y_s)` costs one shadow ray from each neighbour with `c_j p̂_j(y_s) > 0`,
//!   traced only when `V_0(y_s) = 1` (otherwise the contribution and, with visibility reuse,
//!   the stored weight are 0), and counted in [`RenderStats::shadow_rays`]. Without
//!   visibility reuse every reservoir covers its whole `supp p̂` (by induction over frames:
//!   the candidates do, `m_c + m_p = 1` in the temporal merge, `m̃` sums to 1 in the spatial
//!   one), so then `m_s = m̃_s`, the ratio is 1 and no extra rays are traced.
//!
//! The result is shaded (step 4) and stored for the next frame's temporal merge, its `p̂_0(y)`
//! as the stored target and its confidence `min(Σ_l c_l, cap · M)`.
//!
//! **4. Shading.** One shadow ray for `y` (if the reservoir holds a sample); each channel's
//! estimate is `f̃_t(y) V(y) W`, averaged over the `spp` reservoirs of the point. With
//! visibility reuse (default, as in the paper) a reservoir whose sample is occluded keeps its
//! confidence but `W = 0` for the next frame, so occluded samples are not carried forward:
//! `W V(y)` is still an unbiased contribution weight for integrands that vanish where `V = 0`,
//! which is all the merge of the next frame needs.
//!
//! ## Limits
//! Reuse carries directions, not lights: when a small light moves by a texel, a reservoir
//! whose sample sat on the part it left keeps a large confidence but no longer helps, and the
//! balance heuristic cannot know that in advance. On a 2×2-texel sun moving a quarter texel
//! per frame the unbiased variant's error is then above per-frame BIR's at equal budget; on a
//! soft light it is well below (both measured in `tests/restir.rs`).
//!
//! ## Cost per point and frame
//! Temporal: `spp · M` candidate evaluations plus one re-evaluation of the previous sample per
//! reservoir (plus one lookup of the previous environment in the unbiased variant). Spatial,
//! per reservoir with `n − 1 ≤ k` accepted neighbours: `n` environment lookups and BRDF
//! evaluations at `x_0`, and in the unbiased variant `n (n − 1)` more BRDF evaluations for
//! `p̂_j(y_l)`. Shadow rays: `spp` (biased, or unbiased without visibility reuse); unbiased
//! with visibility reuse and spatial reuse at most `spp (1 + k)`. Without spatial reuse
//! (`k = 0` or [`Restir::render_surface_points`]) exactly `spp`.
//!
//! Randomness: candidate `j` of reservoir `k` uses the stream of sample `k (M + 1) + j` (its
//! dimension 3 decides the reservoir update), the merge uses sample `k (M + 1) + M`, and the
//! spatial pass of reservoir `k` sample `2³¹ + k` (neighbour offsets, then the selection), so
//! images do not depend on thread scheduling.
//!
//! ## Defaults
//! `spatial_neighbours = 3`, `spatial_radius = 3` px, `history_cap = 20`, from
//! `measurements_of_the_spatial_options` in `tests/restir.rs` (sphere-plane at 32², static
//! sky, spp 1, M 8; surface RMSE): the radius 3 beat 6 and 10 in every case, and with spatial
//! reuse cap 20 beat caps 4 and 1 on that static scene (unbiased 0.053 vs 0.058 and 0.068).
//! On moving lights a small cap is far better (see the limits above): lower `history_cap`
//! for fast-changing environments.
//!
//! ## References
//! B. Bitterli, C. Wyman, M. Pharr, P. Shirley, A. Lefohn, W. Jarosz, "Spatiotemporal
//! reservoir resampling for real-time ray tracing with dynamic direct lighting", ACM Trans.
//! Graph. 39(4) (SIGGRAPH 2020). D. Lin, M. Kettunen, B. Bitterli, J. Pantaleoni, C. Yuksel,
//! C. Wyman, "Generalized Resampled Importance Sampling: Foundations of ReSTIR", ACM Trans.
//! Graph. 41(4) (SIGGRAPH 2022). J. Talbot, D. Cline, P. Egbert, "Importance Resampling for
//! Global Illumination", EGSR 2005.

use super::{
    Estimator, EstimatorConfig, FrameInput, Method, PointEstimate, RenderStats, ShadingPoints,
    SurfacePoint, render_points_with_state, sample_rng, visible,
};
use crate::brdf::Brdf;
use crate::frame::{EnvFrame, RenderedFrame, luminance};
use crate::scene::bvh::Bvh;
use glam::Vec3;
use rayon::prelude::*;

#[path = "restir_spatial.rs"]
mod spatial;
pub use spatial::MAX_SPATIAL_NEIGHBOURS;

/// Options of the reservoir estimator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RestirOptions {
    /// The history clamp: a reservoir's confidence (the candidate count it stands for) never
    /// exceeds `history_cap × candidates` (default 20, as Bitterli et al.). 0 disables temporal
    /// reuse (per-frame RIS).
    pub history_cap: u32,
    /// Visibility reuse: a reservoir whose sample is found occluded carries no weight into the
    /// next frame (default true, as the paper does).
    pub visibility_reuse: bool,
    /// Spatial reuse: how many neighbour points `k` each reservoir is resampled with after the
    /// temporal pass (default 3; 0 disables the spatial pass, leaving temporal-only reuse; at
    /// most [`MAX_SPATIAL_NEIGHBOURS`]). Only [`Estimator::render`] has neighbours: points
    /// given to [`Restir::render_surface_points`] are never combined.
    pub spatial_neighbours: u32,
    /// The radius, in pixels, of the disk on the image grid that neighbours are drawn from
    /// uniformly (default 10).
    pub spatial_radius: f32,
}

impl Default for RestirOptions {
    fn default() -> Self {
        RestirOptions {
            history_cap: 20,
            visibility_reuse: true,
            spatial_neighbours: 3,
            spatial_radius: 3.0,
        }
    }
}

/// One weighted reservoir: the direction it holds and its weights, as kept between frames.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Reservoir {
    /// The selected direction `y` in world space (meaningful when `contribution_weight > 0`).
    pub wi_world: Vec3,
    /// The unbiased contribution weight `W = Σ w / p̂_t(y)`; 0 for an empty reservoir (or,
    /// with visibility reuse, one whose sample is occluded).
    pub contribution_weight: f32,
    /// The target `p̂_t(y)` of the frame that last selected `y` (0 if empty).
    pub target: f32,
    /// The confidence: how many candidates the reservoir stands for, capped at
    /// `history_cap × candidates`; 0 before the first frame.
    pub confidence: u32,
}

/// A direction under the current target: what the reservoir needs to keep it.
#[derive(Clone, Copy, Debug)]
struct Selected {
    wi_world: Vec3,
    /// `f_r cos θ` (RGB), to re-evaluate the target under another environment.
    reflectance: Vec3,
    /// `f̃_t = f_r L_t cos θ` (RGB).
    unshadowed: Vec3,
    /// `p̂_t = lum(f̃_t)`.
    target: f32,
}

/// The shading point a reservoir belongs to, and the frame.
#[derive(Clone, Copy)]
struct At<'a> {
    p: &'a SurfacePoint,
    bvh: &'a Bvh,
    input: &'a FrameInput<'a>,
    /// The point's index (a key of the random numbers).
    point: u32,
}

/// `f_r cos θ` at world direction `wi_world`, or `None` below the shading horizon.
#[inline]
fn reflectance(p: &SurfacePoint, wi_world: Vec3) -> Option<Vec3> {
    let wi = p.basis.to_local(wi_world);
    (wi.z > 0.0).then(|| p.material.eval(p.wo, wi) * wi.z)
}

/// The spatiotemporal weighted-reservoir estimator, biased or unbiased (see the module docs). Its
/// state is one flat array of `spp` reservoirs per shading point, kept across frames.
///
/// Frames are expected in increasing `position`. A frame whose index does not exceed the
/// last one rendered (a new sequence), or a change in the number of shading points or of
/// `spp`, starts afresh with empty reservoirs.
#[derive(Clone, Debug)]
pub struct Restir {
    unbiased: bool,
    config: EstimatorConfig,
    options: RestirOptions,
    /// Reservoirs of all points, `spp` (at least 1) consecutive ones per point.
    reservoirs: Vec<Reservoir>,
    /// `(points, reservoirs per point)` the state was laid out for.
    layout: (usize, usize),
    /// The position of the last frame rendered.
    last_position: Option<u32>,
    /// The last frame's environment (kept by the unbiased variant only).
    previous_env: Option<EnvFrame>,
}

impl Restir {
    /// The estimator with default [`RestirOptions`]: `config.spp` reservoirs (shadow rays) per
    /// point, each fed `config.candidates` candidates per frame.
    pub fn new(unbiased: bool, config: EstimatorConfig) -> Self {
        Self::with_options(unbiased, config, RestirOptions::default())
    }

    /// The estimator with the given options.
    pub fn with_options(unbiased: bool, config: EstimatorConfig, options: RestirOptions) -> Self {
        Restir {
            unbiased,
            config,
            options,
            reservoirs: Vec::new(),
            layout: (0, 0),
            last_position: None,
            previous_env: None,
        }
    }

    /// Whether this is the unbiased variant.
    pub fn unbiased(&self) -> bool {
        self.unbiased
    }

    /// The options in use.
    pub fn options(&self) -> RestirOptions {
        self.options
    }

    /// The reservoirs after the last frame: those of point `i` are
    /// `reservoirs()[i * s .. (i + 1) * s]` with `s = max(spp, 1)`; background points' stay
    /// empty.
    pub fn reservoirs(&self) -> &[Reservoir] {
        &self.reservoirs
    }

    /// Forgets all history: the next frame starts afresh.
    pub fn reset(&mut self) {
        self.reservoirs.clear();
        self.layout = (0, 0);
        self.last_position = None;
        self.previous_env = None;
    }

    /// Renders one frame at free-standing surface points, point `i` keyed (for the random
    /// numbers and the reservoirs) as shading point `i`; state is kept across calls as in
    /// [`Estimator::render`]. For analyses and tests that need no camera. The points have no
    /// image grid, so there is no spatial pass: this is temporal-only reuse whatever
    /// `spatial_neighbours` says.
    pub fn render_surface_points(
        &mut self,
        points: &[SurfacePoint],
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (Vec<PointEstimate>, RenderStats) {
        let slots = self.slots_per_point();
        let mut state = self.begin_frame(points.len(), input);
        let this = &*self;
        let estimates: Vec<PointEstimate> = points
            .par_iter()
            .zip(state.par_chunks_mut(slots))
            .enumerate()
            .map(|(i, (p, r))| this.estimate_point(p, bvh, input, i as u32, r))
            .collect();
        let mut stats = RenderStats::default();
        for e in &estimates {
            stats.shadow_rays += e.shadow_rays as u64;
            stats.shading_samples += e.shading_samples as u64;
            stats.surface_points += 1;
        }
        self.end_frame(state, input);
        (estimates, stats)
    }

    fn slots_per_point(&self) -> usize {
        self.config.spp.max(1) as usize
    }

    /// Takes the state out for one frame, reinitialised if the points or the budget changed or
    /// the position did not advance (a new sequence).
    fn begin_frame(&mut self, n_points: usize, input: &FrameInput<'_>) -> Vec<Reservoir> {
        let layout = (n_points, self.slots_per_point());
        let advanced = self.last_position.is_some_and(|last| input.position > last);
        if layout != self.layout || !advanced {
            self.reset();
            self.reservoirs
                .resize(layout.0 * layout.1, Reservoir::default());
            self.layout = layout;
        }
        std::mem::take(&mut self.reservoirs)
    }

    /// Puts the state back and remembers the frame (and, unbiased, its environment).
    fn end_frame(&mut self, state: Vec<Reservoir>, input: &FrameInput<'_>) {
        self.reservoirs = state;
        self.last_position = Some(input.position);
        if self.unbiased {
            // A clone shares the frame's texels: no copy.
            self.previous_env = Some(input.env.clone());
        }
    }

    /// Advances the reservoirs of one point by one frame and estimates its radiance.
    fn estimate_point(
        &self,
        p: &SurfacePoint,
        bvh: &Bvh,
        input: &FrameInput<'_>,
        point: u32,
        reservoirs: &mut [Reservoir],
    ) -> PointEstimate {
        let mut out = PointEstimate::default();
        if self.config.spp == 0 {
            return out;
        }
        let at = At {
            p,
            bvh,
            input,
            point,
        };
        let mut sum = Vec3::ZERO;
        for (k, r) in reservoirs.iter_mut().enumerate() {
            sum += self.update_reservoir(&at, k as u32, r, &mut out);
        }
        out.radiance = sum / reservoirs.len() as f32;
        out
    }

    /// Streaming RIS over this frame's candidates, temporal merge with `r`, shading; `r`
    /// becomes this frame's reservoir. Returns `f̃_t(y) V(y) W`.
    fn update_reservoir(
        &self,
        at: &At<'_>,
        k: u32,
        r: &mut Reservoir,
        out: &mut PointEstimate,
    ) -> Vec3 {
        let t = self.temporal(at, k, r, out);
        let m = self.config.candidates.max(1);
        let cap = self.options.history_cap.saturating_mul(m);
        // Stored confidence min(M + H, cap·M): the next frame's H never exceeds the cap.
        r.confidence = t.confidence.min(cap);

        // 3. Shading: one shadow ray for y, estimate f̃_t(y) V(y) W.
        let Some(y) = t.chosen else {
            r.contribution_weight = 0.0;
            r.target = 0.0;
            return Vec3::ZERO;
        };
        let weight = t.total / y.target;
        r.wi_world = y.wi_world;
        r.target = y.target;
        r.contribution_weight = weight;
        out.shadow_rays += 1;
        if visible(at.p, at.bvh, y.wi_world) {
            y.unshadowed * weight
        } else {
            if self.options.visibility_reuse {
                r.contribution_weight = 0.0;
            }
            Vec3::ZERO
        }
    }

    /// Steps 1 and 2 of one reservoir: streaming RIS over this frame's candidates and the
    /// temporal merge with the previous frame's reservoir `r` (read only).
    fn temporal(&self, at: &At<'_>, k: u32, r: &Reservoir, out: &mut PointEstimate) -> Temporal {
        let At {
            p,
            bvh: _,
            input,
            point,
        } = *at;
        let m = self.config.candidates.max(1);
        let (n_e, n_b) = (m.div_ceil(2), m / 2);
        let base = k.wrapping_mul(m + 1);

        // 1. Streaming RIS: w_j = p̂_t(x_j) / (n_e p_e(x_j) + n_b p_b(x_j)); keep x_j with
        //    probability w_j / Σ_{i≤j} w_i.
        let mut w_sum = 0.0f32;
        let mut current: Option<Selected> = None;
        for j in 0..m {
            let mut rng = sample_rng(&self.config, input, point, base.wrapping_add(j));
            let u = rng.next_vec2();
            let (wi_world, wi, f, radiance, pdf_env, pdf_brdf) = if j < n_e {
                let (direction, pdf_env, radiance) = input.sample_env(u);
                let wi = p.basis.to_local(direction);
                out.shading_samples += 1;
                if wi.z <= 0.0 {
                    continue;
                }
                let pdf_brdf = if n_b > 0 {
                    p.material.pdf(p.wo, wi)
                } else {
                    0.0
                };
                let f = p.material.eval(p.wo, wi);
                (direction, wi, f, radiance, pdf_env, pdf_brdf)
            } else {
                let Some(s) = p.material.sample(p.wo, u, rng.next_f32()) else {
                    continue;
                };
                out.shading_samples += 1;
                let wi_world = p.basis.to_world(s.wi);
                let (radiance, pdf_env) = input.radiance_and_pdf(wi_world);
                (wi_world, s.wi, s.f, radiance, pdf_env, s.pdf)
            };
            let denominator = n_e as f32 * pdf_env + n_b as f32 * pdf_brdf;
            let reflectance = f * wi.z;
            let unshadowed = reflectance * radiance;
            let target = luminance(unshadowed);
            if !(target > 0.0 && denominator > 0.0) {
                continue;
            }
            let w = target / denominator;
            w_sum += w;
            if rng.at_dimension(3).next_f32() * w_sum < w {
                current = Some(Selected {
                    wi_world,
                    reflectance,
                    unshadowed,
                    target,
                });
            }
        }
        // Σ w over the resampled inputs so far: W = total / p̂_t(y).
        let mut total = if current.is_some() { w_sum } else { 0.0 };
        let mut chosen = current;

        // 2. Temporal merge with the previous frame's reservoir.
        let cap = self.options.history_cap.saturating_mul(m);
        let previous_env = self.previous_env.as_ref().filter(|_| self.unbiased);
        let history = if self.unbiased && previous_env.is_none() {
            0
        } else {
            r.confidence.min(cap)
        };
        if history > 0 {
            let (m_f, h_f) = (m as f32, history as f32);
            // The previous sample under the CURRENT target p̂_t.
            let previous = if r.contribution_weight > 0.0 {
                out.shading_samples += 1;
                reflectance(p, r.wi_world).and_then(|reflectance| {
                    let unshadowed = reflectance * input.env.radiance(r.wi_world);
                    let target = luminance(unshadowed);
                    (target > 0.0).then_some(Selected {
                        wi_world: r.wi_world,
                        reflectance,
                        unshadowed,
                        target,
                    })
                })
            } else {
                None
            };
            let (w_c, w_p) = match previous_env {
                // Biased: constant weights, m_c = M/(M+H), m_p = H/(M+H).
                None => (
                    total * (m_f / (m_f + h_f)),
                    previous.map_or(0.0, |y| {
                        y.target * r.contribution_weight * (h_f / (m_f + h_f))
                    }),
                ),
                // Unbiased: m_c(ω) = M p̂_t / (M p̂_t + H p̂_{t−1}), m_p(ω) = H p̂_{t−1} / (same).
                Some(prev_env) => {
                    let w_c = current.map_or(0.0, |y| {
                        out.shading_samples += 1;
                        let target_prev = luminance(y.reflectance * prev_env.radiance(y.wi_world));
                        let m_c = m_f * y.target / (m_f * y.target + h_f * target_prev.max(0.0));
                        m_c * total
                    });
                    let w_p = previous.map_or(0.0, |y| {
                        let target_prev = r.target.max(0.0);
                        let m_p = h_f * target_prev / (m_f * y.target + h_f * target_prev);
                        m_p * y.target * r.contribution_weight
                    });
                    (w_c, w_p)
                }
            };
            total = w_c + w_p;
            if total > 0.0 && previous.is_some() {
                let u = sample_rng(&self.config, input, point, base.wrapping_add(m)).next_f32();
                if u * total < w_p {
                    chosen = previous;
                }
            }
        }
        Temporal {
            chosen: chosen.filter(|_| total > 0.0 && total.is_finite()),
            total,
            confidence: m.saturating_add(history),
        }
    }
}

/// The outcome of the temporal pass of one reservoir (steps 1 and 2).
#[derive(Clone, Copy, Debug)]
struct Temporal {
    /// The selected sample, `None` if the reservoir is empty.
    chosen: Option<Selected>,
    /// `Σ w` of the merge: `W = total / p̂_t(y)`.
    total: f32,
    /// The confidence this frame, `M + H` (before the clamp to `cap · M`).
    confidence: u32,
}

impl Temporal {
    /// As a reservoir (its confidence the unclamped `M + H`), for the spatial pass.
    fn reservoir(&self) -> Reservoir {
        match self.chosen {
            Some(y) => Reservoir {
                wi_world: y.wi_world,
                contribution_weight: self.total / y.target,
                target: y.target,
                confidence: self.confidence,
            },
            None => Reservoir {
                confidence: self.confidence,
                ..Reservoir::default()
            },
        }
    }
}

impl Estimator for Restir {
    fn name(&self) -> &'static str {
        Method::Restir {
            unbiased: self.unbiased,
        }
        .name()
    }

    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        let (w, h) = (points.width(), points.height());
        let mut state = self.begin_frame(points.points().len(), input);
        let result = if w == 0 || h == 0 {
            (
                RenderedFrame::black(input.env.number, input.env.time, w, h),
                RenderStats::default(),
            )
        } else if self.options.spatial_neighbours > 0 && self.config.spp > 0 {
            self.render_spatiotemporal(points, bvh, input, &mut state)
        } else {
            let this = &*self;
            render_points_with_state::<_, ()>(points, input, &mut state, |p, index, r, _| {
                this.estimate_point(p, bvh, input, index, r)
            })
        };
        self.end_frame(state, input);
        result
    }
}
