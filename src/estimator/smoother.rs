//! The two-filter smoother for recorded HDR video (`--method smoother`): every frame's light
//! samples, with the visibility their shadow rays found, kept for the frames around it, and each
//! frame estimated from the samples of the frames before it (the forward filter) and after it
//! (the backward information filter), merged by the balance heuristic so that every frame's
//! samples count once (after Briers, Doucet & Maskell 2010, in importance-sampling form).
//!
//! ## Model
//! The scene and the camera are static, so at a shading point the light transport
//! `h(ω) = f_r(ω → wo) cos θ · V(ω)` does not change from frame to frame; only the environment
//! `L_t` does, and it is *known*: the recorded frames are inputs. The latent state of a point is
//! `h` itself, and every frame's quantity of interest is a known linear functional of it,
//!
//! ```text
//! θ_{t,c} = ∫ h(ω) L_{t,c}(ω) dω          (channel c),
//! ```
//!
//! so the transition from frame `s` to frame `t` is exact: a direction `ω` with its traced
//! visibility, drawn in frame `s`, is an observation of `h(ω)` that frame `t` weighs with its own
//! radiance `L_t(ω)`. Each frame `s` observes `h` through fresh directions drawn from densities
//! `q_{s,j}` (technique `j`, count `n_{s,j}`) that depend on frame `s`'s map and the point alone.
//!
//! * **Forward filter** at frame `t`: the observations of frames `t − R … t` (the reach `R`,
//!   [`SmootherOptions::reach`]) with their density `M⁺_t(ω) = Σ_{s ≤ t} Σ_j n_{s,j} q_{s,j}(ω)`.
//!   It is causal, and with a window of 0 it is the smoother's whole output.
//! * **Backward information filter**: the observations of frames `t + 1 … t + L` (the lookahead
//!   `L`, [`SmootherOptions::window`]) with `M⁻_t = Σ_{s > t} Σ_j n_{s,j} q_{s,j}`, started at
//!   the last frame seen from the empty set, the artificial prior that carries no information.
//!   On its own it does not cover frame `t` (a light that vanishes at `t + 1` is drawn by no
//!   later frame), which is why it is only ever used merged.
//! * **Merge**: every observation `x` of either filter is weighted for frame `t` by
//!   `1 / (M⁺_t(x) + M⁻_t(x))`: the balance heuristic over both filters' techniques (Veach &
//!   Guibas 1995), under which the forward filter's share of the weight at `x` is
//!   `M⁺/(M⁺ + M⁻)`, the share of the density — of the information about `h` near `x` — that it
//!   holds. That is the importance-sampling form of the precision-weighted merge of a two-filter
//!   smoother, and each frame's observations enter once.
//!
//! ## The estimate
//! With the normaliser's decomposition ([`super::particle_filter::normaliser`]): the map's
//! bright texels `B_t` (a sun) apart from the rest, `k_d` the BRDF's Lambertian part,
//!
//! ```text
//! θ̂_t = k_d Ê_t + R̂_t − B̂_t + S_t ,
//! ```
//!
//! * `k_d Ê_t`: the unshadowed Lambertian light of the rest of the map from the frame's shared
//!   lattice (no rays; as the particle filter's normaliser);
//! * `R̂_t`: the unshadowed glossy residual `∫_rest (f − k_d) cos L_t`, pooled: each frame draws
//!   `n` directions at a glossy point (half from its rest distribution, half from the BRDF;
//!   [`crate::estimator::particle_filter::NormaliserOptions::residual`]) with fresh random
//!   numbers, and frame `t` weighs all of them in the window by the merge above;
//! * `B̂_t`: the blocked light `∫_D f cos L_t (1 − V)` over `D` = the rest of the map (or the
//!   whole map in a frame whose bright texels are not taken apart), pooled the same way from
//!   each frame's `spp` shadow rays: about half from its rest distribution and the others from
//!   the BRDF (at least one; a single ray is the BRDF's), with a share from the bright texels
//!   while they are not taken apart;
//! * `S_t = Σ_{k ∈ B_t} g_k V(ω_k)`: the bright texels' light (taken apart, as in the filter,
//!   when they hold at least 10% of the map's light and `--pf-bright-rays` is not 0),
//!   `g_k = f cos L_k Ω_k` at the shared direction `ω_k` of texel `k`, which is the same in every
//!   frame (its jitter depends on the seed and the texel). So its visibility is traced once and
//!   *remembered* for as long as the texel was bright within the reach: in a frame, the
//!   brightest [`SUN_TEXELS_PER_FRAME`] of the texels whose visibility is unknown are traced, and
//!   the light of the others is estimated from `--pf-bright-rays` rays picked among them by
//!   systematic sampling with a fresh uniform (a texel picked twice is traced once). A still or
//!   slow sun is then exact in its penumbra as in its umbra, at a ray or two a frame. In a frame
//!   whose bright texels are not taken apart, `S_t` is their unshadowed sum `G_t` and their
//!   shadow is in `B̂_t`.
//!
//! The sum is not clamped: a channel can fall below 0 at a point deep in shadow, where the
//! pooled blocked light overshoots the unshadowed integral, and the mean stays exact (as for
//! `mis-cv`). A clamp at 0 had biased the penumbra of `lights` by +5.5% at 1 ray, where
//! overshoots are frequent (`tests/smoother_bin_bias.rs`).
//!
//! ## Why the result is unbiased
//! `k_d Ê_t` is unbiased (the normaliser). For the pooled parts: the frames in the window, their
//! techniques, counts and densities are fixed by the maps and the point, never by a random
//! number, and every sample is drawn independently; the integrand's domain `D` is fixed by frame
//! `t`'s map; and frame `t`'s own techniques cover it (every frame draws at least one ray and,
//! at a glossy point, half its residual directions from the BRDF, whose density is positive
//! wherever `f cos θ > 0`; a sample that fails, or falls below a horizon, still counts in its
//! technique's `n` and adds 0). Under those conditions
//! the multi-sample balance-heuristic estimator is unbiased (Veach 1997, thm. 9.2), whatever the
//! other frames' densities are: they change the variance, not the mean. So a future frame's
//! light cannot leak into the past: a direction drawn towards a sun that appears at `t + 1` is
//! weighed with `L_t`, which is dark there. In `S_t`, each bright texel's term is unbiased for
//! the texel's integral (its direction is uniform in the texel), exact once its visibility is
//! known; which texels are known depends on earlier frames' random picks, but the picks among the
//! unknown ones use a uniform drawn fresh in frame `t`, so given the earlier frames that part is
//! unbiased too. The backward filter does not add to the remembered visibility: a texel that a
//! later frame happened to trace would make frame `t`'s unknown set depend on frame `t`'s own
//! picks.
//!
//! ## Windows, latency and memory
//! Frame `t` is written once frame `t + L` has been seen, or at the end of the sequence; without a
//! window `L` is the reach `R`, so every frame pools the `R` frames on either side (offline, the
//! whole sequence when it is no longer than `R + 1` frames). A window of 0 is the forward filter
//! alone: each frame is written as it arrives, from its past alone. The smoother holds `R + L + 1`
//! frames: per frame the map, its rest distribution and its two density tables (28 bytes a
//! texel), each point's `k_d Ê + S_t` and the observations it keeps — only the *blocked* shadow
//! rays (a visible one adds nothing to `B̂`) and the residual's directions, 20 bytes each
//! ([`Smoother::bytes_per_window_frame`] bounds it; the run prints the bound and logs, at the
//! end, what it held). The residual is always drawn fresh and pooled: the normaliser's carried
//! residual (`--pf-residual-memory`) is the filter's alone.
//!
//! ## Cost
//! Rays: `spp` per point and frame (fewer where a direction is below the horizon), plus the newly
//! bright texels and the fallback's rays; all are counted in [`RenderStats`], so `evaluate`
//! compares the smoother and the filter at equal total rays. Each frame tabulates its densities
//! per texel once; estimating a frame sums the window's tables (`R + L + 1` passes over the map)
//! and then costs one lookup per kept observation of the window, without rays.
//!
//! Random numbers: the shadow rays' directions from (seed, position, point key,
//! [`SAMPLE_OBSERVATION`] + k), the residual's from `+ 2¹⁷ + k`, the fallback's uniform from
//! `+ 2¹⁸` (disjoint ranges); the normaliser's shared set from the seed alone. Nothing depends on thread
//! scheduling or on the region rendered: a tile makes the single-process render's pixels.
//!
//! ## References
//! - M. Briers, A. Doucet, S. Maskell, "Smoothing algorithms for state-space models", Annals of
//!   the Institute of Statistical Mathematics 62(1), 2010 (the two-filter smoother with an
//!   artificial prior).
//! - D. C. Fraser, J. E. Potter, "The optimum linear smoother as a combination of two optimum
//!   linear filters", IEEE Trans. Automatic Control 14(4), 1969 (the precision-weighted merge).
//! - E. Veach, L. Guibas, "Optimally Combining Sampling Techniques for Monte Carlo Rendering",
//!   SIGGRAPH 1995; E. Veach, PhD thesis, Stanford 1997, ch. 9 (the multi-sample balance
//!   heuristic and its unbiasedness).

