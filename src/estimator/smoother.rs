//! The two-filter smoother for recorded HDR video (`--method smoother`): the particle filter's
//! estimates as observations, a forward Kalman filter and a backward information filter over
//! them through an unbiased estimate of the change between frames, and a precision-weighted merge
//! in which each frame's observation counts once (Briers, Doucet & Maskell 2010).
//!
//! ## Model
//! Per shading point and colour channel `c` the latent state is the frame's integral
//!
//! ```text
//! θ_{t,c} = ∫ f_c cos V L_{t,c} dω ,
//! ```
//!
//! the reflected radiance every estimator renders. The scene, the camera and so `V` are static;
//! only the environment `L_t` changes, and it is *known*: the recorded frames are inputs, not
//! observations.
//!
//! * **Observations.** `y_t`, the particle filter's estimate of frame `t` ([`ParticleFilter`],
//!   run forward over the sequence with the run's seed): unbiased for `θ_t` to its `O(1/N)`
//!   self-normalisation term (measured within 0.5% in `tests/pf_bias.rs`).
//! * **Transition.** `θ_t − θ_{t+1} = ∫ f cos V (L_t − L_{t+1}) dω` exactly. The change
//!   `D_t` is estimated from the two recorded frames themselves, with its own random numbers and
//!   `R` shadow rays ([`SmootherOptions::transition_rays`]): the map's change is split into the
//!   mass that vanishes from `t` to `t + 1` and the mass that appears,
//!   `ΔL⁺ = (L_t − L_{t+1})⁺` and `ΔL⁻ = (L_{t+1} − L_t)⁺` per channel (the particle filter's
//!   persisting/appearing split, and reversed for the backward pass), each part sampled from
//!   its own luminance distribution:
//!
//!   ```text
//!   D̂_t = (1/R⁺) Σ f cos V ΔL⁺ / p⁺  −  (1/R⁻) Σ f cos V ΔL⁻ / p⁻
//!   ```
//!
//!   (with one ray, one part picked by its share of the changed mass and weighted by the inverse
//!   of that share). It is unbiased for `θ_t − θ_{t+1}`: each density is positive wherever its
//!   part is. Where a sun moves, `ΔL⁺` and `ΔL⁻` are its trailing and leading edges, and each
//!   term is exact where those texels are wholly visible or wholly blocked from the point; where
//!   the map did not change, `D̂ = 0` without a ray.
//! * **Variances, from independent pilots.** The image's probes
//!   ([`ShadingPoints::probes`]: one surface point in each run of 32 keys, at an offset of its
//!   own, or about 8192 of them in a larger image) are pilot points, where two more particle filters run with seeds of their
//!   own ([`pilot_seed`]) and two more transition estimates are drawn with random numbers of
//!   their own. Half the mean squared luminance difference of the two replicates over the pilot
//!   points estimates the variance of one: `R_t` for the filter in frame `t`, `Q_t` for the
//!   transition from `t` to `t + 1` (drawn first: a transition with `Q_t` above
//!   [`MAX_TRANSITION_VARIANCE`] `R_t` is not traced at all, and the filters are not predicted
//!   through it). The pilots' rays count in the budget (at most about `2/32` of the whole image's
//!   filter work, which every tile of it runs too). The gains are one set per frame for the
//!   whole image, the same in every tile of it.
//! * **Forward Kalman filter** (causal, carried from block to block):
//!   `m_{t|t−1} = m_{t−1} − D̂_{t−1}`, `P_{t|t−1} = P_{t−1} + Q_{t−1}`, gain
//!   `K_t = P_{t|t−1} / (P_{t|t−1} + R_t)`, `m_t = m_{t|t−1} + K_t (y_t − m_{t|t−1})`,
//!   `P_t = (1 − K_t) P_{t|t−1}`; it holds `y_0 … y_t`.
//! * **Backward information filter**, from the last frame `e` of the block down, started from
//!   an artificial prior of zero precision (so its first update is `y_e` alone):
//!   `b_{s|s+1} = b_{s+1} + D̂_s`, `B_{s|s+1} = B_{s+1} + Q_s`, then the update with `y_s` as
//!   above. Predicted to frame `t`, `b_{t|t+1}` holds `y_{t+1} … y_e` only.
//! * **Merge** by precision: `θ̂_t = (P_t⁻¹ m_t + B_{t|t+1}⁻¹ b_{t|t+1}) / (P_t⁻¹ + B_{t|t+1}⁻¹)`.
//!   Frame `t`'s observation enters through `m_t` alone, every later one through `b` alone:
//!   each counts once. The last frame of a block has no backward part.
//!
//! Why the filter's estimates as observations rather than independent per-frame estimates: per
//! ray, the filter's estimate is far more precise than any per-frame one (on `sun-slow`,
//! RMSE² × rays is 0.0105 for the filter against 0.64 for MIS), because its particles carry the
//! visibility they found from frame to frame; observations of MIS quality would add almost
//! nothing to it. The price: the filter's errors are strongly correlated from frame to frame
//! (its particles persist; the pilots' differences give a correlation of about 0.9 between
//! consecutive frames on `sun-slow` at 30 particles), which the model ignores, so a mean over
//! frames removes less of them than the gains expect; the merge gains mainly in flicker (README,
//! "The smoother"). (Counting the observations with the variance of a mean of correlated terms,
//! `R (1 + ρ)/(1 − ρ)`, was tried: it leans on the transitions so much that their noise doubled
//! the error on `lights`.)
//!
//! ## Why the result is unbiased
//! Any affine combination `Σ_s w_s (ŷ_s + D̂_{s→t})` with `Σ_s w_s = 1`, where `ŷ_s` is unbiased
//! for `θ_s`, `D̂_{s→t}` is unbiased for `θ_t − θ_s`, and the weights are fixed independently of
//! those estimates' random numbers, is unbiased for `θ_t`: its expectation is
//! `Σ_s w_s (θ_s + θ_t − θ_s) = θ_t`. The forward filter, the backward filter and the merge are
//! such combinations (by induction: `m_{t|t−1}` and `b_{t|t+1}` are unbiased for `θ_t`, and
//! each update and the merge is a convex combination of two estimates of `θ_t`). Their gains
//! come from the pilots' variances, whose random numbers (the pilot filters' seeds, the pilot
//! transitions' sample range) are used nowhere in the estimates, and from the maps; so no gain
//! can correlate with an estimate, and the variances set only how much error the merge removes,
//! never its mean. The transition's random numbers are its own, so `D̂` is unbiased whatever the
//! observations did. Each channel is clamped at 0 after the merge (and only there), as the
//! filter itself does, which moves the mean only at near-black points.
//!
//! ## Windows, latency and memory
//! With [`SmootherOptions::window`] `L`, the frames are taken in blocks of `L + 1`: the filter
//! runs over every frame as it arrives; when a block's last frame has been seen, the block is
//! smoothed and its frames are written, the first of them `L` frames late. A window of 0 is the
//! filter alone: the same images as `--method pf` with the same options, bit for bit. Without
//! a window the whole sequence is one block (offline). Per held frame the smoother keeps the
//! filter's estimate (12 bytes per shading point) and the environment map (12 bytes per
//! texel); smoothing a block adds, for its duration, the transitions and the forward filter's
//! means (24 bytes per shading point per frame; [`Smoother::bytes_per_window_frame`]) and two
//! difference maps with their sampling tables. Between blocks it carries the forward filter's
//! last mean and map.
//!
//! ## Budget
//! `--spp N` gives the filter its `N` particles; the transitions trace up to `R` more rays per
//! point and frame, and the pilots at most about `2/32` of the whole image's filter work (in every tile). Every ray counts in
//! [`RenderStats`], so `evaluate` compares the smoother with the filter at equal total rays.
//!
//! Random numbers: the filter's are the particle filter's (seed, position, point, sample); the
//! transition from frame `t` to `t + 1` draws from (seed, position of `t`, point,
//! [`SAMPLE_TRANSITION`] + s), a sample range that no stream of the filter uses, and its pilot
//! replicates from `+ 256 + s` and `+ 512 + s`, keyed by the shading point's global index; the
//! pilot filters by their own seeds and the pilot's position in the list of pilots. Nothing
//! depends on thread scheduling, nor on the region rendered: a tile (`render --tile`) runs the
//! whole image's pilots, draws its points' numbers by their keys and makes the single-process
//! render's pixels bit for bit.
//!
//! ## References
//! - M. Briers, A. Doucet, S. Maskell, "Smoothing algorithms for state-space models", Annals of
//!   the Institute of Statistical Mathematics 62(1), 2010 (the two-filter smoother with an
//!   artificial prior).
//! - D. C. Fraser, J. E. Potter, "The optimum linear smoother as a combination of two optimum
//!   linear filters", IEEE Trans. Automatic Control 14(4), 1969 (the precision-weighted merge).

