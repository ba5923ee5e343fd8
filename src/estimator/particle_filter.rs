//! The sequential Monte Carlo particle filter over directions (Ghosh, Doucet & Heidrich 2006):
//! per shading point `N = spp` direction particles with log-weights, carried from frame to frame
//! of the environment sequence.
//!
//! ## Target
//! For a shading point with `f_r cos θ` (RGB, 0 below either horizon) and environment frame
//! `t`, the unnormalised target is
//!
//! ```text
//! γ_t(ω) = lum( f_r(ω → wo) cos θ · L_t(ω) ) · [V(ω)],      π_t = γ_t / Z_t,  Z_t = ∫ γ_t dω
//! ```
//!
//! with the visibility factor only in the visibility-aware mode ([`PfOptions::visibility_aware`]).
//! Because scene and camera are static, `V` of a particle never changes: it is cached per
//! particle and traced only for new or moved particles, in both modes.
//!
//! ## One frame
//! * Frame 0 (and a point whose particles and births have all lost their weight): bidirectional
//!   importance resampling — `M = candidates` directions from the even mixture
//!   `q = ½ p_env + ½ p_brdf`, weights `γ/q`, `N` of them kept by systematic resampling;
//!   `Ẑ_0 = Σ (γ/q) / M` (times the visible fraction of the kept ones in the visibility-aware
//!   mode, which is BIR's unbiased estimate).
//! * Every later frame:
//!   1. *Reweighting.* At each particle `x_i`, before it moves, the incremental weight
//!      `w_i = γ_t(x_i) / γ_{t−1}(x_i)` (the SMC-sampler weight of an MCMC move with its reversal
//!      as backward kernel), capped: `W_i ∝ W_i min(w_i, 1)`. The particles then represent the
//!      part of the target that persists, `min(γ_t, γ_{t−1})`.
//!   2. *Births.* `⌈max(b, φ_{t−1}) N⌉` fresh directions `y_j` ([`PfOptions::birth_fraction`]
//!      `b`, and `φ_{t−1} = D_{t−1}/Ẑ_{t−1}` the share of last frame's mass that was new, so
//!      that a light moving faster than the particles gets up to `N` births), half from
//!      `p_env`, half from `p_brdf`, weighted by the balance heuristic for the part that
//!      appeared, `(γ_t − γ_{t−1})⁺(y_j) / (n_e p_env(y_j) + n_b p_brdf(y_j))`. Particles
//!      (their weights scaled to their mass `A_t`, below) and births together are properly
//!      weighted for `γ_t` = persisting + appearing part. Without births the particles miss new
//!      light until a move finds it — a bias, not an `O(1/N)` one, that the tests show (a sun
//!      moving across texels leaves the particle cloud behind it and drifts the estimate).
//!   3. *Resampling* ([`ResamplingScheme`]) of `N` offspring from particles ∪ births when births
//!      carry mass or `ESS = (Σ u)² / Σ u² < τ N`.
//!   4. *Moves.* `K` Metropolis-Hastings moves ([`kernel`]) per particle, each with a kernel
//!      drawn from the mixture [`KernelMix`]: a random walk on the sphere (uniform cap, its width
//!      adapted per point towards the target acceptance rate from the previous frames) and
//!      independent proposals from the frame's environment distribution and from the BRDF.
//!      The kernel of the particle at position `i` is stratum `σ(i)` of `[0, 1)` under a uniform
//!      random permutation `σ`: independent of the particle's state (a position-dependent
//!      choice would correlate with the state through the order resampling leaves, and that
//!      breaks the mixture's invariance), while the number of independent proposals is fixed.
//!   5. *Estimate* of each colour channel `c`:
//!
//! ```text
//! L_c ≈ Ẑ_t · Σ_i W_i · (f_c L_c cos θ)(x_i) / γ̃_t(x_i) · V(x_i)
//! ```
//!
//! where `γ̃` is the unshadowed luminance target; in the visibility-aware mode `V(x_i) = 1` for
//! every particle of positive weight and `Ẑ_t` includes visibility.
//!
//! ## The normalising constant
//! `Z_t` is not the SMC ratio chain `Ẑ_{t−1} Σ W w`: with a small sun moving across particles,
//! the mass appearing at the sun's leading edge lies where `π_{t−1}` has (almost) no particles,
//! so the chained ratio is low nearly every frame and drifts, and it never sees a light that
//! switches on away from the particles. Nor is it an independent per-frame estimate alone, which
//! would throw away the temporal coherence. `Z_t` is split like the target,
//!
//! ```text
//! Z_t = ∫ min(γ_t, γ_{t−1}) dω + ∫ (γ_t − γ_{t−1})⁺ dω,
//! ```
//!
//! and each part is estimated where it is easy:
//! * `A_t = Ẑ_{t−1} · Σ_i W_i min(w_i, 1)` carries the persisting mass with the particles (the
//!   integrand is bounded by 1, so a sun that leaves the particles costs no variance spike);
//! * the births and the independent proposals of the moves, `y_j` drawn with fixed counts `n_e`
//!   from `p_env` and `n_b` from `p_brdf`, give by the balance heuristic the unbiased estimates
//!   `B_t = Σ_j min(γ_t, γ_{t−1})(y_j) / (n_e p_env(y_j) + n_b p_brdf(y_j))` of the persisting
//!   mass and `D_t = Σ_j (γ_t − γ_{t−1})⁺(y_j) / (…)` of the appearing mass (a light switching on
//!   counts in the very frame it appears, without shadow rays in the non-aware mode);
//! * `Ẑ_t = (1 − β_t) A_t + β_t B_t + D_t`, with `β_t` the gain of a scalar Kalman filter (a
//!   local-level model) whose process noise is the estimated variance of `Σ W min(w, 1)` and
//!   whose measurement noise is a running average, over past frames only, of the variance of
//!   `B`. In a static environment `w ≡ 1`, so `Ẑ_t` becomes the running mean of every
//!   independent estimate so far; when the environment moves, the gain rises with the weight
//!   degeneracy.
//!
//! In the visibility-aware mode the same split holds with `γ V`: the particles carry `V = 1`, the
//! births are traced, and each independent proposal's `V(y_j)` enters `B` and `D` through its
//! shadow ray, traced with probability `P ≥ trace_floor` and weighted by `1/P` (Russian
//! roulette; with the default floor 1 every one is traced), see [`kernel`].
//!
//! **Consistency.** `B_t` and `D_t` are unbiased for any counts; `A_t` and the particle mean
//! are self-normalised importance-sampling estimates over a particle system that is properly
//! weighted for `π_t` (BIR; capped reweighting plus births; unbiased resampling; `π_t`-invariant
//! moves each preserve proper weighting), so they converge as `N → ∞` with an `O(1/N)` bias.
//! `β_t` depends on past frames only, so given the past `Ẑ_t` is a convex combination of two
//! estimates of the persisting mass plus an unbiased estimate of the new mass; by induction
//! `Ẑ_t → Z_t`. The weighted particle mean converges to `E_π[f_c L_c cos V / γ̃] = I_c / Z_t`,
//! hence `L_c → I_c`.
//!
//! ## Work per point and frame
//! `N` radiance lookups (reweighting, batched per chunk of points so that their cache misses
//! overlap), `⌈b N⌉` births, `N K` proposals, and shadow rays only for particles that moved
//! (non-aware: typically `≈ N/2`) or for births, independent proposals and random-walk proposals
//! that pass the unshadowed acceptance test (aware: about `N` with the defaults).
//! [`ParticleFilter::last_stats`] reports the actual counts, acceptance rates, resampling
//! frequency, ESS and the Kalman gain.
//!
//! Random numbers come from [`super::stream`] keyed by (seed, sequence index, point, sample) with
//! disjoint sample ranges for BIR candidates, births, move rounds, the kernel choice and
//! resampling, so images do not depend on thread scheduling.
//!
//! ## References
//! - A. Ghosh, A. Doucet, W. Heidrich, "Sequential Sampling for Dynamic Environment Map
//!   Illumination", EGSR 2006.
//! - P. Del Moral, A. Doucet, A. Jasra, "Sequential Monte Carlo samplers", JRSS-B 68(3), 2006.
//! - D. Burke, A. Ghosh, W. Heidrich, "Bidirectional Importance Sampling for Direct
//!   Illumination", EGSR 2005 (the initialisation).
//! - E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//!   SIGGRAPH 1995 (balance heuristic of the independent terms).
//! - R. E. Kalman, "A new approach to linear filtering and prediction problems", 1960 (the gain).

