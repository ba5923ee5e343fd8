//! The sequential Monte Carlo particle filter over directions (Ghosh, Doucet & Heidrich 2006):
//! per shading point `N = spp` direction particles with log-weights, carried from frame to frame
//! of the environment sequence.
//!
//! ## Target and estimate
//! For a shading point with `f_r cos θ` (RGB, 0 below either horizon) and environment frame
//! `t`, write `g_c = f_c cos θ L_{t,c}` (channel `c`, unshadowed) and
//!
//! ```text
//! γ_t(ω) = lum(g(ω)),   π_t = γ_t / Z,   Z = ∫ γ_t dω,
//! I_c = ∫ g_c V dω = Z_c − ∫ g_c (1 − V) dω,    Z_c = ∫ g_c dω.
//! ```
//!
//! The particles target the unshadowed `π_t`. The unshadowed integral `Z_c` needs no rays and
//! is estimated apart from the particles, unbiased and per channel ([`normaliser`]); the
//! particles estimate only the light that is blocked, with `h_c = g_c / γ_t`:
//!
//! ```text
//! L̂_c = Ẑ_c − lum(Ẑ) · Σ_i W_i (1 − V(x_i)) h_c(x_i),      Σ_i W_i = 1.
//! ```
//!
//! An unshadowed point carries only the normaliser's (small) error, since no particle is
//! blocked; in the umbra of a sun the particles sit on the sun, whose `h_c` is nearly constant,
//! and the two terms cancel. (Each channel is clamped at 0, which moves the mean only at
//! near-black points where the difference can fall below 0.) Because scene and camera are static, `V` of a particle never
//! changes: it is cached per particle and traced only for new or moved particles.
//!
//! ## The bright texels apart
//! The normaliser already takes a sun apart: its *bright texels* `B` (those holding at least
//! `1/(2 K_e)` of the map's luminance mass) get one direction `ω_k` each, whose term
//! `g_k = f cos θ · L_k Ω_k` is the texel's integral to within the cosine's variation across it.
//! With [`PfOptions::bright_rays`] `R > 0` (the default), in a frame whose bright texels hold at
//! least 10% of the map's luminance mass, they leave the particles' target too:
//!
//! ```text
//! L̂_c = [Ẑ'_c − lum(Ẑ') · Σ_i W_i (1 − V(x_i)) h'_c(x_i)]  +  [G_c − B̂_c],   G = Σ_{k∈B} g_k,
//! B̂_c = (lum(G) / R) · Σ_{s=1..R} (1 − V(ω_{k_s})) g_{k_s,c} / lum(g_{k_s}),
//! ```
//!
//! where `Ẑ'`, `γ'`, `h'` are the normaliser, target and ratio of the map without `B` (its
//! texels read as black, births and environment moves drawn from the rest distribution `p'_e`),
//! and the `R` texels `k_s` are picked with probability `lum(g_k)/lum(G)` by systematic sampling
//! (one uniform per point, common to all frames, so a still sun is probed at the same places).
//! `B̂` is unbiased, and exact wherever the sun is wholly visible or wholly blocked: only the
//! penumbra is left to chance. Without the split, a sun of share `p` of `γ` draws a random number
//! of the `N` particles (binomial, relative spread `√((1 − p)/(p N))`), and in its umbra the
//! blocked estimate carries that spread; with it, every particle serves the sky.
//! The previous frame's target left out the previous frame's bright texels, which is what the
//! reweighting and the births' `γ_{t−1}` use.
//!
//! The blocked part is written as a weighted mean rather than as the ratio
//! `Σ W V h_c / Σ W h_c` of the visible share: over `N` particles drawn from `π_t` the mean is
//! unbiased, while the ratio carries a bias of order `Var(h_c)/N` wherever colour varies across
//! the lobe (measured: about −0.6% on the glossy sphere of `builtin:sphere-plane` under `sunset.exr` at
//! `N = 16`, against −0.3% for the mean with the same particles).
//!
//! ## One frame
//! * Frame 0 (and a point whose particles and births have all lost their weight):
//!   bidirectional importance resampling — `M = candidates` directions from the even mixture
//!   `q = ½ p_env + ½ p_brdf`, weights `γ/q`, `N` of them kept by systematic resampling.
//! * Every later frame:
//!   1. *Reweighting.* At each particle `x_i`, before it moves, the incremental weight
//!      `w_i = γ_t(x_i) / γ_{t−1}(x_i)` (the SMC-sampler weight of an MCMC move with its reversal
//!      as backward kernel), capped: `W_i ∝ W_i min(w_i, 1)`. Scaled to the mass
//!      `A_t = Ẑ_{t−1} Σ_i W_i min(w_i, 1)` (with `Ẑ_{t−1} = lum(Ẑ_c)` of the last frame), the
//!      particles represent the part of the target that persists, `min(γ_t, γ_{t−1})`.
//!   2. *Births.* `⌈max(b, φ_{t−1}, g_t) N⌉` fresh directions `y_j`
//!      ([`PfOptions::birth_fraction`] `b`; `φ_{t−1}` the share of last frame's mass that was
//!      new, so that a light moving faster than the particles gets up to `N` births; and
//!      `g_t = (1 − lum(Ẑ_{t−1}) / lum(Ẑ_t))⁺`, by how much the unshadowed light grew, from this
//!      frame's normaliser, whose random numbers are its own, so that a light switching on gets
//!      them in the frame it appears), from `p_env` (which covers every direction lit now; half
//!      from `p_brdf` by the balance heuristic when the distribution is MIS-compensated and does
//!      not) and, while the bright texels are in the target, half from the bright texels alone
//!      (`p_B ∝ lum(L) Ω` over them: an appearing sun holds most of the appearing mass but may hold
//!      2% of the map's, where a few environment births rarely find it and the noisy `D_t` biased
//!      the glossy sphere by −0.65% under `sunset.exr`); and, when at least 1% of the rest of
//!      the map's mass appeared since the last frame, `⌈n_e / 2⌉` more (at least one, at most
//!      `min(2N, 64)` births in all) from where it appeared ([`normaliser::Appearing`], `p_Δ`
//!      over the rest's blocks ∝ their gain: without it, the share of the appearing mass that
//!      the few environment births found was noisy, and in the self-normalised mixture of
//!      particles and births that under-weighted a new light, +0.5% to +1.2% in its shadow as an
//!      area light switched on). All are weighted for the part that appeared,
//!      `(γ_t − γ_{t−1})⁺(y_j) / (n_e p_env + n_b p_brdf + n_B p_B + n_Δ p_Δ)(y_j)`; their sum
//!      `D_t` is an unbiased estimate of `∫ (γ_t − γ_{t−1})⁺` (`p_env` alone covers it). Particles and births together are weighted
//!      for `γ_t` = persisting + appearing part. Without births the particles miss new light
//!      until a move finds it.
//!   3. *Resampling* ([`ResamplingScheme`]) of `N` offspring from particles ∪ births when births
//!      carry mass or `ESS = (Σ u)² / Σ u² < τ N`.
//!   4. *Moves.* `K` rounds of Metropolis-Hastings moves ([`kernel`]); in each round the share
//!      [`PfOptions::move_fraction`] of the particles moves (the others take the identity
//!      kernel), each with a kernel drawn from the mixture [`KernelMix`]: a random walk on the
//!      sphere (uniform cap, its width
//!      adapted per point towards the target acceptance rate from the previous frames) and
//!      independent proposals from the frame's environment distribution and from the BRDF.
//!      The kernel of the particle at position `i` (or none) is stratum `σ(i)` of `[0, 1)` under
//!      a uniform random permutation `σ`: independent of the particle's state (a
//!      position-dependent choice would correlate with the state through the order resampling
//!      leaves, and that breaks the mixture's invariance), while the number of moves of each
//!      kind is fixed.
//!   5. *Estimate* `L̂_c` as above, tracing the visibility of particles that moved.
//!
//! ## Why the estimate is unbiased
//! `Ẑ_c` is unbiased in every frame (each of its samples is drawn from a density that covers
//! the integrand, and its glossy residual, carried over from the last frame as a control
//! variate, by induction; [`normaliser`]) and its random numbers are independent of the
//! particles', so the expectation of `lum(Ẑ) · Σ W (1 − V) h_c` factors into
//! `Z · E[Σ W (1 − V) h_c]`. (The last frame's `Ẑ`, whose errors this frame's shares through
//! common lattice shifts and the carried residual, shapes the particle distribution — see below
//! — and so reaches the weighted mean only through its `O(1/N)` self-normalisation term.) The
//! weighted mean is taken over a particle system weighted for
//! `π_t` (BIR; capped reweighting plus births; unbiased resampling; `π_t`-invariant moves, which
//! preserve proper weighting exactly), so its bias is that of SMC's self-normalisation, `O(1/N)`,
//! and it vanishes where `V` is constant over the support of `π_t`. Nothing of the estimate's
//! *scale* is chained from frame to frame: the previous `Ẑ` only sets the relative mass of
//! particles and births, which shapes the particle distribution, not the scale of `L̂`, so no
//! error accumulates over frames (the chained SMC ratio `Ẑ_{t−1} Σ W w`, and any blend of it with
//! fresh estimates by a gain computed from the current frame's weights, drifts by several percent
//! behind a moving sun). `tests/pf_bias.rs` measures the bias on real HDRIs, spinning and with the
//! sun switched on and off, and states the smallest bias it detects.
//!
//! ## Work per point and frame
//! `N` radiance lookups (reweighting, batched per chunk of points so that their cache misses
//! overlap), `⌈b N⌉` births (environment samples), `⌈f N⌉ K` proposals for the move fraction
//! `f`, the normaliser (one multiply-add per shared direction and channel, shared across a run
//! of points with the same normals, plus the residual's samples — two radiance lookups each
//! when the last frame's residual is carried — and one BRDF evaluation per bright texel at
//! glossy points), and shadow rays only for particles that moved or are new
//! (about `f N / 2` with the defaults), plus `R` rays towards the bright texels when they are
//! apart. Per frame, not per point: the normaliser's shared set (one pass over the map, its
//! distribution rebuilt), the map's change since the last frame (one pass over both) and a copy
//! of the frame.
//! [`ParticleFilter::last_stats`] reports the actual counts, acceptance rates, resampling
//! frequency and ESS.
//!
//! Random numbers come from [`super::sample_rng`] keyed by (seed, position, point, sample) with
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
//!   SIGGRAPH 1995 (balance heuristic of the births and the normaliser).
//! - W. G. Cochran, "Sampling Techniques", 3rd ed., Wiley 1977, ch. 6 (the bias of ratio
//!   estimators, which the difference form avoids).

