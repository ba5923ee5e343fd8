//! The two-filter smoother for recorded HDR video (`--method smoother`): a forward particle
//! filter, a backward one run over the frames in reverse, and a precision-weighted merge in which
//! each frame's observations count once (Briers, Doucet & Maskell 2010).
//!
//! ## Model
//! Per shading point and colour channel `c` the latent state is the frame's integral
//!
//! ```text
//! θ_{t,c} = ∫ f_c cos V L_{t,c} dω ,
//! ```
//!
//! the reflected radiance that every estimator renders. The scene, the camera and so `V` are
//! static; only the environment `L_t` changes, and it is *known*: the recorded frames are inputs
//! (controls), not observations. What is observed, at random, is visibility — the shadow rays a
//! filter traces in frame `t`.
//!
//! * **Transition.** `θ_t − θ_{t+1} = ∫ f cos V (L_t − L_{t+1}) dω` exactly. The change is
//!   estimated from the two recorded frames themselves, with its own random numbers and `R`
//!   shadow rays ([`SmootherOptions::transition_rays`]): the map's change is split into the mass
//!   that vanishes going back from `t + 1` to `t` and the mass that appears,
//!   `ΔL⁺ = (L_t − L_{t+1})⁺` and `ΔL⁻ = (L_{t+1} − L_t)⁺` per channel (the particle filter's
//!   persisting/appearing split, reversed), and each part is sampled from its own luminance
//!   distribution,
//!
//!   ```text
//!   D̂_{t+1→t} = (1/R⁺) Σ f cos V ΔL⁺ / p⁺  −  (1/R⁻) Σ f cos V ΔL⁻ / p⁻ ,
//!   ```
//!
//!   unbiased for `θ_t − θ_{t+1}` (each density is positive wherever its part is). Where a sun
//!   moves, `ΔL⁺` and `ΔL⁻` are its trailing and leading edges; each term is exact where those
//!   texels are wholly visible or wholly blocked from the point, so only a penumbra is left to
//!   chance. Where the map did not change, `D̂ = 0` without a ray.
//! * **Forward filter.** The particle filter [`ParticleFilter`] over frames `0…t`, with its own
//!   random numbers: its estimate `m_t` is unbiased for `θ_t` (to its `O(1/N)` self-normalisation
//!   term, measured within 0.5% in `tests/pf_bias.rs`) and uses the rays of frames `≤ t` only.
//! * **Backward information filter.** A second particle filter, with independent random numbers
//!   (its own seed), run from the last frame of the window down to `t + 1`, each frame's births
//!   and reweighting using the reversed split (`min(γ_t, γ_{t+1})` persists,
//!   `(γ_t − γ_{t+1})⁺` appears). It starts from the artificial prior of its initialisation (BIR
//!   at the window's last frame, which carries no information about the frames before it), and
//!   its estimate `b_{t+1}` uses the rays of frames `≥ t + 1` only. Predicted to frame `t`
//!   through the transition: `b_{t|t+1} = b_{t+1} + D̂_{t+1→t}`.
//! * **Merge.** By precision: `θ̂_t = (1 − λ_t) m_t + λ_t b_{t|t+1}` with
//!   `λ_t = P_b⁻¹ / (P_f⁻¹ + P_b⁻¹)`. Frame `t`'s rays enter through `m_t` alone, frames after
//!   `t` through `b` alone: every observation counts once. The last frame of a window has no
//!   backward part (`λ = 0`).
//!
//! ## The gains and why the result is unbiased
//! Any affine combination `Σ_s w_s (ŷ_s + D̂_{s→t})` with `Σ_s w_s = 1`, where `ŷ_s` is unbiased
//! for `θ_s`, `D̂_{s→t}` is unbiased for `θ_t − θ_s`, and the weights are fixed independently of
//! those estimates' random numbers, is unbiased for `θ_t`: its expectation is
//! `Σ_s w_s (θ_s + θ_t − θ_s) = θ_t`. The merge is such a combination with two terms. Its
//! gain `λ_t` comes from a *variance model* whose inputs are not random at all — the filters'
//! ages and the two maps — so it cannot correlate with any estimate:
//!
//! * a particle filter that has run `k` frames has relative precision
//!   `a(k) = 1 − ½ · 0.8^{k−1}` (its first frame, BIR, about half as precise as its steady state;
//!   the particles and the normaliser's carried residual reach their memory within about ten
//!   frames);
//! * the transition adds relative variance `q_t = (c_t / c₀)²`, where
//!   `c_t = Σ |ΔL| Ω / ½ Σ (L_t + L_{t+1}) Ω` is the relative L1 change of the map's luminance
//!   between the two frames and `c₀ = 0.1`: a still map adds nothing, a light switching
//!   (`c_t ≈ 0.3`) makes the backward part count about a tenth;
//! * `P_f⁻¹ = a(k_f)`, `P_b = 1 / a(k_b) + q_t`.
//!
//! The model sets only how much variance the merge removes, never its mean. Each channel is
//! clamped at 0 after the merge, as the filter itself does, which moves the mean only at
//! near-black points.
//!
//! ## Windows, latency and memory
//! With [`SmootherOptions::window`] `L`, the frames are taken in blocks of `L + 1`: the forward
//! filter runs over every frame as it arrives; when a block's last frame has been seen, the
//! backward filter runs down the block and the block's frames are written, the first of them
//! `L` frames late. A window of 0 is the forward filter alone: the same images as
//! `--method pf` with the same options, bit for bit. Without a window the whole sequence is one
//! block (offline). What the smoother holds per block frame: the forward estimate (12 bytes per
//! shading point) and the frame's environment map with its sampling distribution
//! ([`Smoother::bytes_per_window_frame`]); the two filters' particle state is that of two
//! particle filters.
//!
//! ## Budget
//! With a window, `--spp N` gives the forward filter `⌈N/2⌉` particles and the backward one
//! `max(1, ⌊N/2⌋)`; the transition traces up to `R` rays per point and frame. Every ray of both
//! filters and of the transition counts in [`RenderStats`], so `evaluate` compares the smoother
//! with the filter at equal total rays.
//!
//! Random numbers: the forward filter's are the particle filter's ((seed, position, point,
//! sample)); the backward filter's are keyed by its own seed [`backward_seed`] and the frame key
//! `2³¹ + (2³¹ − 1 − position)`, so that it meets every frame with positions increasing; the
//! transition's by (seed, position of `t`, point, [`SAMPLE_TRANSITION`] + s), a sample range no
//! stream of the filter uses. All are keyed by the shading point's global index, so an image
//! does not depend on thread scheduling.
//!
//! ## References
//! - M. Briers, A. Doucet, S. Maskell, "Smoothing algorithms for state-space models", Annals of
//!   the Institute of Statistical Mathematics 62(1), 2010 (the two-filter smoother with an
//!   artificial prior).
//! - D. C. Fraser, J. E. Potter, "The optimum linear smoother as a combination of two optimum
//!   linear filters", IEEE Trans. Automatic Control 14(4), 1969 (the precision-weighted merge).