#[path = "pf/kernel.rs"]
pub mod kernel;
#[path = "pf/resample.rs"]
pub mod resample;

pub use kernel::{MoveKind, Particle, Visibility};
pub use resample::ResamplingScheme;

use super::{
    Estimator, EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoint, ShadingPoints,
    SurfacePoint, stream, visible,
};
use crate::brdf::Brdf;
use crate::frame::{EnvFrame, Frame, luminance};
use crate::sampling::rng::SampleStream;
use crate::scene::bvh::Bvh;
use glam::Vec3;
use kernel::{MoveContext, MoveRecord, Texels, f_cos, mh_move};
use rayon::prelude::*;

/// The probabilities with which a move uses each Metropolis-Hastings kernel. Negative values
/// count as 0; the three are normalised by their sum (all zero: random walk only).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KernelMix {
    /// The random walk on the sphere (default 0.5).
    pub random_walk: f32,
    /// Independent proposals from the environment distribution (default 0.25).
    pub environment: f32,
    /// Independent proposals from the BRDF (default 0.25).
    pub brdf: f32,
}

impl Default for KernelMix {
    fn default() -> Self {
        KernelMix {
            random_walk: 0.5,
            environment: 0.25,
            brdf: 0.25,
        }
    }
}

impl KernelMix {
    /// The normalised probabilities, in the order of [`MoveKind::ALL`].
    pub fn probabilities(&self) -> [f32; 3] {
        let clean = |x: f32| if x > 0.0 && x.is_finite() { x } else { 0.0 };
        let p = [
            clean(self.random_walk),
            clean(self.environment),
            clean(self.brdf),
        ];
        let sum: f32 = p.iter().sum();
        if sum > 0.0 {
            p.map(|x| x / sum)
        } else {
            [1.0, 0.0, 0.0]
        }
    }
}

/// The particle filter's options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PfOptions {
    /// Target `π_t · V` (visibility cached per particle) instead of the unshadowed `π_t`
    /// (default false).
    pub visibility_aware: bool,
    /// Resample when `ESS < τ N`; `τ` in `[0, 1]` (default 0.5).
    pub ess_threshold: f32,
    /// The resampling scheme (default systematic).
    pub resampling: ResamplingScheme,
    /// Metropolis-Hastings moves per particle per frame, `K` (default 1, at most 64).
    pub moves: u32,
    /// The probabilities of the move kernels.
    pub kernel: KernelMix,
    /// The random walk's acceptance rate that its width adapts towards (default 0.4, clamped
    /// into `[0.05, 0.95]`).
    pub target_acceptance: f32,
    /// Visibility-aware mode: the least probability of tracing an independent proposal's shadow
    /// ray (default 1: every one is traced, about `N` rays per point and frame in all with
    /// the default mix; lower values save rays at the cost of Russian-roulette variance in
    /// `Ẑ`; clamped into `[0.01, 1]`; see [`kernel`]).
    pub trace_floor: f32,
    /// Births per particle per frame: at least `⌈fraction · N⌉` fresh directions (more, up to
    /// `N`, where much of the last frame's mass was new), half from the environment and half
    /// from the BRDF, that carry the mass appearing since the last frame into the particle
    /// system (default 0.375, clamped into `[0, 4]`; 0 disables births, which
    /// leaves new light to the independent moves alone and biases the filter after abrupt
    /// changes).
    pub birth_fraction: f32,
}

impl Default for PfOptions {
    fn default() -> Self {
        PfOptions {
            visibility_aware: false,
            ess_threshold: 0.5,
            resampling: ResamplingScheme::Systematic,
            moves: 1,
            kernel: KernelMix::default(),
            target_acceptance: 0.4,
            trace_floor: 1.0,
            birth_fraction: 0.375,
        }
    }
}

/// What the filter did in the last rendered frame, summed over surface points.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PfStats {
    /// Surface points processed.
    pub surface_points: u64,
    /// Shadow rays traced.
    pub shadow_rays: u64,
    /// Points (re)initialised by BIR: all of them on the first frame, later only those whose
    /// particles had all lost their weight.
    pub initialised_points: u64,
    /// Points that resampled after reweighting.
    pub resampled_points: u64,
    /// Proposals per kernel, in the order of [`MoveKind::ALL`].
    pub proposals: [u64; 3],
    /// Accepted proposals per kernel.
    pub accepted: [u64; 3],
    /// Mean `ESS / N` after reweighting, over the reweighted points.
    pub mean_ess_fraction: f64,
    /// Mean Kalman gain `β` given to the independent estimate, over the reweighted points.
    pub mean_gain: f64,
    /// Mean random-walk half-angle in degrees after adaptation, over surface points.
    pub mean_walk_deg: f64,
}

