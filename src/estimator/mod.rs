//! Estimators of direct environment lighting at the shading points, one frame at a time.
//!
//! For a shading point x with normal n, viewed from wo, under environment frame t:
//!
//! ```text
//! L(x, wo) = ∫ f_r(x, wi, wo) · L_env,t(wi) · cos θi · V(x, wi) dwi
//! ```
//!
//! Every estimator spends a budget of `spp` light samples — shadow rays — per shading point and
//! frame, and carries each colour channel; importance uses luminance. The per-frame methods
//! ([`per_frame`], [`bir`]) start afresh every frame; later methods keep state between frames
//! behind the same [`Estimator`] contract.
//!
//! Every method's image comes out of one per-pixel loop, [`render_points_with_state`]: each
//! pixel is the mean of its shading points' estimates, background points showing the
//! environment. The reservoir method updates each point's share of its state in place there;
//! the per-frame methods, and the particle filter (whose update has already made every
//! point's estimate), use its stateless form [`render_points`].
//!
//! Random numbers come from [`SampleRng`] keyed by (seed, frame, shading point, sample), so
//! an image does not depend on thread count or scheduling. The shading point's key is its
//! index among the whole image's points ([`ShadingPoints::key`]), so that a region of the image
//! rendered on its own (a tile) gets the whole image's numbers for its pixels.

pub mod bir;
pub mod control_variate;
pub mod particle_filter;
pub mod per_frame;
pub mod restir;
pub mod shading;
pub mod smoother;

pub use shading::{ShadingPoint, ShadingPoints, SurfacePoint};

use crate::frame::{EnvFrame, RenderedFrame};
use crate::sampling::env::EnvDistribution;
use crate::sampling::rng::SampleRng;
use crate::scene::bvh::Bvh;
use glam::Vec3;
use rayon::prelude::*;

/// Which estimator renders the frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Environment-CDF sampling.
    Env,
    /// BRDF sampling.
    Brdf,
    /// Environment and BRDF sampling combined with the balance heuristic.
    Mis,
    /// Bidirectional importance resampling with candidates from the given source.
    Bir(bir::CandidateSource),
    /// The sequential Monte Carlo particle filter, particles carried across frames.
    ParticleFilter,
    /// The particle filter's ablation: its particles drawn afresh by BIR every frame.
    PfFresh,
    /// Per frame, the filter's unshadowed integral less a fresh MIS estimate of the blocked
    /// light (a difference estimator; unbiased).
    MisCv,
    /// Per frame, the filter's unshadowed integral times the ratio of shadowed to unshadowed
    /// MIS estimates from the same samples (Heitz, Hill & McGuire 2018; biased, consistent).
    Ratio,
    /// Temporal weighted-reservoir resampling (ReSTIR-style), biased or unbiased.
    Restir {
        /// Whether the unbiased variant (extra visibility checks for reused samples) is used.
        unbiased: bool,
    },
    /// The two-filter smoother: the particle filter forward and backward, merged.
    Smoother,
}

impl Method {
    /// The method's name as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            Method::Env => "env",
            Method::Brdf => "brdf",
            Method::Mis => "mis",
            Method::Bir(bir::CandidateSource::Env) => "bir-env",
            Method::Bir(bir::CandidateSource::Brdf) => "bir-brdf",
            Method::Bir(bir::CandidateSource::Both) => "bir",
            Method::ParticleFilter => "pf",
            Method::PfFresh => "pf-fresh",
            Method::MisCv => "mis-cv",
            Method::Ratio => "ratio",
            Method::Restir { unbiased: false } => "restir",
            Method::Restir { unbiased: true } => "restir-unbiased",
            Method::Smoother => "smoother",
        }
    }
}

impl Method {
    /// Whether the method's estimate is biased by design (the ratio estimator, reservoirs
    /// without the unbiased variant's visibility checks); tables mark such rows.
    pub fn is_biased(self) -> bool {
        matches!(self, Method::Ratio | Method::Restir { unbiased: false })
    }
}