use super::particle_filter::ParticleFilter;
use super::{
    Estimator, EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoint, ShadingPoints,
    SurfacePoint, image_of_estimates, visible,
};
use crate::estimator::particle_filter::kernel::f_cos;
use crate::frame::{EnvFrame, RenderedFrame, luminance};
use crate::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use crate::sampling::rng::SampleRng;
use crate::scene::bvh::Bvh;
use glam::Vec3;
use rayon::prelude::*;

/// The smoother's options.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SmootherOptions {
    /// The lookahead `L` in frames: frames are smoothed in blocks of `L + 1` and each is written
    /// once the block's last frame has been seen (0: the filter alone; `None`: the whole
    /// sequence, offline).
    pub window: Option<u32>,
    /// Shadow rays per point and frame for the transition estimate (default 2, at most 64; 0 is
    /// taken as 1).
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
/// The transition's part choice with a single ray (after the samples' own keys).
const CHOICE_SAMPLE: u32 = 2 * SmootherOptions::MAX_TRANSITION_RAYS;

/// The pilot transition replicates' sample keys start at `SAMPLE_TRANSITION + PILOT_SAMPLES · (k + 1)`.
const PILOT_SAMPLES: u32 = 256;
/// A transition whose variance exceeds this many times the observations' (from the pilots) is
/// not traced, and the filters are not predicted through it.
pub const MAX_TRANSITION_VARIANCE: f64 = 0.5;