use super::particle_filter::normaliser::{CosineCache, FrameNormaliser, SharedDirections};
use super::particle_filter::{PfOptions, SPLIT_MIN_SHARE, systematic};
use super::{
    Estimator, EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoint, ShadingPoints,
    SurfacePoint, image_of_estimates, visible,
};
use crate::brdf::Brdf;
use crate::frame::{EnvFrame, RenderedFrame, luminance};
use crate::sampling::env::EnvDistribution;
use crate::sampling::latlong::direction_to_texel;
use crate::sampling::rng::SampleRng;
use crate::scene::bvh::Bvh;
use glam::Vec3;
use rayon::prelude::*;
use std::collections::VecDeque;

/// The smoother's options.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SmootherOptions {
    /// The lookahead `L` in frames: frame `t` is written once frame `t + L` has been seen (0: the
    /// forward filter alone; `None`: the reach).
    pub window: Option<u32>,
    /// The reach `R`: how many frames before (and, without a window, after) a frame it pools
    /// (default 16, at most [`SmootherOptions::MAX_REACH`]).
    pub reach: u32,
}

impl Default for SmootherOptions {
    fn default() -> Self {
        SmootherOptions {
            window: None,
            reach: 16,
        }
    }
}

impl SmootherOptions {
    /// The largest reach and lookahead.
    pub const MAX_REACH: u32 = 64;