use super::particle_filter::ParticleFilter;
use super::{
    Estimator, EstimatorConfig, FrameInput, Method, PointEstimate, RenderStats, ShadingPoint,
    ShadingPoints, SurfacePoint, render_points, visible,
};
use crate::estimator::particle_filter::kernel::f_cos;
use crate::frame::{EnvFrame, RenderedFrame, luminance};
use crate::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use crate::sampling::latlong::row_solid_angle;
use crate::sampling::rng::SampleRng;
use crate::scene::bvh::Bvh;
use glam::Vec3;
use rayon::prelude::*;

/// The smoother's options.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SmootherOptions {
    /// The lookahead `L` in frames: frames are smoothed in blocks of `L + 1` and each is written
    /// once the block's last frame has been seen (0: the forward filter alone; `None`: the whole
    /// sequence, offline).
    pub window: Option<u32>,
    /// Shadow rays per point and frame for the transition estimate (default 2, at most 64).
    pub transition_rays: u32,
}

impl Default for SmootherOptions {
    fn default() -> Self {
        SmootherOptions {
            window: None,
            transition_rays: 2,
        }
    }
}

impl SmootherOptions {
    /// The most shadow rays per point and frame for the transition.
    pub const MAX_TRANSITION_RAYS: u32 = 64;
}

/// The first `sample` key of the transition's random numbers: apart from the particle filter's
/// streams (`0..M`, `2³⁰ + i`, `2³¹ + j`, the normaliser's `3·2³⁰ + …` and the top of the range).
pub const SAMPLE_TRANSITION: u32 = 5 << 29;
/// The backward filter's frame keys start here (`2³¹ + (2³¹ − 1 − position)`).
const BACKWARD_FRAMES: u32 = u32::MAX;
/// The scale of the map's relative change at which the transition's variance equals a filter's.
const CHANGE_SCALE: f32 = 0.1;