/// The seed of pilot filter `k`: a fixed function of the run's seed, so that the pilots' random
/// numbers — the normaliser's common ones included — are independent of the filter's and of each
/// other's.
pub fn pilot_seed(seed: u32, k: u32) -> u32 {
    (seed ^ 0x5A0C_7E11)
        .wrapping_mul(0x9E37_79B9)
        .rotate_left(13 + 6 * k)
        .wrapping_add(0x632B_E5AB_u32.wrapping_mul(k + 1))
}

/// One frame held until its block is smoothed.
struct Held {
    env: EnvFrame,
    position: u32,
    /// The filter's estimate per shading point, `y_t`.
    observation: Vec<Vec3>,
    /// The two pilot filters' estimates at the pilot points.
    pilot: [Vec<Vec3>; 2],
    /// The filter's work in this frame (the pilots' rays included).
    stats: RenderStats,
}

/// The pilot points (the image's probes, [`ShadingPoints::probes`]) and the two independent particle filters run there, whose differences
/// measure the filter's variance.
struct Pilots {
    points: Vec<SurfacePoint>,
    /// Their keys (indices among the whole image's points).
    indices: Vec<u32>,
    filters: [ParticleFilter; 2],
}

impl Pilots {
    fn new(points: &ShadingPoints, config: &EstimatorConfig) -> Pilots {
        let (indices, points): (Vec<u32>, Vec<SurfacePoint>) =
            points.probes().iter().copied().unzip();
        let filter = |k: u32| {
            ParticleFilter::new(EstimatorConfig {
                seed: pilot_seed(config.seed, k),
                ..*config
            })
        };
        Pilots {
            points,
            indices,
            filters: [filter(0), filter(1)],
        }
    }
}

/// Half the mean squared luminance difference of two independent replicates over the pilot
/// points: an unbiased estimate of one replicate's variance, averaged over the points.
fn pilot_variance(a: &[Vec3], b: &[Vec3]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return 0.0;
    }
    let sum: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (luminance(*x - *y) as f64).powi(2))
        .sum();
    0.5 * sum / n as f64
}

/// The forward Kalman filter's state at the last frame of the previous block.
struct Carried {
    env: EnvFrame,
    position: u32,
    mean: Vec<Vec3>,
    variance: f64,
}