pub mod kernel;
pub mod normaliser;
pub mod resample;

pub use kernel::{MoveKind, Particle, Visibility};
pub use normaliser::NormaliserOptions;
pub use resample::ResamplingScheme;

use super::{
    Estimator, EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoint, ShadingPoints,
    SurfacePoint, image_of_estimates, sample_rng, visible,
};
use crate::brdf::Brdf;
use crate::frame::{EnvFrame, RenderedFrame, luminance};
use crate::sampling::env::BATCH;
use crate::sampling::rng::SampleRng;
use crate::scene::bvh::Bvh;
use glam::{Vec2, Vec3};
use kernel::{MoveContext, Texels, brdf_sample_f_cos, f_cos, mh_move};
use normaliser::{Appearing, Carry, CosineCache, FrameNormaliser, SharedDirections};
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
    /// Resample when `ESS < τ N`; `τ` in `[0, 1]` (default 0.5).
    pub ess_threshold: f32,
    /// The resampling scheme (default systematic).
    pub resampling: ResamplingScheme,
    /// Rounds of Metropolis-Hastings moves per frame, `K` (default 1, at most 64).
    pub moves: u32,
    /// The share of the particles that move in each round (default 0.1, clamped into `[0, 1]`;
    /// the others stay, which the identity kernel, invariant for any target, allows). Moving
    /// fewer saves their proposals and the shadow rays of the moved ones, and keeps more of
    /// each frame's estimate the same as the last one's (less flicker), at the price of slower
    /// mixing.
    pub move_fraction: f32,
    /// The probabilities of the move kernels.
    pub kernel: KernelMix,
    /// The random walk's acceptance rate that its width adapts towards (default 0.4, clamped
    /// into `[0.05, 0.95]`).
    pub target_acceptance: f32,
    /// Births per particle per frame: at least `⌈fraction · N⌉` fresh directions (more, up to
    /// `N`, where much of the last frame's mass was new) from the environment, that carry the
    /// mass appearing since the last frame into the particle system (default 0.125, clamped into
    /// `[0, 4]`; 0 disables births, which leaves new light to the independent moves alone). A
    /// birth costs one environment sample and no ray unless resampling keeps it. Fewer births
    /// make the appearing mass `D` a noisier ratio against the particles' mass, which biases the
    /// particle distribution behind a fast sun (`tests/pf_bias.rs`, a real HDRI at 90°/s:
    /// about −0.1% at 0.375, within ±0.07% at 1; and −0.2% to −0.5% on glossy points when half
    /// the births came from the BRDF).
    pub birth_fraction: f32,
    /// The sample counts of the unshadowed normaliser `Ẑ_c` ([`normaliser`]).
    pub normaliser: NormaliserOptions,
    /// Shadow rays per point and frame towards the bright texels (a sun) that the normaliser
    /// takes apart, which then leave the particles' target (default 1, at most 64; 0 keeps the
    /// bright texels in the particles' target). See "The bright texels apart" in the module
    /// documentation.
    pub bright_rays: u32,
}