    /// The lookahead in use: the window, or the reach without one (both at most
    /// [`Self::MAX_REACH`]).
    pub fn lookahead(&self) -> u32 {
        self.window.unwrap_or(self.reach).min(Self::MAX_REACH)
    }

    /// The frames held at once: reach + lookahead + 1.
    pub fn held_frames(&self) -> u32 {
        self.reach.min(Self::MAX_REACH) + self.lookahead() + 1
    }
}

/// The first `sample` key of the smoother's random numbers: apart from the particle filter's
/// streams (`0..M`, `2³⁰ + i`, `2³¹ + j`, the normaliser's `3·2³⁰ + …` and the top of the range).
pub const SAMPLE_OBSERVATION: u32 = 5 << 29;
/// The residual's directions start at `SAMPLE_OBSERVATION + RESIDUAL_OFFSET`, above every shadow
/// ray's key (at most 2¹⁶ of them).
const RESIDUAL_OFFSET: u32 = 1 << 17;
/// The fallback's uniform for the bright texels still unknown, above every residual direction's
/// key (at most 1024 of them).
const FALLBACK_OFFSET: u32 = 1 << 18;
/// The most newly bright texels whose visibility a point traces in one frame (the brightest
/// first); the light of the others is estimated by the fallback's rays.
pub const SUN_TEXELS_PER_FRAME: usize = 4;

/// A bright texel whose shared direction's visibility a point knows: the texel, whether the
/// direction is visible, and the last frame the texel was bright in (a texel that has not been
/// bright for the reach is forgotten).
type Known = (u32, bool, u32);

/// One kept observation: a direction's texel, its value (`f cos θ` for a blocked shadow ray,
/// `(f − k_d) cos θ` for a residual direction) and its BRDF sampling density.
#[derive(Clone, Copy, Debug)]
struct Observation {
    texel: u32,
    value: Vec3,
    pdf_brdf: f32,
}

/// The techniques' counts of one frame.
#[derive(Clone, Copy, Debug, Default)]
struct Counts {
    /// Shadow rays from the rest distribution, the bright texels and the BRDF.
    env: u32,
    bright: u32,
    brdf: u32,
    /// Residual directions from the rest distribution and the BRDF.
    residual_env: u32,
    residual_brdf: u32,
}

/// One frame's observations, held while frames within reach of it are estimated.
struct Held {
    env: EnvFrame,
    position: u32,
    shared: SharedDirections,
    counts: Counts,
    /// Whether the bright texels are apart (in `S_t`) rather than in the pooled domain.
    split: bool,
    /// Per texel, this frame's share of the merged densities: `n_env p'_e + n_bright p_B` for
    /// the shadow rays and `n p'_e` for the residual's directions.
    blocked_density: Vec<f32>,
    residual_density: Vec<f32>,
    /// Per point, `k_d Ê_t + S_t` (or `+ G_t` when the bright texels are not apart).
    local: Vec<Vec3>,
    /// Per point, the range of its blocked observations and of its residual ones.
    blocked_start: Vec<u32>,
    blocked: Vec<Observation>,
    residual_start: Vec<u32>,
    residual: Vec<Observation>,
    stats: RenderStats,
}

impl Held {
    fn bytes(&self) -> u64 {
        let texels = u64::from(self.env.width()) * u64::from(self.env.height());
        texels * Smoother::BYTES_PER_TEXEL
            + (self.local.len() as u64) * Smoother::BYTES_PER_POINT
            + ((self.blocked.len() + self.residual.len()) as u64) * Smoother::BYTES_PER_OBSERVATION
    }
}