/// The change between two frames, `ΔL⁺ = (L_t − L_{t+1})⁺` and `ΔL⁻ = (L_{t+1} − L_t)⁺`, with
/// their distributions (`None` where a part has no mass).
struct Transition {
    vanishing: Option<EnvDistribution>,
    appearing: Option<EnvDistribution>,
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
        plus.par_chunks_mut(w as usize)
            .zip(minus.par_chunks_mut(w as usize))
            .enumerate()
            .for_each(|(j, (p_row, m_row))| {
                let (a, b) = (earlier.row(j as u32), later.row(j as u32));
                for i in 0..w as usize {
                    let d = clean(a[i]) - clean(b[i]);
                    p_row[i] = d.max(Vec3::ZERO);
                    m_row[i] = (-d).max(Vec3::ZERO);
                }
            });
        let options = EnvDistributionOptions {
            sampler: SamplerKind::Alias,
            compensated: false,
            cosine: false,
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
        let (mut v, mut a) = (self.vanishing.as_ref(), self.appearing.as_ref());
        // With one ray and both parts: one part, picked with probability by its share of the
        // map's changed mass and weighted by its inverse (unbiased).
        let mut scale = (1.0f32, 1.0f32);
        if let (1, Some(dv), Some(da)) = (rays, v, a) {
            let share = dv.integral() / (dv.integral() + da.integral());
            if rng(CHOICE_SAMPLE).next_f32() < share {
                (a, scale.0) = (None, 1.0 / share);
            } else {
                (v, scale.1) = (None, 1.0 / (1.0 - share));
            }
        }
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
                if sample.pdf.is_nan() || sample.pdf <= 0.0 || luminance(fc) <= 0.0 {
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
            d += scale.0 * part(v, n_v, 0);
        }
        if let Some(a) = a {
            d -= scale.1 * part(a, n_a, n_v);
        }
        (d, traced)
    }
}

/// The two-filter smoother (`--method smoother`; module documentation).
pub struct Smoother {
    config: EstimatorConfig,
    options: SmootherOptions,
    filter: ParticleFilter,
    /// The frames of the current block, oldest first.
    held: Vec<Held>,
    /// The position of the last frame.
    last_position: Option<u32>,
    /// The pilot points and filters (made at the first frame).
    pilots: Option<Pilots>,
    /// The filter's work in the last frame.
    last_filter_stats: RenderStats,
    /// The forward Kalman filter's state at the end of the previous block.
    carry: Option<Carried>,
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
    /// A smoother over a particle filter with `config.spp` particles and the options
    /// `config.pf`, with the smoother's options `config.smoother`.
    pub fn new(config: EstimatorConfig) -> Self {
        let mut options = config.smoother;
        options.transition_rays = options
            .transition_rays
            .clamp(1, SmootherOptions::MAX_TRANSITION_RAYS);
        Smoother {
            config,
            options,
            filter: ParticleFilter::new(config),
            held: Vec::new(),
            last_position: None,
            pilots: None,
            last_filter_stats: RenderStats::default(),
            carry: None,
            no_distribution: EnvDistribution::new(&EnvFrame::constant(1, 1, Vec3::ONE)),
        }
    }

    /// The options in use.
    pub fn options(&self) -> &SmootherOptions {
        &self.options
    }

    /// The most bytes held per frame of the window, for `points` shading points and an
    /// environment of `env_texels` texels: 36 per shading point (the filter's estimate, and while
    /// a block is smoothed its transition and forward mean) and 12 per texel (the map). Not
    /// included: the pilots' estimates (24 bytes per probe and frame), and, once per run, the
    /// map and mean carried between blocks and the two difference maps with their tables.
    pub fn bytes_per_window_frame(points: u64, env_texels: u64) -> u64 {
        points * Self::BYTES_PER_POINT + env_texels * Self::BYTES_PER_TEXEL
    }

    /// The bytes per shading point and held frame (module documentation, "Windows").
    pub const BYTES_PER_POINT: u64 = 3 * size_of::<Vec3>() as u64;
    /// The bytes per environment texel and held frame.
    pub const BYTES_PER_TEXEL: u64 = size_of::<Vec3>() as u64;

    /// The frames a block holds before it is smoothed (`None`: unbounded).
    fn block_len(&self) -> Option<usize> {
        self.options.window.map(|l| l as usize + 1)
    }