impl PfStats {
    /// The acceptance rate of `kind`'s proposals (0 when there were none).
    pub fn acceptance(&self, kind: MoveKind) -> f64 {
        let i = kind.index();
        if self.proposals[i] == 0 {
            0.0
        } else {
            self.accepted[i] as f64 / self.proposals[i] as f64
        }
    }

    /// Shadow rays per surface point.
    pub fn rays_per_point(&self) -> f64 {
        self.shadow_rays as f64 / self.surface_points.max(1) as f64
    }
}

/// Integer accumulators of [`PfStats`] (fixed point, so sums do not depend on the order in
/// which threads combine them).
#[derive(Clone, Copy, Debug, Default)]
struct Counters {
    render: RenderStats,
    initialised: u64,
    resampled: u64,
    reweighted: u64,
    proposals: [u64; 3],
    accepted: [u64; 3],
    ess_micro: u64,
    gain_micro: u64,
    walk_millideg: u64,
}

impl Counters {
    fn add(mut self, o: Counters) -> Counters {
        self.render += o.render;
        self.initialised += o.initialised;
        self.resampled += o.resampled;
        self.reweighted += o.reweighted;
        for k in 0..3 {
            self.proposals[k] += o.proposals[k];
            self.accepted[k] += o.accepted[k];
        }
        self.ess_micro += o.ess_micro;
        self.gain_micro += o.gain_micro;
        self.walk_millideg += o.walk_millideg;
        self
    }

    fn stats(&self) -> PfStats {
        let reweighted = self.reweighted.max(1) as f64;
        PfStats {
            surface_points: self.render.surface_points,
            shadow_rays: self.render.shadow_rays,
            initialised_points: self.initialised,
            resampled_points: self.resampled,
            proposals: self.proposals,
            accepted: self.accepted,
            mean_ess_fraction: self.ess_micro as f64 * 1e-6 / reweighted,
            mean_gain: self.gain_micro as f64 * 1e-6 / reweighted,
            mean_walk_deg: self.walk_millideg as f64 * 1e-3
                / self.render.surface_points.max(1) as f64,
        }
    }
}

/// The filter's state of one shading point besides its particles.
#[derive(Clone, Copy, Debug, Default)]
struct PointState {
    /// `Ẑ_t`.
    z: f32,
    /// The estimated relative variance of `Ẑ_t`.
    z_rel_var: f32,
    /// Running average of the relative variance of the independent estimate `B`.
    independent_rel_var: f32,
    /// The random walk's cap half-angle, radians.
    walk_angle: f32,
    /// The share `D / Ẑ` of the last frame's mass that had appeared since the frame before.
    appearing_share: f32,
}

/// A BIR candidate of the initialisation.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    wi: Vec3,
    texel: u32,
    f_cos: Vec3,
    unshadowed: Vec3,
    target: f32,
}

/// An independently drawn direction with the values its terms need.
#[derive(Clone, Copy, Debug)]
struct Drawn {
    wi: Vec3,
    texel: u32,
    f_cos: Vec3,
    radiance: Vec3,
    pdf_env: f32,
    pdf_brdf: f32,
}

/// An independent proposal's term of `Ẑ`, waiting for its previous-frame radiance (gathered
/// after all moves of the point, so that the memory accesses overlap).
#[derive(Clone, Copy, Debug)]
struct PendingTerm {
    wi: Vec3,
    texel: u32,
    f_cos: Vec3,
    /// `γ_t` at the proposal.
    now: f32,
    /// `V / (n_e p_env + n_b p_brdf)`.
    scale: f32,
    /// 0 for the environment kernel, 1 for the BRDF kernel.
    kernel: u8,
}

/// Per-worker scratch space.
#[derive(Default)]
struct Scratch {
    candidates: Vec<Candidate>,
    weights: Vec<f32>,
    ancestors: Vec<u32>,
    copy: Vec<Particle>,
    kinds: Vec<MoveKind>,
    pending: Vec<PendingTerm>,
    births: Vec<Particle>,
}

/// Relative variances are capped here (an unknown or useless estimate).
const REL_VAR_MAX: f32 = 1.0e6;
/// Weight of the newest frame in the running average of the independent estimate's variance.
const VARIANCE_AVERAGING: f32 = 0.2;
/// Factor on the i.i.d. variance of `Σ W min(w, 1)`, for the correlation of resampled copies.
const TRANSPORT_INFLATION: f32 = 2.0;
/// The random walk's half-angle bounds and the least initial width, radians.
const WALK_MIN: f32 = 0.01 * std::f32::consts::PI / 180.0;
const WALK_MAX: f32 = 90.0 * std::f32::consts::PI / 180.0;
const WALK_INITIAL_MIN: f32 = 0.5 * std::f32::consts::PI / 180.0;
/// Step of the width adaptation: `θ ← θ exp(rate · (acceptance − target))`.
const WALK_ADAPTATION: f32 = 1.0;
/// The most moves per particle per frame.
const MAX_MOVES: u32 = 64;
/// Points per parallel task.
const CHUNK: usize = 32;
/// Sample indices of the random streams: BIR candidates use `0..M`, move rounds
/// `SAMPLE_MOVES + i`, and the single-use streams the top of the range.
const SAMPLE_MOVES: u32 = 1 << 30;
const SAMPLE_FRESH: u32 = 1 << 31;
const SAMPLE_INIT_RESAMPLE: u32 = u32::MAX;
const SAMPLE_RESAMPLE: u32 = u32::MAX - 1;
const SAMPLE_COMPONENTS: u32 = u32::MAX - 2;

/// The options with every field clamped into its documented range.
fn sanitised(o: PfOptions) -> PfOptions {
    let unit = |x: f32, lo: f32, hi: f32, default: f32| {
        if x.is_finite() {
            x.clamp(lo, hi)
        } else {
            default
        }
    };
    PfOptions {
        ess_threshold: unit(o.ess_threshold, 0.0, 1.0, 0.5),
        moves: o.moves.min(MAX_MOVES),
        target_acceptance: unit(o.target_acceptance, 0.05, 0.95, 0.4),
        trace_floor: unit(o.trace_floor, 0.01, 1.0, 1.0),
        birth_fraction: unit(o.birth_fraction, 0.0, 4.0, 0.375),
        ..o
    }
}