/// The two-filter smoother (`--method smoother`; module documentation).
pub struct Smoother {
    config: EstimatorConfig,
    options: SmootherOptions,
    held: VecDeque<Held>,
    /// The next frame to write.
    next: Option<u32>,
    /// The last frame observed: its position, map size and number of shading points.
    last: Option<(u32, (u32, u32), usize)>,
    /// Per point, the bright texels whose shared direction's visibility is known.
    known: Vec<Vec<Known>>,
    /// The most bytes held at once.
    peak_bytes: u64,
    /// A one-texel distribution for the frames' [`FrameInput`]s when their images are made
    /// (the per-pixel loop reads only the environment).
    no_distribution: EnvDistribution,
}

impl std::fmt::Debug for Smoother {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Smoother")
            .field("options", &self.options)
            .field("held", &self.held.len())
            .finish_non_exhaustive()
    }
}

impl Smoother {
    /// A smoother with `config.spp` shadow rays per point and frame, the normaliser and
    /// bright-texel options of `config.pf` and the options `config.smoother`.
    pub fn new(config: EstimatorConfig) -> Self {
        let mut options = config.smoother;
        options.reach = options.reach.min(SmootherOptions::MAX_REACH);
        options.window = options.window.map(|l| l.min(SmootherOptions::MAX_REACH));
        Smoother {
            config,
            options,
            held: VecDeque::new(),
            next: None,
            last: None,
            known: Vec::new(),
            peak_bytes: 0,
            no_distribution: EnvDistribution::new(&EnvFrame::constant(1, 1, Vec3::ONE)),
        }
    }

    /// The options in use.
    pub fn options(&self) -> &SmootherOptions {
        &self.options
    }

    /// The most bytes held at once so far.
    pub fn peak_bytes(&self) -> u64 {
        self.peak_bytes
    }

    /// A bound on the bytes held per frame of the window, for `points` shading points, an
    /// environment of `env_texels` texels, `spp` shadow rays and `residual` residual directions:
    /// per point its local estimate and ranges (20 bytes) and at most `spp + residual`
    /// observations of 20 bytes (only blocked rays are kept, so usually far fewer), and per texel
    /// [`Self::BYTES_PER_TEXEL`].
    pub fn bytes_per_window_frame(points: u64, env_texels: u64, spp: u32, residual: u32) -> u64 {
        points * (Self::BYTES_PER_POINT + Self::BYTES_PER_OBSERVATION * u64::from(spp + residual))
            + env_texels * Self::BYTES_PER_TEXEL
    }

    /// The bytes per shading point and held frame besides its observations.
    pub const BYTES_PER_POINT: u64 = size_of::<Vec3>() as u64 + 8;
    /// The bytes of one kept observation.
    pub const BYTES_PER_OBSERVATION: u64 = size_of::<Observation>() as u64;
    /// The bytes per environment texel and held frame: the map, its rest distribution and the
    /// frame's two density tables.
    pub const BYTES_PER_TEXEL: u64 = size_of::<Vec3>() as u64 + 16;

    /// The counts of frame `shared`'s techniques, with the bright texels apart (`split`) or not.
    fn counts(&self, shared: &SharedDirections, split: bool) -> Counts {
        let r = self.config.spp;
        let residual = self.config.pf.normaliser.sanitised().residual;
        let has_rest = shared.rest_distribution().is_some();
        let (residual_env, residual_brdf) = if has_rest {
            (residual / 2, residual - residual / 2)
        } else {
            (0, residual)
        };
        if r < 2 {
            // One ray: from the BRDF, which covers every direction the point reflects from.
            return Counts {
                brdf: r,
                residual_env,
                residual_brdf,
                ..Counts::default()
            };
        }
        let bright = if shared.bright_count() > 0 && !split {
            ((r as f32 * shared.bright_share() * 0.5).round() as u32).clamp(1, r - 1)
        } else {
            0
        };
        let left = r - bright;
        // At least one ray from the BRDF, which covers every direction the point reflects from.
        let env = if has_rest {
            left.div_ceil(2).min(left - 1)
        } else {
            0
        };
        Counts {
            env,
            bright,
            brdf: left - env,
            residual_env,
            residual_brdf,
        }
    }