impl std::str::FromStr for Method {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Ok(match s {
            "env" => Method::Env,
            "brdf" => Method::Brdf,
            "mis" => Method::Mis,
            "bir" | "bir-both" => Method::Bir(bir::CandidateSource::Both),
            "bir-env" => Method::Bir(bir::CandidateSource::Env),
            "bir-brdf" => Method::Bir(bir::CandidateSource::Brdf),
            "pf" => Method::ParticleFilter,
            "pf-fresh" => Method::PfFresh,
            "mis-cv" => Method::MisCv,
            "ratio" => Method::Ratio,
            "restir" => Method::Restir { unbiased: false },
            "restir-unbiased" => Method::Restir { unbiased: true },
            "smoother" => Method::Smoother,
            _ => {
                return Err(format!(
                    "unknown method `{s}` (expected env, brdf, mis, mis-cv, ratio, bir, bir-env, \
                     bir-brdf, pf, pf-fresh, restir, restir-unbiased or smoother)"
                ));
            }
        })
    }
}

/// One environment frame as the estimators see it: the radiance map, its importance-sampling
/// distribution, and the frame's position in the rendered sequence (a key of the random
/// numbers).
#[derive(Clone, Copy, Debug)]
pub struct FrameInput<'a> {
    /// The environment's radiance.
    pub env: &'a EnvFrame,
    /// The luminance distribution of `env`.
    pub distribution: &'a EnvDistribution,
    /// The frame's position in the sequence being rendered (0 for the first).
    pub position: u32,
}

impl FrameInput<'_> {
    /// Whether the distribution was built at the environment's own resolution, so that its
    /// texels are the environment's texels.
    #[inline]
    fn same_resolution(&self) -> bool {
        (self.distribution.width(), self.distribution.height())
            == (self.env.width(), self.env.height())
    }

    /// A direction drawn from the environment distribution with its solid-angle pdf and the
    /// environment's radiance from it (taken from the sample itself when the distribution and
    /// the environment share their texels).
    #[inline]
    pub fn sample_env(&self, u: glam::Vec2) -> (Vec3, f32, Vec3) {
        self.env_sample_parts(&self.distribution.sample(u))
    }

    /// A distribution sample's direction, pdf and the environment's radiance from it.
    #[inline]
    fn env_sample_parts(&self, s: &crate::sampling::env::EnvSample) -> (Vec3, f32, Vec3) {
        let radiance = if self.same_resolution() {
            s.radiance
        } else {
            self.env.radiance(s.direction)
        };
        (s.direction, s.pdf, radiance)
    }

    /// [`Self::sample_env`] for each of `us` (at most [`crate::sampling::env::BATCH`]), written
    /// to `out`: the same samples, their lookups overlapped
    /// ([`EnvDistribution::sample_batch`]).
    #[inline]
    pub fn sample_env_batch(&self, us: &[glam::Vec2], out: &mut [(Vec3, f32, Vec3)]) {
        if let [u] = us {
            // Nothing to overlap: the plain lookup, without the batch's bookkeeping.
            out[0] = self.sample_env(*u);
            return;
        }
        let mut samples = [crate::sampling::env::EnvSample::default(); crate::sampling::env::BATCH];
        self.distribution.sample_batch(us, &mut samples);
        for (o, s) in out.iter_mut().zip(&samples[..us.len()]) {
            *o = self.env_sample_parts(s);
        }
    }

    /// Directions drawn from the distribution's cosine-bounded tables, for each of `us` (at
    /// most [`crate::sampling::env::BATCH`]) with the shading normal's cell of the same index
    /// in `cells`, written to `out` with their pdf and the environment's radiance, their lookups
    /// overlapped; a draw whose cell sees no radiance is written with a zero pdf and radiance.
    /// The distribution must have the tables ([`EnvDistribution::has_cosine`]).
    #[inline]
    pub fn sample_env_cosine_batch(
        &self,
        cells: &[crate::sampling::cosine::NormalCell],
        us: &[glam::Vec2],
        out: &mut [(Vec3, f32, Vec3)],
    ) {
        let mut samples = [None; crate::sampling::env::BATCH];
        self.distribution
            .sample_cosine_batch(cells, us, &mut samples);
        for (o, s) in out.iter_mut().zip(&samples[..us.len()]) {
            *o = match s {
                Some(s) => self.env_sample_parts(s),
                None => NO_ENV_SAMPLE,
            };
        }
    }

    /// [`Self::radiance_and_pdf`] with the cosine-bounded tables' pdf for a normal of `cell`.
    #[inline]
    pub fn radiance_and_cosine_pdf(
        &self,
        cell: crate::sampling::cosine::NormalCell,
        dir: Vec3,
    ) -> (Vec3, f32) {
        let dist = self.distribution;
        self.radiance_and(
            dir,
            |i, j| dist.cosine_texel_pdf(cell, i, j),
            |d| dist.cosine_pdf(cell, d),
        )
    }

    /// The environment's radiance from world direction `dir` and the environment
    /// distribution's solid-angle pdf of it, mapping the direction to a texel once where the
    /// two share their texels.
    #[inline]
    pub fn radiance_and_pdf(&self, dir: Vec3) -> (Vec3, f32) {
        let dist = self.distribution;
        self.radiance_and(dir, |i, j| dist.texel_pdf(i, j), |d| dist.pdf(d))
    }

    /// The environment's radiance from `dir` and a pdf of it: `texel_pdf` of its texel where
    /// the distribution and the environment share their texels (one mapping to a texel for
    /// both), else `pdf` of the direction.
    #[inline]
    fn radiance_and(
        &self,
        dir: Vec3,
        texel_pdf: impl Fn(u32, u32) -> f32,
        pdf: impl Fn(Vec3) -> f32,
    ) -> (Vec3, f32) {
        if self.same_resolution() {
            let (i, j) = crate::sampling::latlong::direction_to_texel(
                dir,
                self.env.width(),
                self.env.height(),
            );
            (self.env.texel(i, j), texel_pdf(i, j))
        } else {
            (self.env.radiance(dir), pdf(dir))
        }
    }
}