impl PfOptions {
    /// The most shadow rays towards the bright texels per point and frame.
    pub const MAX_BRIGHT_RAYS: u32 = 64;
}

impl Default for PfOptions {
    fn default() -> Self {
        PfOptions {
            ess_threshold: 0.5,
            resampling: ResamplingScheme::Systematic,
            moves: 1,
            move_fraction: 0.1,
            kernel: KernelMix::default(),
            target_acceptance: 0.4,
            birth_fraction: 0.125,
            normaliser: NormaliserOptions::default(),
            bright_rays: 1,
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
            mean_walk_deg: self.walk_millideg as f64 * 1e-3
                / self.render.surface_points.max(1) as f64,
        }
    }
}

/// The filter's state of one shading point besides its particles.
#[derive(Clone, Copy, Debug, Default)]
struct PointState {
    /// `lum(Ẑ_c)` of the last frame: the mass the particles stand for before reweighting.
    z: f32,
    /// The random walk's cap half-angle, radians.
    walk_angle: f32,
    /// The share `D / (A + D)` of the last frame's mass that had appeared since the frame before.
    appearing_share: f32,
    /// The normaliser's residual over the rest of the map in the last frame, `R̂_{t−1}`.
    residual: Vec3,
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

/// Per-worker scratch space.
#[derive(Default)]
struct Scratch {
    candidates: Vec<Candidate>,
    weights: Vec<f32>,
    ancestors: Vec<u32>,
    copy: Vec<Particle>,
    kinds: Vec<Option<MoveKind>>,
    births: Vec<Particle>,
    cache: CosineCache,
    /// The bright texels' directions and terms at the current point.
    bright: Vec<(Vec3, Vec3)>,
}

/// The random walk's half-angle bounds and the least initial width, radians.
const WALK_MIN: f32 = 0.01 * std::f32::consts::PI / 180.0;
const WALK_MAX: f32 = 90.0 * std::f32::consts::PI / 180.0;
const WALK_INITIAL_MIN: f32 = 0.5 * std::f32::consts::PI / 180.0;
/// Step of the width adaptation: `θ ← θ exp(rate · (acceptance − target))`.
const WALK_ADAPTATION: f32 = 1.0;
/// The most moves per particle per frame.
const MAX_MOVES: u32 = 64;
/// The least share of the map's luminance mass in its bright texels for the particle filter to
/// take them apart: below it, one shadow ray per point buys less than the particles it costs
/// (`sunset.exr`, whose sun holds 2% of the mass).
pub(crate) const SPLIT_MIN_SHARE: f32 = 0.1;

/// The most births a point makes in one frame (the GPU kernel's bound, `MAX_N` in
/// `shaders/pf.wgsl`).
pub const MAX_BIRTHS: usize = 64;

/// The `frame` key of the bright texels' selection: outside any frame position, so that a
/// point picks the same place on a still sun in every frame (common random numbers).
const CRN_FRAME: u32 = u32::MAX;
/// Points per parallel task.
const CHUNK: usize = 32;
/// Sample indices of the random streams: BIR candidates use `0..M`, move rounds
/// `SAMPLE_MOVES + i`, and the single-use streams the top of the range.
const SAMPLE_MOVES: u32 = 1 << 30;
const SAMPLE_FRESH: u32 = 1 << 31;
const SAMPLE_INIT_RESAMPLE: u32 = u32::MAX;
const SAMPLE_RESAMPLE: u32 = u32::MAX - 1;
const SAMPLE_COMPONENTS: u32 = u32::MAX - 2;
const SAMPLE_BRIGHT: u32 = u32::MAX - 3;

/// The options with every field clamped into its documented range.
pub(crate) fn sanitised(o: PfOptions) -> PfOptions {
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
        move_fraction: unit(o.move_fraction, 0.0, 1.0, 0.1),
        target_acceptance: unit(o.target_acceptance, 0.05, 0.95, 0.4),
        birth_fraction: unit(o.birth_fraction, 0.0, 4.0, 0.125),
        normaliser: o.normaliser.sanitised(),
        bright_rays: o.bright_rays.min(PfOptions::MAX_BRIGHT_RAYS),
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
    /// The normaliser's tables of this frame and the last.
    tables: FrameTables,
    /// Whether every frame starts afresh from BIR (`pf-fresh`, the ablation of carrying the
    /// particles); the normaliser still carries its residual.
    redraw: bool,
    last_position: Option<u32>,
    last_stats: PfStats,
}

impl ParticleFilter {
    /// A filter with `config.spp` particles per point, `config.candidates` BIR candidates at
    /// initialisation and the options `config.pf` (clamped into their documented ranges).
    pub fn new(config: EstimatorConfig) -> Self {
        ParticleFilter {
            config,
            options: sanitised(config.pf),
            particles: Vec::new(),
            states: Vec::new(),
            radiance: Vec::new(),
            tables: FrameTables::default(),
            redraw: false,
            last_position: None,
            last_stats: PfStats::default(),
        }
    }