    /// Draws frame `input`'s observations at every point and holds them.
    fn observe(&mut self, points: &ShadingPoints, bvh: &Bvh, input: &FrameInput<'_>) {
        let n_points = points.points().len();
        if self.known.len() != n_points {
            self.known = vec![Vec::new(); n_points];
        }
        let normaliser_options = self.config.pf.normaliser.sanitised();
        let mut shared = SharedDirections::default();
        shared.rebuild(
            input.env,
            self.config.seed,
            &normaliser_options,
            input.distribution.options().sampler,
        );
        let bright_rays = self.config.pf.bright_rays.min(PfOptions::MAX_BRIGHT_RAYS);
        let split = bright_rays > 0
            && shared.bright_count() > 0
            && shared.bright_share() >= SPLIT_MIN_SHARE;
        let counts = self.counts(&shared, split);
        let spp = self.config.spp;
        let normaliser = FrameNormaliser {
            input,
            shared: &shared,
            seed: self.config.seed,
            frame_key: input.position,
            residual: 0,
            include_bright: false,
            carry: None,
        };
        let ctx = FrameContext {
            shared: &shared,
            env: input.env,
            bvh,
            seed: self.config.seed,
            position: input.position,
            counts,
            split,
            bright_rays,
            reach: self.options.reach,
        };
        let results: Vec<PointObservations> = points
            .points()
            .par_iter()
            .zip(self.known.par_iter_mut())
            .enumerate()
            .map_init(CosineCache::default, |cache, (index, (p, known))| {
                let ShadingPoint::Surface(s) = p else {
                    return PointObservations::default();
                };
                if spp == 0 || s.wo.z <= 0.0 {
                    // No rays: surfaces stay black, as with the other methods at 0 spp; and a
                    // point seen from below its shading horizon reflects nothing (the
                    // normaliser's convention).
                    return PointObservations::default();
                }
                let key = points.key(index);
                let base = normaliser.estimate(s, key, cache, Vec3::ZERO).z;
                ctx.point(s, key, base, known)
            })
            .collect();
        let mut stats = RenderStats {
            surface_points: points.surface_count() as u64,
            ..RenderStats::default()
        };
        let (blocked_density, residual_density) = densities(&shared, counts, input.env);
        let mut held = Held {
            env: input.env.clone(),
            position: input.position,
            shared,
            counts,
            split,
            blocked_density,
            residual_density,
            local: Vec::with_capacity(n_points),
            blocked_start: Vec::with_capacity(n_points + 1),
            blocked: Vec::new(),
            residual_start: Vec::with_capacity(n_points + 1),
            residual: Vec::new(),
            stats: RenderStats::default(),
        };
        held.blocked_start.push(0);
        held.residual_start.push(0);
        for r in results {
            held.local.push(r.local);
            held.blocked.extend(r.blocked);
            held.blocked_start.push(held.blocked.len() as u32);
            held.residual.extend(r.residual);
            held.residual_start.push(held.residual.len() as u32);
            stats.shadow_rays += r.rays;
            stats.shading_samples += r.rays + r.evaluations;
        }
        held.stats = stats;
        self.held.push_back(held);
        let bytes = self.held.iter().map(Held::bytes).sum();
        self.peak_bytes = self.peak_bytes.max(bytes);
    }

    /// Frame `t`'s image from the held frames `t − R … last` (`last` = `t` for the forward
    /// filter's image), with frame `t`'s work.
    fn estimate(&self, points: &ShadingPoints, t: u32, last: u32) -> (RenderedFrame, RenderStats) {
        let first = t.saturating_sub(self.options.reach);
        let window: Vec<&Held> = self
            .held
            .iter()
            .filter(|h| (first..=last).contains(&h.position))
            .collect();
        let target = *window
            .iter()
            .find(|h| h.position == t)
            .expect("the frame estimated is held");
        let brdf: f32 = window.iter().map(|h| h.counts.brdf as f32).sum();
        let residual_brdf: f32 = window.iter().map(|h| h.counts.residual_brdf as f32).sum();
        let radiance = target.env.texels();
        // The merged densities of the window's rest and bright techniques (for the shadow rays)
        // and of its rest technique (for the residual), per texel: sums of the frames' own.
        let width = target.env.width() as usize;
        let mut blocked_density = vec![0.0f32; radiance.len()];
        let mut residual_density = vec![0.0f32; radiance.len()];
        blocked_density
            .par_chunks_mut(width)
            .zip(residual_density.par_chunks_mut(width))
            .enumerate()
            .for_each(|(j, (blocked_row, residual_row))| {
                let row = j * width..(j + 1) * width;
                for h in &window {
                    for (b, d) in blocked_row.iter_mut().zip(&h.blocked_density[row.clone()]) {
                        *b += d;
                    }
                    for (r, d) in residual_row
                        .iter_mut()
                        .zip(&h.residual_density[row.clone()])
                    {
                        *r += d;
                    }
                }
            });
        let blocked_pool = Pool {
            radiance,
            brdf,
            density: &blocked_density,
        };
        let residual_pool = Pool {
            radiance,
            brdf: residual_brdf,
            density: &residual_density,
        };
        let mut estimates: Vec<Vec3> = (0..points.points().len())
            .into_par_iter()
            .map(|j| {
                let mut blocked = Vec3::ZERO;
                let mut residual = Vec3::ZERO;
                for h in &window {
                    let range = h.blocked_start[j] as usize..h.blocked_start[j + 1] as usize;
                    blocked_pool.add(
                        &h.blocked[range],
                        |t| target.split && target.shared.is_bright(t),
                        &mut blocked,
                    );
                    let range = h.residual_start[j] as usize..h.residual_start[j + 1] as usize;
                    residual_pool.add(
                        &h.residual[range],
                        |t| target.shared.is_bright(t),
                        &mut residual,
                    );
                }
                // Not clamped at 0: an unbiased estimate of radiance may fall below it.
                target.local[j] + residual - blocked
            })
            .collect();
        let input = FrameInput {
            env: &target.env,
            distribution: &self.no_distribution,
            position: t,
        };
        (
            image_of_estimates(points, &input, &mut estimates),
            target.stats,
        )
    }