/// The backward filter's seed: a fixed function of the run's seed, so that its random numbers —
/// the normaliser's common ones included — are independent of the forward filter's.
pub fn backward_seed(seed: u32) -> u32 {
    seed.wrapping_mul(0x9E37_79B9).rotate_left(13) ^ 0x5A0C_7E11
}

/// The relative precision of a particle filter that has run `frames` frames (module
/// documentation, "The gains").
fn filter_precision(frames: u32) -> f32 {
    1.0 - 0.5 * 0.8f32.powi(frames.max(1) as i32 - 1)
}

/// One frame held until its block is smoothed.
struct Held {
    env: EnvFrame,
    distribution: EnvDistribution,
    position: u32,
    /// The forward filter's estimate per shading point.
    forward: Vec<Vec3>,
    /// Frames the forward filter had run, this one included.
    forward_frames: u32,
    /// The forward filter's work in this frame.
    stats: RenderStats,
}

/// The change between two frames, `ΔL⁺ = (L_t − L_{t+1})⁺` and `ΔL⁻ = (L_{t+1} − L_t)⁺`, with
/// their distributions (`None` where a part has no mass).
struct Transition {
    vanishing: Option<EnvDistribution>,
    appearing: Option<EnvDistribution>,
    /// The relative L1 change of the luminance, `c_t`.
    change: f32,
}

impl Transition {
    /// The change from `later` back to `earlier`; `None` when their sizes differ.
    fn between(earlier: &EnvFrame, later: &EnvFrame) -> Option<Transition> {
        let (w, h) = (earlier.width(), earlier.height());
        if (later.width(), later.height()) != (w, h) {
            return None;
        }
        let n = (w * h) as usize;
        let mut plus = vec![Vec3::ZERO; n];
        let mut minus = vec![Vec3::ZERO; n];
        let clean = |v: Vec3| {
            Vec3::new(
                if v.x.is_finite() { v.x.max(0.0) } else { 0.0 },
                if v.y.is_finite() { v.y.max(0.0) } else { 0.0 },
                if v.z.is_finite() { v.z.max(0.0) } else { 0.0 },
            )
        };
        let (changed, total) = plus
            .par_chunks_mut(w as usize)
            .zip(minus.par_chunks_mut(w as usize))
            .enumerate()
            .map(|(j, (p_row, m_row))| {
                let omega = row_solid_angle(j as u32, h) as f64;
                let (a, b) = (earlier.row(j as u32), later.row(j as u32));
                let (mut changed, mut total) = (0.0f64, 0.0f64);
                for i in 0..w as usize {
                    let (x, y) = (clean(a[i]), clean(b[i]));
                    let d = x - y;
                    p_row[i] = d.max(Vec3::ZERO);
                    m_row[i] = (-d).max(Vec3::ZERO);
                    changed += (luminance(p_row[i]) + luminance(m_row[i])) as f64 * omega;
                    total += 0.5 * (luminance(x) + luminance(y)) as f64 * omega;
                }
                (changed, total)
            })
            .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        let options = EnvDistributionOptions {
            sampler: SamplerKind::Alias,
            compensated: false,
        };
        let part = |texels: Vec<Vec3>| {
            let d = EnvDistribution::from_frame(
                EnvFrame::new(earlier.number, earlier.time, w, h, texels),
                options,
            );
            (d.integral() > 0.0 && d.integral().is_finite()).then_some(d)
        };
        Some(Transition {
            vanishing: part(plus),
            appearing: part(minus),
            change: if total > 0.0 {
                (changed / total) as f32
            } else if changed > 0.0 {
                f32::INFINITY
            } else {
                0.0
            },
        })
    }

    /// Whether nothing changed.
    fn is_still(&self) -> bool {
        self.vanishing.is_none() && self.appearing.is_none()
    }