    /// The ablation of the filter's sequential part (`pf-fresh`): every frame draws each
    /// point's particles afresh by BIR, as the first frame does, and estimates with them as the
    /// filter does; the normaliser (its shared directions, bright texels and carried residual)
    /// is the filter's own. What `pf` gains over it is what carrying the particles adds.
    pub fn redrawn(config: EstimatorConfig) -> Self {
        ParticleFilter {
            redraw: true,
            ..Self::new(config)
        }
    }

    /// A filter with the given options instead of `config.pf`.
    pub fn with_options(config: EstimatorConfig, options: PfOptions) -> Self {
        Self::new(EstimatorConfig {
            pf: options,
            ..config
        })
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

    /// The last frame's estimate of the unshadowed integral `lum(Ẑ_c)` at point `point` (0
    /// before the first frame).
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
        let stats = self.step(points, |i| i as u32, bvh, input);
        (self.radiance.clone(), stats)
    }

    /// Advances the filter by one frame at the shading points of an image (state kept per
    /// point, as in [`Estimator::render`]) without making the image; [`Self::estimates`] then
    /// holds each point's estimate.
    pub fn advance(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> RenderStats {
        self.step(points.points(), |i| points.key(i), bvh, input)
    }

    /// The last frame's estimate per shading point (0 for background points; empty before the
    /// first frame).
    pub fn estimates(&self) -> &[Vec3] {
        &self.radiance
    }

    /// Advances every point by one frame, leaving the estimates in `self.radiance`; point `i`
    /// draws the random numbers of key `key(i)` (its index among the whole image's points).
    fn step<P: AsSurface>(
        &mut self,
        points: &[P],
        key: impl Fn(usize) -> u32 + Sync,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> RenderStats {
        let n = self.config.spp as usize;
        let fresh = self.states.len() != points.len()
            || self.particles.len() != points.len() * n
            || !self.tables.has_previous()
            || self.last_position.is_none_or(|last| input.position <= last);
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
            let plan =
                self.tables
                    .advance(input, self.config.seed, &self.options, fresh, !self.redraw);
            let ctx = FrameContext {
                shared: plan.shared,
                split: plan.split,
                previous_bright: plan.previous_bright,
                config: &self.config,
                options: &self.options,
                input,
                texels: plan.texels,
                bvh,
                // The ablation draws every point's particles afresh; the normaliser's carry
                // (in the plan) still reads the last frame.
                previous_env: if self.redraw { None } else { plan.previous_env },
                same_size: plan.same_size,
                probabilities: self.options.kernel.probabilities(),
                carry: plan.carry,
                residual_frame: plan.residual_frame,
                residual_samples: plan.residual_samples,
                appearing: plan.appearing,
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
                            let index = key(c * CHUNK + k);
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
        self.last_position = Some(input.position);
        self.tables.commit(input.env);
        counters.render
    }
}

/// The normaliser's tables that the estimators built on the unshadowed integral (`pf`,
/// `pf-fresh`, `mis-cv`, `ratio`) rebuild every frame, and what they keep of the last frame:
/// its shared directions (its bright texels, which its targets left out), whether it took its
/// bright texels apart, and a copy of its map (for `γ_{t−1}` and the carried residual).
#[derive(Debug, Default)]
pub(crate) struct FrameTables {
    shared: SharedDirections,
    previous_shared: SharedDirections,
    previous_split: bool,
    previous_env: Option<EnvFrame>,
    /// Where the rest of the map gained light since the last frame (the births' own
    /// technique), for the estimators that make births.
    appearing: Appearing,
}

/// What one frame's [`FrameTables::advance`] decided, borrowed from the tables.
pub(crate) struct FramePlan<'a> {
    /// This frame's shared directions.
    pub shared: &'a SharedDirections,
    /// Whether this frame takes its bright texels apart ([`SPLIT_MIN_SHARE`]).
    pub split: bool,
    /// The previous frame's shared directions when it took its bright texels apart.
    pub previous_bright: Option<&'a SharedDirections>,
    /// The lookups of the particles' target: the rest of the map when split, else the whole.
    pub texels: Texels<'a>,
    /// The previous frame's map, `None` when the state is fresh.
    pub previous_env: Option<&'a EnvFrame>,
    /// Whether the previous map has this frame's size.
    pub same_size: bool,
    /// The normaliser's carry of the last frame's residual.
    pub carry: Option<Carry<'a>>,
    /// The normaliser's residual samples per glossy point.
    pub residual_samples: u32,
    /// The `frame` key of the residual's random numbers.
    pub residual_frame: u32,
    /// Where the rest of the map gained light, when enough did and births were asked for.
    pub appearing: Option<&'a Appearing>,
}

impl FrameTables {
    /// Whether a previous frame was committed.
    pub fn has_previous(&self) -> bool {
        self.previous_env.is_some()
    }

    /// Rebuilds the shared directions for `input` (keyed by `seed`), keeping the last frame's,
    /// and plans the frame; with `fresh` the last frame is ignored (a new sequence).
    pub fn advance<'a>(
        &'a mut self,
        input: &'a FrameInput<'a>,
        seed: u32,
        options: &PfOptions,
        fresh: bool,
        births: bool,
    ) -> FramePlan<'a> {
        std::mem::swap(&mut self.shared, &mut self.previous_shared);
        self.shared.rebuild(
            input.env,
            seed,
            &options.normaliser,
            input.distribution.options().sampler,
        );
        let split = options.bright_rays > 0 && self.shared.bright_share() >= SPLIT_MIN_SHARE;
        let previous_split = std::mem::replace(&mut self.previous_split, split);
        let previous_env = if fresh {
            None
        } else {
            self.previous_env.as_ref()
        };
        if births && previous_env.is_some() {
            self.appearing.rebuild(&self.shared, &self.previous_shared);
        } else {
            self.appearing.clear();
        }
        let appearing = self.appearing.is_active().then_some(&self.appearing);
        let (shared, previous_shared) = (&self.shared, &self.previous_shared);
        let texels = if split {
            Texels::rest(input.env, shared)
        } else {
            Texels::new(input)
        };
        let same_size =
            previous_env.is_some_and(|prev| (prev.width(), prev.height()) == texels.size());
        // The normaliser's carried residual, weighted down as the map changes.
        let normaliser = &options.normaliser;
        let carry = previous_env
            .and_then(|prev| Carry::between(shared, previous_shared, prev, normaliser.memory));
        FramePlan {
            shared,
            split,
            previous_bright: (previous_split && previous_env.is_some()).then_some(previous_shared),
            texels,
            previous_env,
            same_size,
            residual_samples: normaliser.residual_samples(carry.is_some()),
            residual_frame: normaliser.residual_frame(input.position),
            carry,
            appearing,
        }
    }