    /// The frames whose lookahead has been seen (every held one when `all`), in order; drops the
    /// frames no later frame reaches.
    fn complete(&mut self, points: &ShadingPoints, all: bool) -> Vec<(RenderedFrame, RenderStats)> {
        self.advance(all, |s, t, last| s.estimate(points, t, last))
    }

    /// Moves [`Self::complete`]'s frames along, making each one's image with `emit` (given the
    /// frame and the last frame its window reaches), and drops the frames that no later frame
    /// reaches.
    fn advance<T>(&mut self, all: bool, mut emit: impl FnMut(&Self, u32, u32) -> T) -> Vec<T> {
        let mut out = Vec::new();
        let Some(newest) = self.held.back().map(|h| h.position) else {
            return out;
        };
        let lookahead = self.options.lookahead();
        while let Some(t) = self.next {
            if t > newest || (!all && t.saturating_add(lookahead) > newest) {
                break;
            }
            out.push(emit(self, t, newest.min(t.saturating_add(lookahead))));
            self.next = t.checked_add(1);
            let keep_from = t.saturating_add(1).saturating_sub(self.options.reach);
            while self.held.front().is_some_and(|h| h.position < keep_from) {
                self.held.pop_front();
            }
        }
        out
    }

    /// Takes frame `input` and returns the frames now complete, in order. Frames must come in
    /// sequence order with maps of one size; a frame that does not follow the last one (or whose
    /// map has another size) completes the held frames first and starts afresh.
    pub fn push(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        let mut out = self.receive(points, bvh, input);
        out.extend(self.complete(points, false));
        out
    }

    /// Observes frame `input` and holds it; returns the held frames that a break in the
    /// sequence completed first.
    fn receive(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        let size = (input.env.width(), input.env.height());
        let n_points = points.points().len();
        let last = self.last;
        let follows = last.is_some_and(|(position, last_size, last_points)| {
            position.checked_add(1) == Some(input.position) && last_size == size && {
                // The held frames' observations are indexed by their points; another set of
                // points (which a caller never passes within one sequence) cannot finish them.
                debug_assert_eq!(
                    last_points, n_points,
                    "one set of shading points a sequence"
                );
                last_points == n_points
            }
        });
        let mut out = Vec::new();
        if !follows {
            if last.is_some_and(|(_, _, p)| p == n_points) {
                out = self.finish(points);
            }
            self.held.clear();
            self.known.clear();
            self.next = Some(input.position);
        }
        // After `finish`, which forgets the last frame.
        self.last = Some((input.position, size, n_points));
        self.observe(points, bvh, input);
        out
    }

    /// Returns the frames still held (the end of the sequence) and forgets them.
    pub fn finish(&mut self, points: &ShadingPoints) -> Vec<(RenderedFrame, RenderStats)> {
        let out = self.complete(points, true);
        self.last = None;
        if self.peak_bytes > 0 {
            tracing::info!(
                "smoother: at most {:.1} MB of frames held",
                self.peak_bytes as f64 / 1e6
            );
        }
        self.held.clear();
        self.next = None;
        out
    }
}

/// One pooled sum's terms for a target frame: its radiance, the window's BRDF count and merged
/// density per texel.
struct Pool<'a> {
    radiance: &'a [Vec3],
    brdf: f32,
    density: &'a [f32],
}

impl Pool<'_> {
    /// Adds the observations' terms `value · L_t / M` to `sum`, leaving out those whose texel
    /// is outside the target's domain (`outside`).
    #[inline]
    fn add(&self, observations: &[Observation], outside: impl Fn(u32) -> bool, sum: &mut Vec3) {
        for o in observations {
            if outside(o.texel) {
                continue;
            }
            let g = o.value * self.radiance[o.texel as usize];
            if g == Vec3::ZERO {
                continue;
            }
            let m = self.brdf * o.pdf_brdf + self.density[o.texel as usize];
            if m > 0.0 {
                *sum += g / m;
            }
        }
    }
}