/// The particle filter estimator (`--method pf`).
#[derive(Debug)]
pub struct ParticleFilter {
    config: EstimatorConfig,
    options: PfOptions,
    /// `N` particles per shading point, point-major.
    particles: Vec<Particle>,
    states: Vec<PointState>,
    /// The last frame's estimate per shading point (0 for background points).
    radiance: Vec<Vec3>,
    /// A copy of the previous environment frame (for `γ_{t−1}` at new proposals).
    previous_env: Option<EnvFrame>,
    last_sequence_index: Option<u32>,
    last_stats: PfStats,
}

impl ParticleFilter {
    /// A filter with `config.spp` particles per point and `config.candidates` BIR candidates at
    /// initialisation, with the default [`PfOptions`].
    pub fn new(config: EstimatorConfig) -> Self {
        Self::with_options(config, PfOptions::default())
    }

    /// A filter with the given options (clamped into their documented ranges).
    pub fn with_options(config: EstimatorConfig, options: PfOptions) -> Self {
        ParticleFilter {
            config,
            options: sanitised(options),
            particles: Vec::new(),
            states: Vec::new(),
            radiance: Vec::new(),
            previous_env: None,
            last_sequence_index: None,
            last_stats: PfStats::default(),
        }
    }

    /// The options in use.
    pub fn options(&self) -> &PfOptions {
        &self.options
    }

    /// What the last rendered frame cost and did.
    pub fn last_stats(&self) -> PfStats {
        self.last_stats
    }

    /// The current particles of point `point` (empty before the first frame).
    pub fn particles(&self, point: usize) -> &[Particle] {
        let n = self.config.spp as usize;
        self.particles
            .get(point * n..(point + 1) * n)
            .unwrap_or(&[])
    }

    /// The current normalising-constant estimate `Ẑ_t` of point `point` (0 before the first
    /// frame).
    pub fn normalising_constant(&self, point: usize) -> f32 {
        self.states.get(point).map_or(0.0, |s| s.z)
    }

    /// Advances the filter by one frame at an explicit list of surface points (state kept per
    /// list position, like the shading points of [`Estimator::render`]) and returns each
    /// point's estimate.
    pub fn render_surface_points(
        &mut self,
        points: &[SurfacePoint],
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (Vec<Vec3>, RenderStats) {
        let stats = self.step(points, bvh, input);
        (self.radiance.clone(), stats)
    }

    /// Advances every point by one frame, leaving the estimates in `self.radiance`.
    fn step<P: AsSurface>(
        &mut self,
        points: &[P],
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> RenderStats {
        let n = self.config.spp as usize;
        let fresh = self.states.len() != points.len()
            || self.particles.len() != points.len() * n
            || self.previous_env.is_none()
            || self
                .last_sequence_index
                .is_none_or(|last| input.sequence_index <= last);
        if fresh {
            self.states.clear();
            self.states.resize(points.len(), PointState::default());
            self.particles.clear();
            self.particles.resize(
                points.len() * n,
                Particle {
                    wi: Vec3::Y,
                    f_cos: Vec3::ZERO,
                    unshadowed: Vec3::ZERO,
                    target: 0.0,
                    log_weight: f32::NEG_INFINITY,
                    texel: 0,
                    visibility: Visibility::Blocked,
                },
            );
        }
        self.radiance.clear();
        self.radiance.resize(points.len(), Vec3::ZERO);
        let counters = if n == 0 {
            // No particles: no light samples; surfaces stay black like the other methods at 0 spp.
            let surface_points = points.iter().filter(|p| p.surface().is_some()).count() as u64;
            Counters {
                render: RenderStats {
                    surface_points,
                    ..RenderStats::default()
                },
                ..Counters::default()
            }
        } else {
            let texels = Texels::new(input);
            let previous_env = if fresh {
                None
            } else {
                self.previous_env.as_ref()
            };
            let same_size =
                previous_env.is_some_and(|prev| (prev.width(), prev.height()) == texels.size());
            let ctx = FrameContext {
                config: &self.config,
                options: &self.options,
                input,
                texels,
                bvh,
                previous_env,
                same_size,
                probabilities: self.options.kernel.probabilities(),
            };
            points
                .par_chunks(CHUNK)
                .zip(self.particles.par_chunks_mut(CHUNK * n))
                .zip(self.states.par_chunks_mut(CHUNK))
                .zip(self.radiance.par_chunks_mut(CHUNK))
                .enumerate()
                .map_init(
                    Scratch::default,
                    |scratch, (c, (((pts, parts), states), out))| {
                        let mut acc = Counters::default();
                        if ctx.previous_env.is_some() {
                            ctx.load_radiance(pts, parts, n);
                        }
                        for (k, p) in pts.iter().enumerate() {
                            let Some(s) = p.surface() else {
                                continue;
                            };
                            let index = (c * CHUNK + k) as u32;
                            out[k] = ctx.step_point(
                                s,
                                index,
                                &mut parts[k * n..(k + 1) * n],
                                &mut states[k],
                                scratch,
                                &mut acc,
                            );
                        }
                        acc
                    },
                )
                .reduce(Counters::default, Counters::add)
        };
        self.last_stats = counters.stats();
        self.last_sequence_index = Some(input.sequence_index);
        match &mut self.previous_env {
            Some(prev)
                if (prev.width(), prev.height()) == (input.env.width(), input.env.height()) =>
            {
                prev.texels_mut().copy_from_slice(input.env.texels());
                prev.index = input.env.index;
                prev.time = input.env.time;
            }
            _ => self.previous_env = Some(input.env.clone()),
        }
        counters.render
    }
}

impl Estimator for ParticleFilter {
    fn name(&self) -> &'static str {
        Method::ParticleFilter.name()
    }

    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (Frame, RenderStats) {
        let stats = self.step(points.points(), bvh, input);
        let (w, h, pp) = (
            points.width() as usize,
            points.height() as usize,
            points.per_pixel() as usize,
        );
        let mut frame = Frame::black(input.env.index, input.env.time, w as u32, h as u32);
        if w > 0 {
            let all = points.points();
            let radiance = &self.radiance;
            frame
                .pixels
                .par_chunks_mut(w)
                .enumerate()
                .for_each(|(y, row)| {
                    for (x, out) in row.iter_mut().enumerate() {
                        let first = (y * w + x) * pp;
                        let sum: Vec3 = (first..first + pp)
                            .map(|i| match &all[i] {
                                ShadingPoint::Background(dir) => input.env.radiance(*dir),
                                ShadingPoint::Surface(_) => radiance[i],
                            })
                            .sum();
                        *out = sum / pp as f32;
                    }
                });
        }
        (frame, stats)
    }
}

/// A shading point that may be a surface.
trait AsSurface: Sync {
    fn surface(&self) -> Option<&SurfacePoint>;
}

impl AsSurface for ShadingPoint {
    #[inline]
    fn surface(&self) -> Option<&SurfacePoint> {
        match self {
            ShadingPoint::Surface(s) => Some(s),
            ShadingPoint::Background(_) => None,
        }
    }
}

impl AsSurface for SurfacePoint {
    #[inline]
    fn surface(&self) -> Option<&SurfacePoint> {
        Some(self)
    }
}

/// Everything a point's update reads.
struct FrameContext<'a> {
    config: &'a EstimatorConfig,
    options: &'a PfOptions,
    input: &'a FrameInput<'a>,
    texels: Texels<'a>,
    bvh: &'a Bvh,
    /// The previous frame, `None` when the state is fresh (initialise every point).
    previous_env: Option<&'a EnvFrame>,
    /// Whether the previous frame had this frame's size (particles' texel indices still hold).
    same_size: bool,
    probabilities: [f32; 3],
}