    /// Keeps `env`, the frame just rendered, as the next frame's previous map: a clone that
    /// shares its texels (no copy, whatever the map's size).
    pub fn commit(&mut self, env: &EnvFrame) {
        self.previous_env = Some(env.clone());
    }
}

impl Estimator for ParticleFilter {
    fn name(&self) -> &'static str {
        if self.redraw {
            Method::PfFresh.name()
        } else {
            Method::ParticleFilter.name()
        }
    }

    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        let stats = self.step(points.points(), |i| points.key(i), bvh, input);
        // `step` made every point's estimate and counted the work: the pass only averages them.
        let frame = image_of_estimates(points, input, &mut self.radiance);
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
    /// The normaliser's shared directions of this frame.
    shared: &'a SharedDirections,
    /// Whether this frame takes the bright texels apart.
    split: bool,
    /// When the previous frame took its bright texels apart: its set, whose bright texels its
    /// target left out.
    previous_bright: Option<&'a SharedDirections>,
    /// The normaliser's carry of the last frame's residual.
    carry: Option<Carry<'a>>,
    /// The `frame` key of the normaliser's residual samples.
    residual_frame: u32,
    /// The normaliser's residual samples per glossy point in this frame.
    residual_samples: u32,
    /// Where the rest of the map gained light since the last frame, when enough did.
    appearing: Option<&'a Appearing>,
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
        // The normaliser first (its random numbers are its own): how much the unshadowed light
        // grew since the last frame sets a floor under the births.
        let normaliser = FrameNormaliser {
            input: self.input,
            shared: self.shared,
            seed: self.config.seed,
            frame_key: self.residual_frame,
            residual: self.residual_samples,
            include_bright: !self.split,
            carry: self.carry,
        };
        let normalised = normaliser.estimate(p, index, &mut scratch.cache, state.residual);
        let z = normalised.z;
        acc.render.shading_samples += normalised.evaluations as u64;
        let z_lum = luminance(z);
        let growth = if z_lum > 0.0 {
            (1.0 - state.z / z_lum).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let advanced = match self.previous_env {
            Some(previous) => {
                self.advance(p, index, particles, state, scratch, acc, previous, growth)
            }
            None => false,
        };
        if !advanced {
            self.initialise(p, index, particles, state, scratch, acc);
        }
        state.residual = normalised.rest_residual;
        acc.walk_millideg += (state.walk_angle.to_degrees() * 1e3) as u64;
        self.estimate(p, index, z, particles, state, scratch, acc)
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
        let mut total = 0.0f64;
        let mut drawn_batch = [None; BATCH];
        for first in (0..m).step_by(BATCH) {
            let batch = (m - first).min(BATCH as u32) as usize;
            self.draw_candidates(p, index, first, &mut drawn_batch[..batch]);
            for &drawn in &drawn_batch[..batch] {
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
                scratch.candidates.push(Candidate {
                    wi,
                    texel,
                    f_cos: f,
                    unshadowed,
                    target,
                });
                scratch.weights.push(w);
            }
        }
        scratch.ancestors.clear();
        scratch.ancestors.resize(n, 0);
        let mut rng = sample_rng(config, input, index, SAMPLE_INIT_RESAMPLE);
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
                walk_angle: WALK_INITIAL_MIN,
                appearing_share: 0.0,
                residual: Vec3::ZERO,
            };
            return;
        }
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
        *state = PointState {
            // BIR's estimate of ∫ γ; `estimate` replaces it by the normaliser's.
            z: (total / m as f64) as f32,
            walk_angle: initial_walk_angle(particles),
            appearing_share: 0.0,
            residual: Vec3::ZERO,
        };
    }

    /// BIR's candidates `first..first + out.len()` (at most [`BATCH`]) into `out`, each from
    /// the even mixture with its random numbers drawn as [`Self::draw`] draws them; the batch's
    /// environment samples are looked up together, their cache misses overlapped.
    fn draw_candidates(&self, p: &SurfacePoint, index: u32, first: u32, out: &mut [Option<Drawn>]) {
        let (config, input) = (self.config, self.input);
        let mut from_env = [false; BATCH];
        let mut us = [Vec2::ZERO; BATCH];
        let mut lobe = [0.0f32; BATCH];
        let mut env_us = [Vec2::ZERO; BATCH];
        let mut n_env = 0;
        for b in 0..out.len() {
            let mut rng = sample_rng(config, input, index, first + b as u32);
            from_env[b] = rng.next_f32() < 0.5;
            us[b] = rng.next_vec2();
            if from_env[b] {
                env_us[n_env] = us[b];
                n_env += 1;
            } else {
                lobe[b] = rng.next_f32();
            }
        }
        let mut env_samples = [None; BATCH];
        self.texels.sample_batch(&env_us[..n_env], &mut env_samples);
        let mut env_samples = env_samples.into_iter();
        for (b, o) in out.iter_mut().enumerate() {
            *o = if from_env[b] {
                env_samples
                    .next()
                    .flatten()
                    .map(|s| self.drawn_at(p, s.direction, s.texel, s.pdf, true))
            } else {
                self.draw_brdf(p, us[b], lobe[b])
            };
        }
    }

    /// Draws one independent direction from the environment distribution (`from_env`) or from
    /// the BRDF; `None` when the BRDF draw fails. An environment draw evaluates the BRDF's pdf
    /// only when `brdf_pdf` asks for it (0 otherwise).
    fn draw(
        &self,
        p: &SurfacePoint,
        from_env: bool,
        brdf_pdf: bool,
        rng: &mut SampleRng,
    ) -> Option<Drawn> {
        let u = rng.next_vec2();
        if from_env {
            let s = self.texels.sample(u)?;
            Some(self.drawn_at(p, s.direction, s.texel, s.pdf, brdf_pdf))
        } else {
            self.draw_brdf(p, u, rng.next_f32())
        }
    }

    /// A direction drawn from the BRDF with uniforms `u` and lobe choice `lobe`; `None` when the
    /// draw fails.
    #[inline]
    fn draw_brdf(&self, p: &SurfacePoint, u: Vec2, lobe: f32) -> Option<Drawn> {
        let texels = &self.texels;
        let s = p.material.sample(p.wo, u, lobe)?;
        let (wi, f) = brdf_sample_f_cos(p, &s);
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

    /// Draws one direction from where the map gained light ([`Appearing::sample`]); `None`
    /// when it is not in use.
    fn draw_appearing(
        &self,
        p: &SurfacePoint,
        brdf_pdf: bool,
        rng: &mut SampleRng,
    ) -> Option<Drawn> {
        let (wi, texel) = self.appearing?.sample(rng.next_vec2())?;
        Some(self.drawn_at(p, wi, texel, self.texels.pdf(texel, wi), brdf_pdf))
    }

    /// Draws one direction from the bright texels alone ([`SharedDirections::sample_bright`]);
    /// `None` without bright texels. Evaluates the BRDF's pdf only when `brdf_pdf` asks for it.
    fn draw_bright(&self, p: &SurfacePoint, brdf_pdf: bool, rng: &mut SampleRng) -> Option<Drawn> {
        let (wi, texel) = self.shared.sample_bright(rng.next_vec2())?;
        Some(self.drawn_at(p, wi, texel, self.texels.pdf(texel, wi), brdf_pdf))
    }

    /// The values of a direction drawn by a technique other than the BRDF, in texel `texel`
    /// with environment pdf `pdf_env`; the BRDF's pdf only when `brdf_pdf` asks for it.
    fn drawn_at(
        &self,
        p: &SurfacePoint,
        wi: Vec3,
        texel: u32,
        pdf_env: f32,
        brdf_pdf: bool,
    ) -> Drawn {
        let f = f_cos(p, wi);
        let pdf_brdf = if f == Vec3::ZERO || !brdf_pdf {
            0.0
        } else {
            p.material.pdf(p.wo, p.basis.to_local(wi))
        };
        Drawn {
            wi,
            texel,
            f_cos: f,
            radiance: self.texels.radiance(texel),
            pdf_env,
            pdf_brdf,
        }
    }

    /// One frame after the first: reweight, add births, resample, move. Returns false when the
    /// particles and the births carry no mass at all, so that the point is reinitialised.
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
        growth: f32,
    ) -> bool {
        let n = particles.len();
        let Some((sum_e, sum_em)) = self.reweight(particles, scratch, acc) else {
            return false;
        };
        // A_t = Ẑ_{t−1} Σ W m (the weights W normalised to sum 1).
        let transported = (state.z as f64 * sum_em / sum_e).max(0.0);
        self.choose_kernels(index, n, scratch);
        let birth_total = self.births(p, index, n, state, scratch, acc, previous, growth);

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
        if birth_total > 0.0 || ess < self.options.ess_threshold as f64 * n as f64 {
            self.resample_union(index, particles, scratch);
            acc.resampled += 1;
        } else {
            // Normalise: Σ_i exp(log W_i) = 1 (the log-weights are relative to their old maximum).
            let log_norm = sum_em.ln() as f32;
            for x in particles.iter_mut() {
                x.log_weight -= log_norm;
            }
        }
        state.appearing_share = (birth_total / total) as f32;

        self.move_particles(p, index, particles, state, scratch, acc);
        true
    }

    /// Step 1, reweighting: each particle's log-weight times its capped incremental weight, the
    /// products `e_i m_i` (relative to the old largest weight) left in `scratch.weights[..N]`;
    /// returns `(Σ e_i, Σ e_i m_i)`, or `None` when every particle had lost its weight.
    fn reweight(
        &self,
        particles: &mut [Particle],
        scratch: &mut Scratch,
        acc: &mut Counters,
    ) -> Option<(f64, f64)> {
        let n = particles.len();
        let max_log = particles
            .iter()
            .map(|x| x.log_weight)
            .fold(f32::NEG_INFINITY, f32::max);
        if max_log == f32::NEG_INFINITY {
            return None;
        }
        // Capped incremental weights m_i = min(w_i, 1), w_i = γ_t(x_i)/γ_{t−1}(x_i), at the
        // particles before they move: the particles carry the persisting mass min(γ_t, γ_{t−1}).
        // `unshadowed` already holds f cos L_t (`load_radiance`), `target` still γ_{t−1}.
        scratch.weights.clear();
        for x in particles.iter_mut() {
            let before = x.target;
            x.target = luminance(x.unshadowed);
            scratch.weights.push(if before > 0.0 {
                (x.target / before).min(1.0)
            } else {
                0.0
            });
        }
        acc.render.shading_samples += n as u64;
        let (mut sum_e, mut sum_em) = (0.0f64, 0.0f64);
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
        Some((sum_e, sum_em))
    }

    /// The kernel of every move of this frame into `scratch.kinds` (round-major).
    fn choose_kernels(&self, index: u32, n: usize, scratch: &mut Scratch) {
        let options = self.options;
        // The kernel of every move: stratum σ(i) of [0, 1) for the particle at position i, with a
        // uniformly random permutation σ (Fisher-Yates) independent of the particles' states, so
        // that each particle's kernel is the mixture while the counts per kernel are fixed.
        let rounds = options.moves as usize;
        let fraction = options.move_fraction;
        scratch.kinds.clear();
        let mut choice = sample_rng(self.config, self.input, index, SAMPLE_COMPONENTS);
        for _ in 0..rounds {
            let o = choice.next_f32();
            let first = scratch.kinds.len();
            for s in 0..n {
                scratch.kinds.push(pick_kind(
                    &self.probabilities,
                    fraction,
                    (s as f32 + o) / n as f32,
                ));
            }
            for i in (1..n).rev() {
                let j = ((choice.next_f32() * (i + 1) as f32) as usize).min(i);
                scratch.kinds.swap(first + i, first + j);
            }
        }
    }

    /// Step 2, births: fresh directions that carry the mass appearing since the last frame,
    /// appended to `scratch.births` with their weights after the particles' in
    /// `scratch.weights`; returns their total `D_t`.
    #[allow(clippy::too_many_arguments)]
    fn births(
        &self,
        p: &SurfacePoint,
        index: u32,
        n: usize,
        state: &PointState,
        scratch: &mut Scratch,
        acc: &mut Counters,
        previous: &EnvFrame,
        growth: f32,
    ) -> f64 {
        let (config, input, options) = (self.config, self.input, self.options);
        // L_{t−1} as the previous target saw it (without its bright texels, when they are apart).
        let previous_radiance = |texel: u32, wi: Vec3| {
            let texel = if self.same_size {
                texel
            } else {
                let (i, j) = crate::sampling::latlong::direction_to_texel(
                    wi,
                    previous.width(),
                    previous.height(),
                );
                j * previous.width() + i
            };
            if self.previous_bright.is_some_and(|b| b.is_bright(texel)) {
                Vec3::ZERO
            } else {
                previous.texels()[texel as usize]
            }
        };

        // ⌈b N⌉, more when much of the last frame's mass was new (a fast-moving light) or the
        // unshadowed light grew (a light switching on), up to N. They carry the appearing mass
        // (γ_t − γ_{t−1})⁺ into the particle system, weighted by the balance heuristic over
        // their own techniques: Σ_j of the weights is an unbiased estimate D_t.
        let fresh = if options.birth_fraction > 0.0 {
            fresh_count(
                n,
                options
                    .birth_fraction
                    .max(state.appearing_share.min(1.0))
                    .max(growth),
            )
        } else {
            0
        };
        // From the environment alone (which covers every direction lit now, so every direction
        // where light appeared), except with a compensated distribution, which does not: then
        // half from the BRDF, by the balance heuristic.
        // While the bright texels are in the target, half the births come from them (a sun that
        // appears holds most of the appearing mass but little of the map's).
        let fresh_bright = if !self.split && self.shared.bright_count() > 0 {
            fresh / 2
        } else {
            0
        };
        let others = fresh - fresh_bright;
        let fresh_env = if self.texels.is_compensated() {
            others.div_ceil(2)
        } else {
            others
        };
        // Where the rest of the map gained light (a light switching on), as many more as from
        // the environment, at least one: the appearing mass then comes mostly from births
        // that land on it, not from the rare environment birth that does.
        // At most `min(2N, MAX_BIRTHS)` births in all (the GPU kernel's bound).
        let fresh_appearing = match self.appearing {
            Some(_) if fresh > 0 => fresh_env
                .div_ceil(2)
                .max(1)
                .min(((2 * n).min(MAX_BIRTHS) as u32).saturating_sub(fresh)),
            _ => 0,
        };
        let own = (
            fresh_env as f32,
            (others - fresh_env) as f32,
            fresh_bright as f32,
            fresh_appearing as f32,
        );
        scratch.births.clear();
        let mut birth_total = 0.0f64;
        for j in 0..fresh + fresh_appearing {
            let mut rng = sample_rng(config, input, index, SAMPLE_FRESH + j);
            acc.render.shading_samples += 1;
            let drawn = if j < fresh_bright {
                self.draw_bright(p, own.1 > 0.0, &mut rng)
            } else if j >= fresh {
                self.draw_appearing(p, own.1 > 0.0, &mut rng)
            } else {
                self.draw(p, j < fresh_bright + fresh_env, own.1 > 0.0, &mut rng)
            };
            let Some(c) = drawn else {
                continue;
            };
            let x = Particle::from_parts(c.wi, c.f_cos, c.radiance, c.texel);
            if x.target <= 0.0 || x.target.is_nan() {
                continue;
            }
            let before = luminance(c.f_cos * previous_radiance(c.texel, c.wi));
            let pdf_bright = if own.2 > 0.0 {
                self.shared.bright_pdf(c.texel)
            } else {
                0.0
            };
            let pdf_appearing = self.appearing.map_or(0.0, |a| a.pdf(c.texel));
            let denom_own =
                own.0 * c.pdf_env + own.1 * c.pdf_brdf + own.2 * pdf_bright + own.3 * pdf_appearing;
            let appearing = ((x.target - before).max(0.0) / denom_own) as f64;
            if appearing > 0.0 && appearing.is_finite() {
                birth_total += appearing;
                scratch.births.push(x);
                scratch.weights.push(appearing as f32);
            }
        }

        birth_total
    }

    /// Step 4, Metropolis-Hastings moves of the kernels chosen in `scratch.kinds`, and the
    /// random walk's width adapted towards the target acceptance rate.
    fn move_particles(
        &self,
        p: &SurfacePoint,
        index: u32,
        particles: &mut [Particle],
        state: &mut PointState,
        scratch: &Scratch,
        acc: &mut Counters,
    ) {
        let (config, input, options) = (self.config, self.input, self.options);
        let n = particles.len();
        let rounds = options.moves as usize;
        // Metropolis-Hastings moves.
        let move_ctx = MoveContext::new(p, input, self.bvh, false, state.walk_angle, 1.0)
            .with_texels(self.texels);
        let (mut walk_proposed, mut walk_accepted) = (0u32, 0u32);
        for (i, x) in particles.iter_mut().enumerate() {
            if rounds == 0 {
                break;
            }
            let mut rng = sample_rng(config, input, index, SAMPLE_MOVES + i as u32);
            for r in 0..rounds {
                let Some(kind) = scratch.kinds[r * n + i] else {
                    continue;
                };
                let record = mh_move(kind, &move_ctx, x, &mut rng);
                let k = kind.index();
                acc.proposals[k] += 1;
                acc.accepted[k] += record.accepted as u64;
                acc.render.shading_samples += record.proposed as u64;
                if kind == MoveKind::RandomWalk {
                    walk_proposed += 1;
                    walk_accepted += record.accepted as u32;
                }
            }
        }

        // Adapt the random walk's width towards the target acceptance rate.
        if walk_proposed > 0 {
            let rate = walk_accepted as f32 / walk_proposed as f32;
            state.walk_angle = (state.walk_angle
                * (WALK_ADAPTATION * (rate - options.target_acceptance)).exp())
            .clamp(WALK_MIN, WALK_MAX);
        }
    }

    /// Resamples `N` offspring from the union of the particles (weights `scratch.weights[..N]`)
    /// and the births (`scratch.births`, weights `scratch.weights[N..]`); every offspring gets
    /// log-weight 0.
    fn resample_union(&self, index: u32, particles: &mut [Particle], scratch: &mut Scratch) {
        let n = particles.len();
        scratch.ancestors.clear();
        scratch.ancestors.resize(n, 0);
        let mut rng = sample_rng(self.config, self.input, index, SAMPLE_RESAMPLE);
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

    /// The estimate `L̂_c = Ẑ_c − lum(Ẑ) Σ W (1 − V) h_c` (module documentation), tracing the visibility of
    /// particles of positive weight that moved (or are new) since their last ray; leaves
    /// `lum(Ẑ_c)` in `state.z` for the next frame.
    #[allow(clippy::too_many_arguments)]
    fn estimate(
        &self,
        p: &SurfacePoint,
        index: u32,
        z: Vec3,
        particles: &mut [Particle],
        state: &mut PointState,
        scratch: &mut Scratch,
        acc: &mut Counters,
    ) -> Vec3 {
        let split = self.split;
        state.z = luminance(z).max(0.0);
        // Σ W (1 − V) h_c and Σ W, with h_c = g_c / γ.
        let (mut blocked, mut sum_w) = (Vec3::ZERO, 0.0f32);
        for i in 0..particles.len() {
            let w = particles[i].log_weight.exp();
            if !(w > 0.0 && particles[i].target > 0.0) {
                continue;
            }
            sum_w += w;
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
            if x.visibility != Visibility::Visible {
                blocked += x.unshadowed * (w / x.target);
            }
        }
        let mut estimate = if sum_w > 0.0 {
            z - blocked * (state.z / sum_w)
        } else {
            // No particle carries mass: no light was found to block.
            z
        };
        if split {
            estimate += self.bright_estimate(p, index, scratch, acc);
        }
        // The difference can fall below 0 where almost everything is blocked; radiance is not
        // negative, and the clamp changes the mean only at such near-black points.
        estimate.max(Vec3::ZERO)
    }
}