/// Per texel of `env`'s map, a frame's share of the merged densities ([`Held`]).
fn densities(shared: &SharedDirections, counts: Counts, env: &EnvFrame) -> (Vec<f32>, Vec<f32>) {
    let n = env.texels().len();
    let width = env.width() as usize;
    let (mut blocked, mut residual) = (vec![0.0f32; n], vec![0.0f32; n]);
    blocked
        .par_chunks_mut(width)
        .zip(residual.par_chunks_mut(width))
        .enumerate()
        .for_each(|(j, (b_row, r_row))| {
            for (i, (b, r)) in b_row.iter_mut().zip(r_row).enumerate() {
                let texel = (j * width + i) as u32;
                let rest = shared.rest_pdf(texel);
                *b = counts.env as f32 * rest + counts.bright as f32 * shared.bright_pdf(texel);
                *r = counts.residual_env as f32 * rest;
            }
        });
    (blocked, residual)
}

/// The densities a frame draws its directions from.
#[derive(Clone, Copy)]
enum Technique {
    /// The map without its bright texels.
    Rest,
    /// The bright texels alone.
    Bright,
    /// The BRDF.
    Brdf,
}

/// What one point observed in one frame.
#[derive(Default)]
struct PointObservations {
    local: Vec3,
    blocked: Vec<Observation>,
    residual: Vec<Observation>,
    rays: u64,
    evaluations: u64,
}

/// What a frame's observations read.
struct FrameContext<'a> {
    shared: &'a SharedDirections,
    env: &'a EnvFrame,
    bvh: &'a Bvh,
    seed: u32,
    position: u32,
    counts: Counts,
    split: bool,
    bright_rays: u32,
    reach: u32,
}