/// The environment sample `(direction, pdf, radiance)` that stands for a draw with nothing to
/// draw from (a zero pdf and radiance, which the estimators skip).
pub(crate) const NO_ENV_SAMPLE: (Vec3, f32, Vec3) = (Vec3::Y, 0.0, Vec3::ZERO);

/// Work counters of one rendered frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RenderStats {
    /// Shadow rays traced.
    pub shadow_rays: u64,
    /// Directions at which the integrand (BRDF × radiance × cosine) was evaluated, candidates
    /// included.
    pub shading_samples: u64,
    /// Shading points that are surfaces.
    pub surface_points: u64,
    /// Time of the frame's GPU kernels in nanoseconds (0 on the CPU), measured by
    /// `kernel_clock`.
    pub kernel_ns: u64,
    /// How `kernel_ns` was measured; `None` on the CPU.
    pub kernel_clock: Option<KernelClock>,
}

/// How the time of GPU kernels is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelClock {
    /// Timestamp queries written by the GPU at the start and end of each compute pass.
    Timestamps,
    /// The host's wall clock from a submission to its read-back (adapters without timestamp
    /// queries), the read-back copies included; with a frame in flight (`render`, `stream`),
    /// also the host's work until the frame is collected, so an upper bound.
    HostSubmit,
}

impl KernelClock {
    /// How the profile names it.
    pub fn describe(self) -> &'static str {
        match self {
            KernelClock::Timestamps => "GPU timestamps",
            KernelClock::HostSubmit => "host wall clock per submit; timestamps unsupported",
        }
    }
}

impl std::ops::AddAssign for RenderStats {
    fn add_assign(&mut self, o: Self) {
        self.shadow_rays += o.shadow_rays;
        self.shading_samples += o.shading_samples;
        self.surface_points += o.surface_points;
        self.kernel_ns += o.kernel_ns;
        self.kernel_clock = self.kernel_clock.or(o.kernel_clock);
    }
}

/// The parameters of an estimator: the budget every method shares, and the options of the
/// stateful methods (each method reads only its own).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimatorConfig {
    /// Light samples per shading point per frame: shadow rays for the per-frame methods and the
    /// reservoirs, particles for the particle filter.
    pub spp: u32,
    /// Candidates per shading point for resampling methods (`M` of BIR and of the particle
    /// filter's initialisation; per reservoir for the reservoir method).
    pub candidates: u32,
    /// The seed of every random number.
    pub seed: u32,
    /// The particle filter's options (`pf`).
    pub pf: particle_filter::PfOptions,
    /// The reservoir method's options (`restir`, `restir-unbiased`).
    pub restir: restir::RestirOptions,
    /// The smoother's options (`smoother`; its filters read `pf`).
    pub smoother: smoother::SmootherOptions,
    /// How the per-frame methods (`env`, `brdf`, `mis`) draw the uniforms of their light
    /// samples.
    pub sampler: LightSampler,
}