impl FrameContext<'_> {
    /// The bright texels' light that reaches `p`, `Σ_k g_k V(ω_k)`: their unshadowed sum `G`
    /// less an estimate of the blocked part from `R` shadow rays towards texels picked with
    /// probability `q_k = lum(g_k) / lum(G)` by systematic sampling,
    /// `(lum(G) / R) Σ_s (1 − V(ω_{k_s})) g_{k_s} / lum(g_{k_s})` (unbiased; exact where the
    /// bright texels are all visible or all blocked).
    fn bright_estimate(
        &self,
        p: &SurfacePoint,
        index: u32,
        scratch: &mut Scratch,
        acc: &mut Counters,
    ) -> Vec3 {
        let (light, traced) = bright_light(
            self.shared,
            p,
            index,
            self.config.seed,
            self.options.bright_rays,
            self.bvh,
            &mut scratch.bright,
        );
        acc.render.shadow_rays += u64::from(traced);
        light
    }
}

/// The bright texels' light that reaches `p` (point key `index`), `Σ_k g_k V(ω_k)`, from
/// `rays` shadow rays picked by systematic sampling with one uniform common to all frames
/// ([`FrameContext::bright_estimate`]), with the rays traced; `terms` is scratch space.
pub(crate) fn bright_light(
    shared: &SharedDirections,
    p: &SurfacePoint,
    index: u32,
    seed: u32,
    rays: u32,
    bvh: &Bvh,
    terms: &mut Vec<(Vec3, Vec3)>,
) -> (Vec3, u32) {
    let total = shared.bright_terms(p, terms);
    let lum_total = luminance(total);
    if lum_total.is_nan() || lum_total <= 0.0 || rays == 0 {
        return (total.max(Vec3::ZERO), 0);
    }
    let offset = SampleRng::new(seed, CRN_FRAME, index, SAMPLE_BRIGHT).next_f32();
    let mut blocked = Vec3::ZERO;
    let mut traced = 0;
    let lum = |k: usize| luminance(terms[k].1);
    systematic(terms.len(), lum, lum_total, rays, offset, |k, step| {
        let (wi, g) = terms[k];
        let lum = luminance(g);
        if lum.is_nan() || lum <= 0.0 {
            return;
        }
        traced += 1;
        if !visible(p, bvh, wi) {
            blocked += g * (step / lum);
        }
    });
    (total - blocked, traced)
}