    /// `D̂ = θ_t − θ_{t+1}` at `p` (module documentation) with `rays` shadow rays at most, and
    /// the rays traced.
    fn estimate(
        &self,
        p: &SurfacePoint,
        bvh: &Bvh,
        rays: u32,
        rng: impl Fn(u32) -> SampleRng,
    ) -> (Vec3, u32) {
        let (v, a) = (&self.vanishing, &self.appearing);
        let (n_v, n_a) = match (v, a) {
            (Some(_), Some(_)) => (rays.div_ceil(2).max(1), (rays / 2).max(1)),
            (Some(_), None) => (rays.max(1), 0),
            (None, Some(_)) => (0, rays.max(1)),
            (None, None) => return (Vec3::ZERO, 0),
        };
        let mut traced = 0u32;
        let mut part = |d: &EnvDistribution, count: u32, first: u32| {
            let mut sum = Vec3::ZERO;
            for s in 0..count {
                let sample = d.sample(rng(first + s).next_vec2());
                let fc = f_cos(p, sample.direction);
                if !(sample.pdf > 0.0) || luminance(fc) <= 0.0 {
                    continue;
                }
                traced += 1;
                if visible(p, bvh, sample.direction) {
                    sum += fc * sample.radiance / sample.pdf;
                }
            }
            sum / count as f32
        };
        let mut d = Vec3::ZERO;
        if let Some(v) = v {
            d += part(v, n_v, 0);
        }
        if let Some(a) = a {
            d -= part(a, n_a, n_v);
        }
        (d, traced)
    }
}

/// The two-filter smoother (`--method smoother`; module documentation).
pub struct Smoother {
    config: EstimatorConfig,
    options: SmootherOptions,
    forward: ParticleFilter,
    /// The frames of the current block, oldest first.
    held: Vec<Held>,
    /// The forward filter's position of the last frame and frames run since it started.
    last_position: Option<u32>,
    forward_frames: u32,
    /// The forward filter's work in the last frame.
    last_forward_stats: RenderStats,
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
    /// A smoother with `config.spp` particles in all (shared by the two filters, module
    /// documentation "Budget"), the particle filter's options `config.pf` and the smoother's
    /// `config.smoother`.
    pub fn new(config: EstimatorConfig) -> Self {
        let mut options = config.smoother;
        options.transition_rays = options
            .transition_rays
            .min(SmootherOptions::MAX_TRANSITION_RAYS);
        let forward_spp = if options.window == Some(0) {
            config.spp
        } else {
            config.spp.div_ceil(2)
        };
        Smoother {
            config,
            options,
            forward: ParticleFilter::new(EstimatorConfig {
                spp: forward_spp,
                ..config
            }),
            held: Vec::new(),
            last_position: None,
            forward_frames: 0,
            last_forward_stats: RenderStats::default(),
        }
    }

    /// The options in use.
    pub fn options(&self) -> &SmootherOptions {
        &self.options
    }

    /// The bytes held per block frame: 12 per shading point (the forward estimate) and the
    /// environment map with its sampling distribution at `env_texels` texels (about 24 bytes per
    /// texel: the map, its copy in the distribution and the alias tables).
    pub fn bytes_per_window_frame(points: u64, env_texels: u64) -> u64 {
        points * size_of::<Vec3>() as u64 + env_texels * (2 * size_of::<Vec3>() as u64 + 12)
    }

    /// The frames a block holds before it is smoothed (`None`: unbounded).
    fn block_len(&self) -> Option<usize> {
        self.options.window.map(|l| l as usize + 1)
    }

    /// Takes frame `input` and returns the frames now complete, in order: with a window of 0
    /// this frame (the forward filter's image), else nothing until a block is full, then the
    /// whole block. Frames must come in sequence order; a position that does not follow the last
    /// one smooths the held block and starts afresh.
    pub fn push(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        if self.options.window == Some(0) {
            return vec![self.forward.render(points, bvh, input)];
        }
        let mut out = Vec::new();
        if self
            .last_position
            .is_some_and(|last| input.position <= last)
        {
            out = self.finish(points, bvh);
        }
        self.forward_frames = if self.last_position.is_some_and(|l| input.position > l) {
            self.forward_frames + 1
        } else {
            1
        };
        self.last_position = Some(input.position);
        let stats = self.forward.advance(points.points(), bvh, input);
        self.last_forward_stats = stats;
        self.held.push(Held {
            env: input.env.clone(),
            distribution: input.distribution.clone(),
            position: input.position,
            forward: self.forward.estimates().to_vec(),
            forward_frames: self.forward_frames,
            stats,
        });
        if self.block_len().is_some_and(|n| self.held.len() >= n) {
            out.extend(self.smooth_block(points, bvh));
        }
        out
    }

    /// Smooths and returns the frames still held (the end of the sequence).
    pub fn finish(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        self.smooth_block(points, bvh)
    }