    /// Takes frame `input` and returns the frames now complete, in order: with a window of 0
    /// this frame (the filter's image), else nothing until a block is full, then the whole
    /// block. Frames must come in sequence order; a position that does not follow the last one
    /// smooths the held block first and starts the filter afresh.
    pub fn push(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        if self.options.window == Some(0) {
            return vec![self.filter.render(points, bvh, input)];
        }
        let follows = self.last_position.is_some_and(|l| input.position > l);
        let mut out = Vec::new();
        if !follows {
            out = self.finish(points, bvh);
            self.carry = None;
        }
        if !follows || self.pilots.is_none() {
            self.pilots = Some(Pilots::new(points, &self.config));
        }
        self.last_position = Some(input.position);
        let mut stats = self.filter.advance(points, bvh, input);
        self.last_filter_stats = stats;
        let Pilots {
            points: pilot_points,
            filters,
            ..
        } = self.pilots.as_mut().expect("made above");
        let pilot = filters.each_mut().map(|f| {
            let (y, work) = f.render_surface_points(pilot_points, bvh, input);
            stats.shadow_rays += work.shadow_rays;
            stats.shading_samples += work.shading_samples;
            y
        });
        self.held.push(Held {
            env: input.env.clone(),
            position: input.position,
            observation: self.filter.estimates().to_vec(),
            pilot,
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

    /// `D̂ = θ_a − θ_b` per shading point between consecutive frames `a` (with its position)
    /// and `b` with its variance `Q` from the pilots, and the work. `None` where the maps' sizes
    /// differ, and — without tracing the transition's rays — where `Q` exceeds
    /// [`MAX_TRANSITION_VARIANCE`] times `r`, the observations' variance, so that a prediction
    /// through it would count for little.
    fn transition(
        &self,
        points: &ShadingPoints,
        bvh: &Bvh,
        (a, position): (&EnvFrame, u32),
        b: &EnvFrame,
        r: f64,
    ) -> (Option<(Vec<Vec3>, f64)>, RenderStats) {
        let mut stats = RenderStats::default();
        let Some(transition) = Transition::between(a, b) else {
            return (None, stats);
        };
        let mut count = |traced: u32| {
            stats.shadow_rays += u64::from(traced);
            stats.shading_samples += u64::from(traced);
        };
        if transition.is_still() {
            return (Some((vec![Vec3::ZERO; points.points().len()], 0.0)), stats);
        }
        let (rays, seed) = (self.options.transition_rays, self.config.seed);
        let estimate = |s: &SurfacePoint, index: u32, first: u32| {
            transition.estimate(s, bvh, rays, |sample| {
                SampleRng::new(seed, position, index, SAMPLE_TRANSITION + first + sample)
            })
        };
        // Two replicates at the pilot points first, with random numbers of their own: their
        // difference measures the transition's variance.
        let mut q = 0.0;
        if let Some(pilots) = &self.pilots {
            let [x, y] = [1, 2].map(|k| {
                pilots
                    .points
                    .par_iter()
                    .zip(&pilots.indices)
                    .map(|(s, &index)| estimate(s, index, PILOT_SAMPLES * k))
                    .collect::<Vec<_>>()
            });
            x.iter().chain(&y).for_each(|(_, traced)| count(*traced));
            let x: Vec<Vec3> = x.into_iter().map(|(v, _)| v).collect();
            let y: Vec<Vec3> = y.into_iter().map(|(v, _)| v).collect();
            q = pilot_variance(&x, &y);
        }
        if q > MAX_TRANSITION_VARIANCE * r {
            return (None, stats);
        }
        let results: Vec<(Vec3, u32)> = points
            .points()
            .par_iter()
            .enumerate()
            .map(|(index, p)| match p {
                ShadingPoint::Surface(s) => estimate(s, points.key(index), 0),
                ShadingPoint::Background(_) => (Vec3::ZERO, 0),
            })
            .collect();
        let d = results
            .into_iter()
            .map(|(v, traced)| {
                count(traced);
                v
            })
            .collect();
        (Some((d, q)), stats)
    }

    /// Smooths the held block (module documentation) and returns its frames; empties it.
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
        let mut stats: Vec<RenderStats> = held.iter().map(|h| h.stats).collect();
        let mut add_work = |i: usize, work: &RenderStats| {
            stats[i].shadow_rays += work.shadow_rays;
            stats[i].shading_samples += work.shading_samples;
        };
        // The observations' variance, from the pilots.
        let r = |h: &Held| pilot_variance(&h.pilot[0], &h.pilot[1]).max(f64::MIN_POSITIVE);
        // D̂_i = θ_i − θ_{i+1} within the block, and from the last frame before it.
        let mut d: Vec<Option<(Vec<Vec3>, f64)>> = Vec::with_capacity(k);
        for i in 0..k - 1 {
            let h = &held[i];
            let (t, work) =
                self.transition(points, bvh, (&h.env, h.position), &held[i + 1].env, r(h));
            add_work(i, &work);
            d.push(t);
        }
        let carried = self.carry.take().and_then(|c| {
            if c.position.checked_add(1) != Some(held[0].position) {
                return None;
            }
            let (t, work) =
                self.transition(points, bvh, (&c.env, c.position), &held[0].env, r(&held[0]));
            add_work(0, &work);
            let (v, q) = t?;
            Some((c.mean, c.variance, v, q))
        });
        let predict = |mean: &[Vec3], change: &[Vec3], sign: f32| -> Vec<Vec3> {
            mean.iter()
                .zip(change)
                .map(|(m, d)| *m + sign * *d)
                .collect()
        };
        let update = |(mean, p): (Vec<Vec3>, f64), y: &[Vec3], r: f64| -> (Vec<Vec3>, f64) {
            let gain = (p / (p + r)) as f32;
            let mean = mean
                .iter()
                .zip(y)
                .map(|(m, y)| *m + gain * (*y - *m))
                .collect();
            (mean, r * p / (p + r))
        };

        // The forward Kalman filter.
        let mut forward: Vec<(Vec<Vec3>, f64)> = Vec::with_capacity(k);
        for i in 0..k {
            let prediction = if i == 0 {
                carried
                    .as_ref()
                    .map(|(m, p, dv, q)| (predict(m, dv, -1.0), p + q))
            } else {
                d[i - 1]
                    .as_ref()
                    .map(|(dv, q)| (predict(&forward[i - 1].0, dv, -1.0), forward[i - 1].1 + q))
            };
            let (y, ri) = (&held[i].observation, r(&held[i]));
            forward.push(match prediction {
                Some(prediction) => update(prediction, y, ri),
                None => (y.clone(), ri),
            });
        }
        let last = &held[k - 1];
        self.carry = Some(Carried {
            env: last.env.clone(),
            position: last.position,
            mean: forward[k - 1].0.clone(),
            variance: forward[k - 1].1,
        });

        // The backward information filter, merged with the forward one frame by frame.
        let mut out: Vec<Option<(RenderedFrame, RenderStats)>> = (0..k).map(|_| None).collect();
        let mut backward: Option<(Vec<Vec3>, f64)> = None;
        let mut merged = vec![Vec3::ZERO; points.points().len()];
        for i in (0..k).rev() {
            let h = &held[i];
            // b_{i|i+1}: the backward estimate of frame i + 1 predicted to frame i.
            let prediction = match (backward.take(), d.get(i)) {
                (Some((b, bv)), Some(Some((dv, q)))) => Some((predict(&b, dv, 1.0), bv + q)),
                _ => None,
            };
            let (m, p) = &forward[i];
            let lambda = prediction
                .as_ref()
                .map_or(0.0, |(_, bv)| (p / (p + bv)) as f32);
            for (j, out) in merged.iter_mut().enumerate() {
                let b = prediction.as_ref().map_or(Vec3::ZERO, |(b, _)| b[j]);
                *out = if lambda > 0.0 {
                    (1.0 - lambda) * m[j] + lambda * b
                } else {
                    m[j]
                }
                .max(Vec3::ZERO);
            }
            let ri = r(h);
            backward = Some(match prediction {
                Some(prediction) => update(prediction, &h.observation, ri),
                None => (h.observation.clone(), ri),
            });
            let input = FrameInput {
                env: &h.env,
                distribution: &self.no_distribution,
                position: h.position,
            };
            let frame = image_of_estimates(points, &input, &mut merged);
            out[i] = Some((frame, stats[i]));
        }
        out.into_iter().flatten().collect()
    }
}

impl Estimator for Smoother {
    fn name(&self) -> &'static str {
        Method::Smoother.name()
    }

    /// The filter's (causal) image of this frame; the frame is also held for smoothing, but the
    /// smoothed frames come only from [`Estimator::submit`] and [`Estimator::drain`].
    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        if self.options.window == Some(0) {
            return self.filter.render(points, bvh, input);
        }
        let _ = self.push(points, bvh, input);
        let mut estimates = self.filter.estimates().to_vec();
        let frame = image_of_estimates(points, input, &mut estimates);
        (frame, self.last_filter_stats)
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