/// Sums of the independent proposals' terms of one kernel (environment or BRDF).
#[derive(Clone, Copy, Debug, Default)]
struct TermSums {
    count: u32,
    persisting: f64,
    persisting2: f64,
    appearing: f64,
    appearing2: f64,
}

impl TermSums {
    /// Adds the terms `min(now, before) · scale` and `(now − before)⁺ · scale`.
    #[inline]
    fn add(&mut self, now: f32, before: f32, scale: f32) {
        let scale = scale as f64;
        let persisting = now.min(before) as f64 * scale;
        let appearing = (now - before).max(0.0) as f64 * scale;
        self.persisting += persisting;
        self.persisting2 += persisting * persisting;
        self.appearing += appearing;
        self.appearing2 += appearing * appearing;
    }

    /// The estimated variance of the sum of `value`s: `n · s²` with the sample variance `s²`
    /// (the second moment when there is a single term).
    fn variance_of_sum(count: u32, sum: f64, sum2: f64) -> f64 {
        match count {
            0 => 0.0,
            1 => sum2,
            n => {
                let n = n as f64;
                ((sum2 - sum * sum / n) / (n - 1.0)).max(0.0) * n
            }
        }
    }
}

impl FrameContext<'_> {
    /// The reweighting's texel lookups for a chunk of points, done first and alone so that
    /// their cache misses overlap: `unshadowed = f cos · L_t` at every particle (its `target`
    /// still holds `γ_{t−1}`).
    fn load_radiance<P: AsSurface>(&self, points: &[P], particles: &mut [Particle], n: usize) {
        let texels = &self.texels;
        for (k, p) in points.iter().enumerate() {
            if p.surface().is_none() {
                continue;
            }
            for x in &mut particles[k * n..(k + 1) * n] {
                if !self.same_size {
                    x.texel = texels.index(x.wi);
                }
                x.unshadowed = x.f_cos * texels.radiance(x.texel);
            }
        }
    }

    /// One frame at one surface point; returns its estimate.
    fn step_point(
        &self,
        p: &SurfacePoint,
        index: u32,
        particles: &mut [Particle],
        state: &mut PointState,
        scratch: &mut Scratch,
        acc: &mut Counters,
    ) -> Vec3 {
        acc.render.surface_points += 1;
        let advanced = match self.previous_env {
            Some(previous) => self.advance(p, index, particles, state, scratch, acc, previous),
            None => false,
        };
        if !advanced {
            self.initialise(p, index, particles, state, scratch, acc);
        }
        acc.walk_millideg += (state.walk_angle.to_degrees() * 1e3) as u64;
        self.estimate(p, particles, state, acc)
    }

    /// Frame-0 initialisation by BIR (see the module documentation).
    fn initialise(
        &self,
        p: &SurfacePoint,
        index: u32,
        particles: &mut [Particle],
        state: &mut PointState,
        scratch: &mut Scratch,
        acc: &mut Counters,
    ) {
        let (config, input) = (self.config, self.input);
        let n = particles.len();
        let m = config.candidates.max(1);
        acc.initialised += 1;
        scratch.candidates.clear();
        scratch.weights.clear();
        let (mut total, mut total2) = (0.0f64, 0.0f64);
        for j in 0..m {
            let mut rng = stream(config, input, index, j);
            let from_env = rng.next_f32() < 0.5;
            let drawn = self.draw(p, from_env, &mut rng);
            acc.render.shading_samples += 1;
            let Some(Drawn {
                wi,
                texel,
                f_cos: f,
                radiance: l,
                pdf_env,
                pdf_brdf,
            }) = drawn
            else {
                continue;
            };
            let q = 0.5 * (pdf_env + pdf_brdf);
            let unshadowed = f * l;
            let target = luminance(unshadowed);
            if !(target > 0.0 && q > 0.0) {
                continue;
            }
            let w = target / q;
            if !w.is_finite() {
                continue;
            }
            total += w as f64;
            total2 += (w as f64) * (w as f64);
            scratch.candidates.push(Candidate {
                wi,
                texel,
                f_cos: f,
                unshadowed,
                target,
            });
            scratch.weights.push(w);
        }
        scratch.ancestors.clear();
        scratch.ancestors.resize(n, 0);
        let mut rng = stream(config, input, index, SAMPLE_INIT_RESAMPLE);
        let has_mass = total > 0.0;
        if !has_mass
            || !resample::resample(
                ResamplingScheme::Systematic,
                &scratch.weights,
                &mut rng,
                &mut scratch.ancestors,
            )
        {
            // No light reaches the point from any candidate: dead particles, Ẑ = 0.
            for x in particles.iter_mut() {
                *x = Particle {
                    wi: p.geometric_normal,
                    f_cos: Vec3::ZERO,
                    unshadowed: Vec3::ZERO,
                    target: 0.0,
                    log_weight: f32::NEG_INFINITY,
                    texel: 0,
                    visibility: Visibility::Blocked,
                };
            }
            *state = PointState {
                z: 0.0,
                z_rel_var: REL_VAR_MAX,
                independent_rel_var: REL_VAR_MAX,
                walk_angle: WALK_INITIAL_MIN,
                appearing_share: 0.0,
            };
            return;
        }
        let mf = m as f64;
        let z = total / mf;
        // Per-candidate relative variance s² of γ/q.
        let s2 = if m > 1 {
            (((total2 / mf - z * z) * mf / (mf - 1.0)).max(0.0) / (z * z)) as f32
        } else {
            1.0
        };
        for (x, &a) in particles.iter_mut().zip(&scratch.ancestors) {
            let c = scratch.candidates[a as usize];
            *x = Particle {
                wi: c.wi,
                f_cos: c.f_cos,
                unshadowed: c.unshadowed,
                target: c.target,
                log_weight: 0.0,
                texel: c.texel,
                visibility: Visibility::Unknown,
            };
        }
        let mut z_rel_var = (s2 / m as f32).min(REL_VAR_MAX);
        let mut z = z as f32;
        if self.options.visibility_aware {
            // BIR's unbiased estimate: Ẑ^V = Ẑ · (1/N) Σ V(y_k); the weights become V.
            let mut visible_count = 0usize;
            for i in 0..n {
                let v = if i > 0 && scratch.ancestors[i] == scratch.ancestors[i - 1] {
                    particles[i - 1].visibility
                } else {
                    acc.render.shadow_rays += 1;
                    Visibility::from_visible(visible(p, self.bvh, particles[i].wi))
                };
                particles[i].visibility = v;
                if v == Visibility::Visible {
                    visible_count += 1;
                } else {
                    particles[i].log_weight = f32::NEG_INFINITY;
                }
            }
            let rho = visible_count as f32 / n as f32;
            z *= rho;
            z_rel_var = if rho > 0.0 {
                (z_rel_var + (1.0 - rho) / (rho * n as f32)).min(REL_VAR_MAX)
            } else {
                REL_VAR_MAX
            };
        }
        let independent = (n as f32
            * self.options.moves as f32
            * (self.probabilities[1] + self.probabilities[2])
            + fresh_count(n, self.options.birth_fraction) as f32)
            .max(1.0);
        *state = PointState {
            z,
            z_rel_var: if z > 0.0 { z_rel_var } else { REL_VAR_MAX },
            independent_rel_var: (s2 / independent).min(REL_VAR_MAX),
            walk_angle: initial_walk_angle(particles),
            appearing_share: 0.0,
        };
    }

    /// Draws one independent direction from the environment distribution (`from_env`) or from
    /// the BRDF; `None` when the BRDF draw fails.
    fn draw(&self, p: &SurfacePoint, from_env: bool, rng: &mut SampleStream) -> Option<Drawn> {
        let texels = &self.texels;
        let u = rng.next_vec2();
        if from_env {
            let s = self.input.distribution.sample(u);
            let f = f_cos(p, s.direction);
            let pdf_brdf = if f == Vec3::ZERO {
                0.0
            } else {
                p.material.pdf(p.wo, p.frame.to_local(s.direction))
            };
            Some(Drawn {
                wi: s.direction,
                texel: texels.index(s.direction),
                f_cos: f,
                radiance: s.radiance,
                pdf_env: s.pdf,
                pdf_brdf,
            })
        } else {
            let s = p.material.sample(p.wo, u, rng.next_f32())?;
            let wi = p.frame.to_world(s.wi);
            let f = if wi.dot(p.geometric_normal) > 0.0 {
                s.f * s.wi.z
            } else {
                Vec3::ZERO
            };
            let texel = texels.index(wi);
            Some(Drawn {
                wi,
                texel,
                f_cos: f,
                radiance: texels.radiance(texel),
                pdf_env: texels.pdf(texel, wi),
                pdf_brdf: s.pdf,
            })
        }
    }

    /// One frame after the first: reweight, add births, resample, move, update `Ẑ`. Returns
    /// false when the particles and the births carry no mass at all, so that the point is
    /// reinitialised.
    #[allow(clippy::too_many_arguments)]
    fn advance(
        &self,
        p: &SurfacePoint,
        index: u32,
        particles: &mut [Particle],
        state: &mut PointState,
        scratch: &mut Scratch,
        acc: &mut Counters,
        previous: &EnvFrame,
    ) -> bool {
        let (config, input, options) = (self.config, self.input, self.options);
        let n = particles.len();
        let aware = options.visibility_aware;
        let max_log = particles
            .iter()
            .map(|x| x.log_weight)
            .fold(f32::NEG_INFINITY, f32::max);
        if max_log == f32::NEG_INFINITY {
            return false;
        }
        let previous_radiance = |texel: u32, wi: Vec3| {
            if self.same_size {
                previous.texels()[texel as usize]
            } else {
                previous.radiance(wi)
            }
        };

        // Capped incremental weights m_i = min(w_i, 1), w_i = γ_t(x_i)/γ_{t−1}(x_i), at the
        // particles before they move: the particles carry the persisting mass min(γ_t, γ_{t−1}).
        // `unshadowed` already holds f cos L_t (`load_radiance`), `target` still γ_{t−1}.
        scratch.weights.clear();
        for x in particles.iter_mut() {
            let before = x.mode_target(aware);
            let v = if aware { x.visibility.factor() } else { 1.0 };
            x.target = luminance(x.unshadowed);
            let now = x.target * v;
            scratch.weights.push(if before > 0.0 {
                (now / before).min(1.0)
            } else {
                0.0
            });
        }
        acc.render.shading_samples += n as u64;
        // With e_i ∝ W_i: a = Σ W_i m_i and its i.i.d. variance Σ W_i² (m_i − a)².
        let (mut sum_e, mut sum_em, mut sum_e2, mut sum_e2m, mut sum_e2mm) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for (x, m) in particles.iter_mut().zip(scratch.weights.iter_mut()) {
            // e_i = exp(log W_i − max) and the new log-weight log(e_i m_i), with exact fast paths
            // for the common e_i = 1 and m_i = 1.
            let relative = x.log_weight - max_log;
            let e = if relative == 0.0 {
                1.0
            } else {
                (relative as f64).exp()
            };
            let mf = *m as f64;
            sum_e += e;
            sum_em += e * mf;
            sum_e2 += e * e;
            sum_e2m += e * e * mf;
            sum_e2mm += e * e * mf * mf;
            let e_new = e * mf;
            *m = e_new as f32;
            x.log_weight = if e_new > 0.0 {
                if mf == 1.0 {
                    relative
                } else {
                    relative + (mf as f32).ln()
                }
            } else {
                f32::NEG_INFINITY
            };
        }
        let a = sum_em / sum_e;
        let var_a = (sum_e2mm - 2.0 * a * sum_e2m + a * a * sum_e2).max(0.0) / (sum_e * sum_e)
            * TRANSPORT_INFLATION as f64;
        let transported = (state.z as f64 * a).max(0.0);
        let var_a_rel = if a > 0.0 {
            (var_a / (a * a)).min(REL_VAR_MAX as f64) as f32
        } else {
            REL_VAR_MAX
        };

        // The kernel of every move: stratum σ(i) of [0, 1) for the particle at position i, with a
        // uniformly random permutation σ (Fisher-Yates) independent of the particles' states, so
        // that each particle's kernel is the mixture while the counts per kernel are fixed.
        let rounds = options.moves as usize;
        scratch.kinds.clear();
        let mut counts = [0u32; 3];
        let mut choice = stream(config, input, index, SAMPLE_COMPONENTS);
        for _ in 0..rounds {
            let o = choice.next_f32();
            let first = scratch.kinds.len();
            for s in 0..n {
                scratch
                    .kinds
                    .push(pick_kind(&self.probabilities, (s as f32 + o) / n as f32));
            }
            for i in (1..n).rev() {
                let j = ((choice.next_f32() * (i + 1) as f32) as usize).min(i);
                scratch.kinds.swap(first + i, first + j);
            }
            for kind in &scratch.kinds[first..] {
                counts[kind.index()] += 1;
            }
        }
        // Births: ⌈b N⌉, more when much of the last frame's mass was new (a fast-moving light),
        // up to N; the count depends on past frames only.
        let fresh = if options.birth_fraction > 0.0 {
            fresh_count(
                n,
                options.birth_fraction.max(state.appearing_share.min(1.0)),
            )
        } else {
            0
        };
        let fresh_env = fresh.div_ceil(2);
        // Balance-heuristic counts: all independent directions of the frame, and the births'.
        let all = (
            (counts[1] + fresh_env) as f32,
            (counts[2] + fresh - fresh_env) as f32,
        );
        let own = (fresh_env as f32, (fresh - fresh_env) as f32);

        // Births: fresh directions that carry the appearing mass (γ_t − γ_{t−1})⁺ into the
        // particle system; their terms also join the independent estimates of Ẑ.
        let mut terms = [TermSums::default(); 2];
        scratch.births.clear();
        let mut birth_total = 0.0f64;
        for j in 0..fresh {
            let from_env = j < fresh_env;
            let kernel = (!from_env) as usize;
            terms[kernel].count += 1;
            let mut rng = stream(config, input, index, SAMPLE_FRESH + j);
            acc.render.shading_samples += 1;
            let Some(c) = self.draw(p, from_env, &mut rng) else {
                continue;
            };
            let mut x = Particle::from_parts(c.wi, c.f_cos, c.radiance, c.texel);
            let lit = x.target > 0.0;
            if !lit {
                continue;
            }
            if aware {
                acc.render.shadow_rays += 1;
                x.visibility = Visibility::from_visible(visible(p, self.bvh, c.wi));
                if x.visibility != Visibility::Visible {
                    continue;
                }
            }
            let before = luminance(c.f_cos * previous_radiance(c.texel, c.wi));
            let denom_all = all.0 * c.pdf_env + all.1 * c.pdf_brdf;
            if denom_all > 0.0 {
                terms[kernel].add(x.target, before, 1.0 / denom_all);
            }
            let denom_own = own.0 * c.pdf_env + own.1 * c.pdf_brdf;
            let appearing = ((x.target - before).max(0.0) / denom_own) as f64;
            if appearing > 0.0 && appearing.is_finite() {
                birth_total += appearing;
                scratch.births.push(x);
                scratch.weights.push(appearing as f32);
            }
        }

        // The union of particles (their weights scaled to total A) and births (total D): resample
        // N from it when births carry mass or the ESS is low.
        let scale = state.z as f64 / sum_e;
        let total = transported + birth_total;
        if !(total > 0.0 && total.is_finite()) {
            return false;
        }
        let mut sum_u2 = 0.0f64;
        for (k, u) in scratch.weights.iter_mut().enumerate() {
            if k < n {
                *u = (*u as f64 * scale) as f32;
            }
            sum_u2 += (*u as f64) * (*u as f64);
        }
        let ess = total * total / sum_u2;
        acc.reweighted += 1;
        acc.ess_micro += ((ess / n as f64).min(1.0) * 1e6) as u64;
        if birth_total > 0.0 || ess < options.ess_threshold as f64 * n as f64 {
            self.resample_union(index, particles, scratch);
            acc.resampled += 1;
        } else {
            // Normalise: Σ_i exp(log W_i) = 1 (the log-weights are relative to their old maximum).
            let log_norm = sum_em.ln() as f32;
            for x in particles.iter_mut() {
                x.log_weight -= log_norm;
            }
        }

        // Metropolis-Hastings moves.
        let move_ctx = MoveContext::new(
            p,
            input,
            self.bvh,
            aware,
            state.walk_angle,
            options.trace_floor,
        );
        scratch.pending.clear();
        let (mut walk_proposed, mut walk_accepted) = (0u32, 0u32);
        for (i, x) in particles.iter_mut().enumerate() {
            if rounds == 0 {
                break;
            }
            let mut rng = stream(config, input, index, SAMPLE_MOVES + i as u32);
            for r in 0..rounds {
                let kind = scratch.kinds[r * n + i];
                let record = mh_move(kind, &move_ctx, x, &mut rng);
                let k = kind.index();
                acc.proposals[k] += 1;
                acc.accepted[k] += record.accepted as u64;
                acc.render.shading_samples += record.proposed as u64;
                acc.render.shadow_rays += record.trace.is_some() as u64;
                if kind == MoveKind::RandomWalk {
                    walk_proposed += 1;
                    walk_accepted += record.accepted as u32;
                } else {
                    terms[k - 1].count += 1;
                    if let Some(t) = pending_term(&record, all.0, all.1, aware) {
                        scratch.pending.push(t);
                    }
                }
            }
        }
        for t in &scratch.pending {
            let before = luminance(t.f_cos * previous_radiance(t.texel, t.wi));
            terms[t.kernel as usize].add(t.now, before, t.scale);
        }

        // The normalising constant: Ẑ_t = (1 − β) A + β B + D (module documentation).
        let independent_count = counts[1] + counts[2] + fresh;
        let persisting: f64 = terms.iter().map(|t| t.persisting).sum();
        let appearing: f64 = terms.iter().map(|t| t.appearing).sum();
        let var_persisting: f64 = terms
            .iter()
            .map(|t| TermSums::variance_of_sum(t.count, t.persisting, t.persisting2))
            .sum();
        let var_appearing: f64 = terms
            .iter()
            .map(|t| TermSums::variance_of_sum(t.count, t.appearing, t.appearing2))
            .sum();
        let predicted_rel_var = (state.z_rel_var + var_a_rel).min(REL_VAR_MAX);
        let r = state.independent_rel_var;
        let gain = if independent_count == 0 {
            0.0
        } else if transported <= 0.0 {
            // Nothing transported (`transported` is never NaN): the independent estimate alone.
            1.0
        } else if predicted_rel_var + r > 0.0 {
            predicted_rel_var / (predicted_rel_var + r)
        } else {
            0.5
        };
        acc.gain_micro += (gain as f64 * 1e6) as u64;
        let g = gain as f64;
        let old = (1.0 - g) * transported + g * persisting;
        let z = old + appearing;
        let old_rel_var =
            ((1.0 - gain) * (1.0 - gain) * predicted_rel_var + gain * gain * r) as f64;
        state.z = z as f32;
        state.appearing_share = if z > 0.0 { (appearing / z) as f32 } else { 0.0 };
        state.z_rel_var = if z > 0.0 {
            ((old_rel_var * old * old + var_appearing) / (z * z)).min(REL_VAR_MAX as f64) as f32
        } else {
            REL_VAR_MAX
        };
        if independent_count > 0 && old > 0.0 {
            let now = (var_persisting / (old * old)).min(REL_VAR_MAX as f64) as f32;
            state.independent_rel_var += VARIANCE_AVERAGING * (now - state.independent_rel_var);
        }

        // Adapt the random walk's width towards the target acceptance rate.
        if walk_proposed > 0 {
            let rate = walk_accepted as f32 / walk_proposed as f32;
            state.walk_angle = (state.walk_angle
                * (WALK_ADAPTATION * (rate - options.target_acceptance)).exp())
            .clamp(WALK_MIN, WALK_MAX);
        }
        true
    }

    /// Resamples `N` offspring from the union of the particles (weights `scratch.weights[..N]`)
    /// and the births (`scratch.births`, weights `scratch.weights[N..]`); every offspring gets
    /// log-weight 0.
    fn resample_union(&self, index: u32, particles: &mut [Particle], scratch: &mut Scratch) {
        let n = particles.len();
        scratch.ancestors.clear();
        scratch.ancestors.resize(n, 0);
        let mut rng = stream(self.config, self.input, index, SAMPLE_RESAMPLE);
        if !resample::resample(
            self.options.resampling,
            &scratch.weights,
            &mut rng,
            &mut scratch.ancestors,
        ) {
            return;
        }
        scratch.copy.clear();
        scratch.copy.extend_from_slice(particles);
        for (x, &a) in particles.iter_mut().zip(&scratch.ancestors) {
            let a = a as usize;
            *x = if a < n {
                scratch.copy[a]
            } else {
                scratch.births[a - n]
            };
            x.log_weight = 0.0;
        }
    }

    /// The estimate `Ẑ Σ W_i (f L cos)(x_i)/γ̃(x_i) V(x_i)`, tracing the visibility of particles
    /// of positive weight that moved (or are new) since their last ray.
    fn estimate(
        &self,
        p: &SurfacePoint,
        particles: &mut [Particle],
        state: &PointState,
        acc: &mut Counters,
    ) -> Vec3 {
        let (mut sum, mut sum_w) = (Vec3::ZERO, 0.0f32);
        for i in 0..particles.len() {
            let w = particles[i].log_weight.exp();
            sum_w += w;
            if !(w > 0.0 && particles[i].target > 0.0) {
                continue;
            }
            if particles[i].visibility == Visibility::Unknown {
                particles[i].visibility = if i > 0
                    && particles[i - 1].wi == particles[i].wi
                    && particles[i - 1].visibility != Visibility::Unknown
                {
                    particles[i - 1].visibility
                } else {
                    acc.render.shadow_rays += 1;
                    Visibility::from_visible(visible(p, self.bvh, particles[i].wi))
                };
            }
            let x = &particles[i];
            if x.visibility == Visibility::Visible {
                sum += x.unshadowed * (w / x.target);
            }
        }
        if sum_w > 0.0 && state.z > 0.0 {
            sum * (state.z / sum_w)
        } else {
            Vec3::ZERO
        }
    }
}