    /// Runs the backward filter down the held block and merges; empties the block.
    fn smooth_block(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        let held = std::mem::take(&mut self.held);
        let k = held.len();
        if k == 0 {
            return Vec::new();
        }
        let backward_spp = (self.config.spp / 2).max(1);
        let mut backward = ParticleFilter::new(EstimatorConfig {
            spp: backward_spp,
            seed: backward_seed(self.config.seed),
            ..self.config
        });
        let mut out: Vec<Option<(RenderedFrame, RenderStats)>> = (0..k).map(|_| None).collect();
        // The backward filter's estimate at frame i + 1 and the frames it had run by then.
        let mut next: Option<(Vec<Vec3>, u32)> = None;
        for i in (0..k).rev() {
            let h = &held[i];
            let input = FrameInput {
                env: &h.env,
                distribution: &h.distribution,
                position: h.position,
            };
            let mut stats = h.stats;
            let merged = match (&next, i + 1 < k) {
                (Some((b, b_frames)), true) => {
                    let (m, work) = self.merge(points, bvh, &input, &held[i + 1].env, h, b, *b_frames);
                    stats += work;
                    m
                }
                _ => h.forward.clone(),
            };
            if i > 0 {
                let back_input = FrameInput {
                    position: BACKWARD_FRAMES - 1 - h.position.min(i32::MAX as u32),
                    ..input
                };
                let work = backward.advance(points.points(), bvh, &back_input);
                // The same surface points: only the work counts.
                stats.shadow_rays += work.shadow_rays;
                stats.shading_samples += work.shading_samples;
                let frames = next.as_ref().map_or(1, |(_, f)| f + 1);
                next = Some((backward.estimates().to_vec(), frames));
            }
            let (frame, _) = render_points::<()>(points, &input, |_, index, _| PointEstimate {
                radiance: merged[index as usize],
                ..PointEstimate::default()
            });
            out[i] = Some((frame, stats));
        }
        out.into_iter().flatten().collect()
    }

    /// The merge at frame `h` of the forward estimate with the backward estimate `b` of the
    /// frame after it (`later`), predicted back through the transition.
    #[allow(clippy::too_many_arguments)]
    fn merge(
        &self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
        later: &EnvFrame,
        h: &Held,
        b: &[Vec3],
        backward_frames: u32,
    ) -> (Vec<Vec3>, RenderStats) {
        let Some(transition) = Transition::between(input.env, later) else {
            return (h.forward.clone(), RenderStats::default());
        };
        let q = (transition.change / CHANGE_SCALE).powi(2);
        let precision_f = filter_precision(h.forward_frames);
        let precision_b = if q.is_finite() {
            1.0 / (1.0 / filter_precision(backward_frames) + q)
        } else {
            0.0
        };
        let lambda = precision_b / (precision_f + precision_b);
        let rays = self.options.transition_rays;
        let (seed, position) = (self.config.seed, input.position);
        let still = transition.is_still();
        let results: Vec<(Vec3, u32)> = points
            .points()
            .par_iter()
            .enumerate()
            .map(|(index, p)| {
                let ShadingPoint::Surface(s) = p else {
                    return (Vec3::ZERO, 0);
                };
                let m = h.forward[index];
                if lambda <= 0.0 {
                    return (m, 0);
                }
                let (d, traced) = if still || rays == 0 {
                    (Vec3::ZERO, 0)
                } else {
                    transition.estimate(s, bvh, rays, |sample| {
                        SampleRng::new(seed, position, index as u32, SAMPLE_TRANSITION + sample)
                    })
                };
                let merged = (1.0 - lambda) * m + lambda * (b[index] + d);
                (merged.max(Vec3::ZERO), traced)
            })
            .collect();
        let mut stats = RenderStats::default();
        let merged = results
            .into_iter()
            .map(|(v, traced)| {
                stats.shadow_rays += traced as u64;
                stats.shading_samples += traced as u64;
                v
            })
            .collect();
        (merged, stats)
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
        if self.options.window == Some(0) {
            return self.forward.render(points, bvh, input);
        }
        let _ = self.push(points, bvh, input);
        let forward = self.forward.estimates();
        let (frame, _) = render_points::<()>(points, input, |_, index, _| PointEstimate {
            radiance: forward[index as usize],
            ..PointEstimate::default()
        });
        (frame, self.last_forward_stats)
    }

    fn submit(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        self.push(points, bvh, input)
    }

    fn drain(&mut self, points: &ShadingPoints, bvh: &Bvh) -> Vec<(RenderedFrame, RenderStats)> {
        self.finish(points, bvh)
    }

    fn latency(&self) -> Option<u32> {
        self.options.window
    }
}