impl FrameContext<'_> {
    fn texel(&self, wi: Vec3) -> u32 {
        let (i, j) = direction_to_texel(wi, self.env.width(), self.env.height());
        j * self.env.width() + i
    }

    /// One point's observations; `base` is its `k_d Ê_t` and `known` its remembered bright
    /// texels.
    fn point(
        &self,
        p: &SurfacePoint,
        key: u32,
        base: Vec3,
        known: &mut Vec<Known>,
    ) -> PointObservations {
        let mut out = PointObservations::default();
        let mut terms = Vec::new();
        let bright = if self.split {
            let (light, rays) = self.sun_light(p, key, known, &mut terms);
            out.rays += rays;
            light
        } else {
            self.shared.bright_terms_by_texel(p, &mut terms)
        };
        out.evaluations += terms.len() as u64;
        out.local = base + bright;
        let c = self.counts;
        for k in 0..c.env + c.bright + c.brdf {
            let technique = if k < c.env {
                Technique::Rest
            } else if k < c.env + c.bright {
                Technique::Bright
            } else {
                Technique::Brdf
            };
            let Some((wi, f, cos, pdf_brdf)) = self.draw(p, technique, key, k) else {
                continue;
            };
            let value = f * cos;
            if luminance(value) <= 0.0 {
                continue;
            }
            out.rays += 1;
            if !visible(p, self.bvh, wi) {
                out.blocked.push(Observation {
                    texel: self.texel(wi),
                    value,
                    pdf_brdf,
                });
            }
        }
        if !p.material.is_lambertian() {
            self.residual(p, key, &mut out);
        }
        out
    }

    /// A direction of `technique` at `p` from the random numbers of sample `SAMPLE_OBSERVATION +
    /// sample`: the world direction, `f_r`, `cos θ` and the BRDF's sampling density there;
    /// `None` when the draw fails or the direction is below either horizon (a sample that
    /// still counts in its technique's `n` and adds 0).
    fn draw(
        &self,
        p: &SurfacePoint,
        technique: Technique,
        key: u32,
        sample: u32,
    ) -> Option<(Vec3, Vec3, f32, f32)> {
        let mut rng = SampleRng::new(self.seed, self.position, key, SAMPLE_OBSERVATION + sample);
        let (u, v) = (rng.next_vec2(), rng.next_vec2());
        let (wi, f, cos, pdf) = match technique {
            Technique::Brdf => {
                let b = p.material.sample(p.wo, u, v.x)?;
                (p.basis.to_world(b.wi), b.f, b.wi.z, b.pdf)
            }
            Technique::Rest | Technique::Bright => {
                let wi = if matches!(technique, Technique::Rest) {
                    self.shared.sample_rest(u)?.0
                } else {
                    self.shared.sample_bright(u)?.0
                };
                let local = p.basis.to_local(wi);
                if local.z <= 0.0 {
                    return None;
                }
                let (f, pdf) = p.material.eval_pdf(p.wo, local);
                (wi, f, local.z, pdf)
            }
        };
        (cos > 0.0 && wi.dot(p.geometric_normal) > 0.0).then_some((wi, f, cos, pdf))
    }

    /// The glossy residual's directions, `(f − k_d) cos θ` at each.
    fn residual(&self, p: &SurfacePoint, key: u32, out: &mut PointObservations) {
        let c = self.counts;
        let kd = p.material.lambertian_part();
        for k in 0..c.residual_env + c.residual_brdf {
            let technique = if k < c.residual_env {
                Technique::Rest
            } else {
                Technique::Brdf
            };
            out.evaluations += 1;
            let Some((wi, f, cos, pdf_brdf)) = self.draw(p, technique, key, RESIDUAL_OFFSET + k)
            else {
                continue;
            };
            let value = f * cos - kd * cos;
            if value != Vec3::ZERO {
                out.residual.push(Observation {
                    texel: self.texel(wi),
                    value,
                    pdf_brdf,
                });
            }
        }
    }

    /// `S_t`: the bright texels' light at `p` with the visibility of their shared directions
    /// remembered in `known` (module documentation), and the rays traced.
    fn sun_light(
        &self,
        p: &SurfacePoint,
        key: u32,
        known: &mut Vec<Known>,
        terms: &mut Vec<(u32, Vec3, Vec3)>,
    ) -> (Vec3, u64) {
        self.shared.bright_terms_by_texel(p, terms);
        let now = self.position;
        let mut next: Vec<Known> = Vec::with_capacity(terms.len());
        let mut light = Vec3::ZERO;
        let mut unknown: Vec<(u32, Vec3, Vec3)> = Vec::new();
        for &(t, wi, g) in terms.iter() {
            match known.binary_search_by_key(&t, |&(k, _, _)| k) {
                Ok(i) => {
                    next.push((t, known[i].1, now));
                    if known[i].1 {
                        light += g;
                    }
                }
                Err(_) => unknown.push((t, wi, g)),
            }
        }
        let mut rays = 0u64;
        // The brightest unknown texels are traced (a fixed order: by luminance, then texel).
        unknown.sort_by(|a, b| {
            luminance(b.2)
                .total_cmp(&luminance(a.2))
                .then(a.0.cmp(&b.0))
        });
        let traced = unknown.len().min(SUN_TEXELS_PER_FRAME);
        for &(t, wi, g) in &unknown[..traced] {
            rays += 1;
            let v = visible(p, self.bvh, wi);
            next.push((t, v, now));
            if v {
                light += g;
            }
        }
        // The rest by systematic sampling ∝ lum(g) with a fresh uniform (unbiased given the
        // texels known), whose traced texels are remembered too.
        let rest = &unknown[traced..];
        let total: Vec3 = rest.iter().map(|x| x.2).sum();
        let lum_total = luminance(total);
        if !rest.is_empty() && self.bright_rays > 0 && lum_total > 0.0 && lum_total.is_finite() {
            let sample = SAMPLE_OBSERVATION + FALLBACK_OFFSET;
            let offset = SampleRng::new(self.seed, self.position, key, sample).next_f32();
            let mut blocked = Vec3::ZERO;
            let lum = |k: usize| luminance(rest[k].2);
            systematic(
                rest.len(),
                lum,
                lum_total,
                self.bright_rays,
                offset,
                |k, step| {
                    let (t, wi, g) = rest[k];
                    let lum = luminance(g);
                    if lum.is_nan() || lum <= 0.0 {
                        return;
                    }
                    // A texel picked twice is traced once.
                    let v = match next.iter().find(|&&(x, _, _)| x == t) {
                        Some(&(_, v, _)) => v,
                        None => {
                            rays += 1;
                            let v = visible(p, self.bvh, wi);
                            next.push((t, v, now));
                            v
                        }
                    };
                    if !v {
                        blocked += g * (step / lum);
                    }
                },
            );
            light += total - blocked;
        }
        // Texels no longer bright are remembered for the reach (clouds pass, lights flicker).
        let since = now.saturating_sub(self.reach);
        let bright_now = |t: u32| terms.binary_search_by_key(&t, |&(x, _, _)| x).is_ok();
        next.extend(
            known
                .iter()
                .filter(|old| old.2 >= since && !bright_now(old.0)),
        );
        next.sort_unstable_by_key(|&(t, _, _)| t);
        *known = next;
        (light, rays)
    }
}

impl Estimator for Smoother {
    fn name(&self) -> &'static str {
        Method::Smoother.name()
    }

    /// The forward filter's (causal) image of this frame; the frame is also held for smoothing,
    /// but the smoothed frames come only from [`Estimator::submit`] and [`Estimator::drain`].
    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        let _ = self.receive(points, bvh, input);
        let t = input.position;
        let frame = self.estimate(points, t, t);
        // The smoothed frames are not wanted here: move along without making them.
        let _ = self.advance(false, |_, _, _| ());
        frame
    }

    fn submit(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        self.push(points, bvh, input)
    }

    fn drain(&mut self, points: &ShadingPoints, _bvh: &Bvh) -> Vec<(RenderedFrame, RenderStats)> {
        self.finish(points)
    }

    fn latency(&self) -> Option<u32> {
        Some(self.options.lookahead())
    }
}