/// An independent proposal's pending terms `min(γ_t, γ_{t−1}) V / (n_e p_e + n_b p_b)` and
/// `(γ_t − γ_{t−1})⁺ V / (…)`, with V the Russian-roulette weight `1{traced, visible}/P` in the
/// visibility-aware mode and 1 otherwise; `None` when both terms are 0.
fn pending_term(record: &MoveRecord, n_env: f32, n_brdf: f32, aware: bool) -> Option<PendingTerm> {
    if !(record.proposed && record.target > 0.0) {
        return None;
    }
    let v = if aware {
        match record.trace {
            Some(t) if t.visible => 1.0 / t.probability,
            _ => return None,
        }
    } else {
        1.0
    };
    let denom = n_env * record.pdf_env + n_brdf * record.pdf_brdf;
    (denom > 0.0).then(|| PendingTerm {
        wi: record.wi,
        texel: record.texel,
        f_cos: record.f_cos,
        now: record.target,
        scale: v / denom,
        kernel: (record.kind != MoveKind::Environment) as u8,
    })
}

/// The number of births per frame for `n` particles: `⌈fraction · n⌉` (0 for a fraction of 0).
fn fresh_count(n: usize, fraction: f32) -> u32 {
    if fraction > 0.0 {
        ((fraction * n as f32).ceil() as u32).max(1)
    } else {
        0
    }
}