/// Systematic sampling of `rays` picks among `len` terms in proportion to their luminances
/// `lum(k)`, which sum to `total`, with the uniform `offset`: calls `pick(k, step)` for each
/// pick in order, `step = total / rays` being the luminance a pick stands for.
pub(crate) fn systematic(
    len: usize,
    lum: impl Fn(usize) -> f32,
    total: f32,
    rays: u32,
    offset: f32,
    mut pick: impl FnMut(usize, f32),
) {
    let step = total / rays as f32;
    let (mut k, mut cumulative) = (0usize, 0.0f32);
    for s in 0..rays {
        let target = (s as f32 + offset) * step;
        while k + 1 < len && cumulative + lum(k) <= target {
            cumulative += lum(k);
            k += 1;
        }
        pick(k, step);
    }
}

/// The number of births per frame for `n` particles: `⌈fraction · n⌉` (0 for a fraction of 0).
fn fresh_count(n: usize, fraction: f32) -> u32 {
    if fraction > 0.0 {
        ((fraction * n as f32).ceil() as u32).max(1)
    } else {
        0
    }
}

/// The kernel for a uniform `u`: none (the particle stays) for `u ≥ fraction`, else by the
/// cumulative probabilities of `p` at `u / fraction`.
#[inline]
fn pick_kind(p: &[f32; 3], fraction: f32, u: f32) -> Option<MoveKind> {
    if u >= fraction {
        return None;
    }
    let u = u / fraction;
    Some(if u < p[0] {
        MoveKind::RandomWalk
    } else if u < p[0] + p[1] || p[2] <= 0.0 {
        MoveKind::Environment
    } else {
        MoveKind::Brdf
    })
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