/// Where the uniforms of the per-frame methods' light samples come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum LightSampler {
    /// Every sample of every shading point its own independent stream ([`sample_rng`]).
    #[default]
    Independent,
    /// The samples of each technique at a pixel's shading points together form one
    /// Owen-scrambled Sobol' net ([`crate::sampling::sobol`]): sample `k` of the pixel's point
    /// `q` is point `q · n + k` of the pixel's net for that technique (`n` samples per point),
    /// so the pixel's samples are stratified over the unit square. Each sample is still
    /// uniform on its own, so the estimators stay unbiased.
    Sobol,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            spp: 4,
            candidates: 32,
            seed: 0,
            pf: particle_filter::PfOptions::default(),
            restir: restir::RestirOptions::default(),
            smoother: smoother::SmootherOptions::default(),
            sampler: LightSampler::Independent,
        }
    }
}

/// A renderer of environment frames at fixed shading points. Implementations may keep state
/// from one frame to the next; frames must then be given in sequence order.
pub trait Estimator: Send {
    /// The method's name.
    fn name(&self) -> &'static str;

    /// Renders one frame.
    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats);

    /// Takes one frame and returns the frames now complete, in sequence order: for an estimator
    /// without lookahead (the default) this frame's image; for one that looks ahead
    /// ([`Self::latency`]), the frames whose lookahead has now been seen, maybe none.
    fn submit(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Vec<(RenderedFrame, RenderStats)> {
        vec![self.render(points, bvh, input)]
    }

    /// At the end of the sequence: the frames still held back, in order (none by default).
    fn drain(&mut self, _points: &ShadingPoints, _bvh: &Bvh) -> Vec<(RenderedFrame, RenderStats)> {
        Vec::new()
    }

    /// The most frames a frame is held back before [`Self::submit`] returns it: 0 by default,
    /// `None` for the whole sequence.
    fn latency(&self) -> Option<u32> {
        Some(0)
    }
}

/// The estimator for `method`, with the options in `config` that apply to it.
pub fn estimator(method: Method, config: EstimatorConfig) -> Box<dyn Estimator> {
    match method {
        Method::Env | Method::Brdf | Method::Mis => {
            Box::new(per_frame::PerFrame::new(method, config))
        }
        Method::Bir(source) => Box::new(bir::Bir::new(source, config)),
        Method::ParticleFilter => Box::new(particle_filter::ParticleFilter::new(config)),
        Method::PfFresh => Box::new(particle_filter::ParticleFilter::redrawn(config)),
        Method::MisCv => Box::new(control_variate::ControlVariate::new(
            control_variate::Combination::Difference,
            config,
        )),
        Method::Ratio => Box::new(control_variate::ControlVariate::new(
            control_variate::Combination::Ratio,
            config,
        )),
        Method::Restir { unbiased } => Box::new(restir::Restir::with_options(
            unbiased,
            config,
            config.restir,
        )),
        Method::Smoother => Box::new(smoother::Smoother::new(config)),
    }
}

/// What lighting one shading point cost and gave.
#[derive(Clone, Copy, Debug, Default)]
pub struct PointEstimate {
    /// The estimate of reflected radiance.
    pub radiance: Vec3,
    /// Shadow rays traced.
    pub shadow_rays: u32,
    /// Integrand evaluations.
    pub shading_samples: u32,
}

/// Scratch space a point estimator may reuse between points of one worker.
pub trait Scratch: Default + Send {}
impl<T: Default + Send> Scratch for T {}

/// Renders a frame by estimating every surface point independently with `estimate(point,
/// point_key, scratch)` and averaging each pixel's points; background points show the
/// environment. Rows run in parallel; `S` is per-worker scratch space. The per-pixel loop is
/// [`render_points_with_state`]'s, with no state.
pub fn render_points<S: Scratch>(
    points: &ShadingPoints,
    input: &FrameInput<'_>,
    estimate: impl Fn(&SurfacePoint, u32, &mut S) -> PointEstimate + Sync,
) -> (RenderedFrame, RenderStats) {
    let mut no_state = vec![(); points.points().len()];
    render_points_with_state(points, input, &mut no_state, |p, index, _, scratch| {
        estimate(p, index, scratch)
    })
}