/// The kernel for a uniform `u` under the cumulative probabilities of `p`.
#[inline]
fn pick_kind(p: &[f32; 3], u: f32) -> MoveKind {
    if u < p[0] {
        MoveKind::RandomWalk
    } else if u < p[0] + p[1] || p[2] <= 0.0 {
        MoveKind::Environment
    } else {
        MoveKind::Brdf
    }
}

/// The random walk's initial half-angle: the RMS angle of the live particles about their mean
/// direction, clamped into `[0.5°, 90°]`.
fn initial_walk_angle(particles: &[Particle]) -> f32 {
    let live = || {
        particles
            .iter()
            .filter(|x| x.log_weight > f32::NEG_INFINITY)
    };
    let mean = live().fold(Vec3::ZERO, |s, x| s + x.wi);
    let count = live().count();
    if count < 2 || mean.length_squared() < 1e-12 {
        return WALK_INITIAL_MIN.max(0.25 * WALK_MAX);
    }
    let mean = mean.normalize();
    let sum2: f32 = live()
        .map(|x| {
            let angle = 2.0 * (0.5 * (x.wi - mean).length()).min(1.0).asin();
            angle * angle
        })
        .sum();
    (sum2 / count as f32)
        .sqrt()
        .clamp(WALK_INITIAL_MIN, WALK_MAX)
}