/// Renders a frame of a stateful estimator: every surface point is estimated with
/// `estimate(point, point_key, point_state, scratch)`, where `point_key` is the point's index
/// among the whole image's points ([`ShadingPoints::key`], the key of its random numbers, which
/// is its index in `points` unless they cover only a region) and `point_state` is the point's
/// share of `state` — `slots = state.len() / points.points().len()` consecutive entries per
/// shading point, background points' included (point `i`'s are `state[i * slots .. (i + 1) *
/// slots]`), so each point may update its own state in place.
///
/// This is the one per-pixel loop of the estimators: each pixel's colour is the sum of its
/// `per_pixel` points' radiance, added in order from zero, divided by `per_pixel as f32`;
/// background points contribute the environment's radiance from their direction, surface
/// points the estimate's radiance, and only surface points count in the [`RenderStats`]. Rows
/// run in parallel; `S` is per-worker scratch space.
///
/// # Panics
/// If `state.len()` is not a positive multiple of the number of shading points (unless there
/// are none).
pub fn render_points_with_state<T: Send, S: Scratch>(
    points: &ShadingPoints,
    input: &FrameInput<'_>,
    state: &mut [T],
    estimate: impl Fn(&SurfacePoint, u32, &mut [T], &mut S) -> PointEstimate + Sync,
) -> (RenderedFrame, RenderStats) {
    let (w, h, spp) = (
        points.width() as usize,
        points.height() as usize,
        points.per_pixel() as usize,
    );
    let mut frame = RenderedFrame::black(input.env.number, input.env.time, w as u32, h as u32);
    let n = points.points().len();
    if w == 0 || h == 0 || n == 0 {
        return (frame, RenderStats::default());
    }
    let slots = state.len() / n;
    assert!(
        slots > 0 && state.len() == slots * n,
        "{} state entries for {n} shading points",
        state.len()
    );
    let stats = frame
        .pixels
        .par_chunks_mut(w)
        .zip(state.par_chunks_mut(w * spp * slots))
        .enumerate()
        .map_init(S::default, |scratch, (y, (row, row_state))| {
            let mut stats = RenderStats::default();
            for (x, out) in row.iter_mut().enumerate() {
                let first = (y * w + x) * spp;
                let mut sum = Vec3::ZERO;
                for (k, p) in points.points()[first..first + spp].iter().enumerate() {
                    sum += match p {
                        ShadingPoint::Background(dir) => input.env.radiance(*dir),
                        ShadingPoint::Surface(s) => {
                            let local = (x * spp + k) * slots;
                            let e = estimate(
                                s,
                                points.pixel_key(x, y, k),
                                &mut row_state[local..local + slots],
                                scratch,
                            );
                            stats.shadow_rays += e.shadow_rays as u64;
                            stats.shading_samples += e.shading_samples as u64;
                            stats.surface_points += 1;
                            e.radiance
                        }
                    };
                }
                *out = sum / spp as f32;
            }
            stats
        })
        .reduce(RenderStats::default, |mut a, b| {
            a += b;
            a
        });
    debug_assert!(frame.pixels.len() == w * h);
    (frame, stats)
}

/// The image whose shading point `i` has radiance `radiance[i]`, one entry per shading point in
/// [`ShadingPoints::points`]' order (what an estimator that made every point's estimate first
/// averages into pixels); no work is counted.
pub(crate) fn image_of_estimates(
    points: &ShadingPoints,
    input: &FrameInput<'_>,
    radiance: &mut [Vec3],
) -> RenderedFrame {
    render_points_with_state::<_, ()>(points, input, radiance, |_, _, r, _| PointEstimate {
        radiance: r[0],
        ..PointEstimate::default()
    })
    .0
}

/// The random numbers of sample `sample` at shading point `point` in this frame.
#[inline]
pub fn sample_rng(
    config: &EstimatorConfig,
    input: &FrameInput<'_>,
    point: u32,
    sample: u32,
) -> SampleRng {
    SampleRng::new(config.seed, input.position, point, sample)
}

/// Whether the environment is visible from `p` in world direction `wi`: blocked by the surface
/// itself below the geometric horizon, else by whatever the shadow ray hits.
#[inline]
pub fn visible(p: &SurfacePoint, bvh: &Bvh, wi: Vec3) -> bool {
    wi.dot(p.geometric_normal) > 0.0 && !bvh.occluded(p.origin, wi, f32::INFINITY)
}
