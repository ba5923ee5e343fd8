//! The quality benchmark behind `dynibl evaluate`: every method on one scene and environment
//! sequence, at equal shadow rays and at equal wall time, against a reference of independent
//! per-frame high-budget MIS renders.
//!
//! For each method and seed the sequence is rendered in frame order (stateful methods carry
//! their state), and per frame the error against the reference is taken. Reported per method:
//! shadow rays per shading point per frame actually traced, ms per frame (the least over the
//! seeds of each seed's mean: a min of `seeds` timed runs), its ratio to per-frame MIS's, RMSE
//! (the root of the MSE averaged over frames and seeds), relMSE (likewise), tRMSE (the flicker
//! metric of [`crate::metrics`], averaged over seeds in the square), and bias: the mean over
//! frames and pixels of (mean over seeds of the render − reference), with its standard error
//! across seeds.
//!
//! **The reference's own noise removed.** The reference ([`Reference`]) is rendered as two
//! independent halves `A` and `B` and errors are taken against their mean; its own variance
//! per pixel and channel, `mean((A − B)²) / 4` per frame, is subtracted from each frame's MSE,
//! and `mean(((A_t − A_{t−1}) − (B_t − B_{t−1}))²) / 4` from tRMSE². The reported RMSE and
//! tRMSE are these *noise-corrected* values (clamped at 0 before the root); the rows keep the
//! raw ones too. relMSE is not corrected: its weights `1 / (ref² + ε²)` depend on the noisy
//! reference itself, so that subtracting the weighted noise leaves most of its effect (MIS at
//! 16 spp against a 32-spp reference: 3.0 times its relMSE against a 4096-spp one, 2.4 times
//! with the weighted noise subtracted).
//!
//! **What a viewer sees.** Per row also: the share of outlier pixels on the geometry
//! ([`crate::metrics::outliers`]: luminance below half or above twice the reference's) and the
//! 99th percentile of the relative luminance error, averaged over frames and seeds; the
//! relative bias binned by shadowing (umbra, penumbra, open: [`ShadowBias`]); and the mean
//! LDR-FLIP of the frames tonemapped as `--png` writes them and HDR-FLIP of the linear frames
//! ([`crate::metrics::flip`]), averaged over [`Evaluation::flip_frames`] and seeds.
//! A *geometry* pixel is one whose shading points all hit a surface.
//!
//! **Ratios.** [`set_ratios`] gives each row its error ratios against per-frame MIS and against
//! the best per-frame row of its budget (the [`PER_FRAME_METHODS`] row of least RMSE).
//!
//! **Budgets.** [`Evaluation::calibrate`] adjusts each method's budget [`Knob`] until the
//! measured quantity — rays actually traced per point and frame, or ms per frame — is within
//! ±5% of MIS's at the base budget (or as close as whole sample counts allow; the table shows
//! the ratio). The knob is the sample count `spp` (with `8 spp` candidates for the resampling
//! methods), except for the reservoir method at equal time, which keeps its reservoirs and scales
//! its candidates `M`, as a real-time renderer would (and when one candidate per reservoir is
//! still too slow, keeps fewer reservoirs).

use crate::estimator::{self, Estimator, EstimatorConfig, FrameInput, Method, ShadingPoints};
use crate::estimator::{LightSampler, ShadingPoint};
use crate::frame::EnvFrame;
use crate::gpu::GpuContext;
use crate::gpu::GpuEstimator;
use crate::gpu::estimator::has_kernel;
use crate::gpu::scene::{GpuPoints, GpuScene};
use crate::metrics::{
    FlickerAccumulator, ReferenceNoise, ShadowBin, bin_noise, bin_sums, flip, image_error,
    outliers, reference_noise, shadow_bins,
};
use crate::output::tonemap::DisplayTransform;
use crate::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use crate::scene::Scene;
use crate::scene::bvh::Bvh;
use crate::scene::mesh::TriangleMesh;
use crate::source::synthetic::{SyntheticConfig, SyntheticSource};
use crate::{Error, Result};
use glam::Vec3;
use std::collections::HashMap;
use std::time::Instant;

/// What "time" means at equal time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Clock {
    /// Wall-clock time of each frame's render (default): what a user waits for.
    #[default]
    Wall,
    /// CPU time of the whole process during each frame's render, summed over its threads: much
    /// less disturbed by other work on a shared machine, and equal to wall time × threads where
    /// a method keeps every core busy.
    Cpu,
}

impl Clock {
    /// Seconds since an arbitrary origin, by this clock.
    pub fn now(self) -> f64 {
        match self {
            Clock::Wall => {
                static ORIGIN: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
                ORIGIN.get_or_init(Instant::now).elapsed().as_secs_f64()
            }
            Clock::Cpu => process_cpu_seconds(),
        }
    }
}

impl std::str::FromStr for Clock {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "wall" => Ok(Clock::Wall),
            "cpu" => Ok(Clock::Cpu),
            other => Err(format!("unknown clock `{other}`: use `wall` or `cpu`")),
        }
    }
}

impl std::fmt::Display for Clock {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Clock::Wall => "wall",
            Clock::Cpu => "cpu",
        })
    }
}

/// CPU time consumed by this process, all threads, in seconds (0 where the system cannot say).
fn process_cpu_seconds() -> f64 {
    cpu_time::ProcessTime::try_now()
        .map(|t| t.as_duration().as_secs_f64())
        .unwrap_or(0.0)
}

/// The environment sequences `evaluate` knows by name.
pub const NAMED_SEQUENCES: [&str; 4] = ["sun-slow", "sun-fast", "cloud", "lights"];

/// The synthetic sky of a named sequence: `sun-slow` (3°/s, clear, no lights), `sun-fast`
/// (30°/s), `cloud` (slow sun, clouds drifting over it), `lights` (slow sun, clear sky, the
/// coloured area lights switching). `None` for other names.
pub fn named_sky(name: &str) -> Option<SyntheticConfig> {
    let clear = SyntheticConfig {
        sun_speed: 3.0,
        cloud_cover: 0.0,
        lights: false,
        ..SyntheticConfig::default()
    };
    Some(match name {
        "sun-slow" => clear,
        "sun-fast" => SyntheticConfig {
            sun_speed: 30.0,
            ..clear
        },
        "cloud" => SyntheticConfig {
            cloud_cover: 0.55,
            cloud_speed: 0.5,
            ..clear
        },
        "lights" => SyntheticConfig {
            lights: true,
            ..clear
        },
        _ => return None,
    })
}

/// The frames `indices` of a named sequence at `width`×`height`.
///
/// # Errors
/// [`Error::Config`] for an unknown name or invalid sizes.
pub fn named_sequence(
    name: &str,
    indices: &[i64],
    width: u32,
    height: u32,
) -> Result<Vec<EnvFrame>> {
    let sky = named_sky(name).ok_or_else(|| {
        Error::config(
            "sequence",
            format!(
                "unknown sequence `{name}` (known: {})",
                NAMED_SEQUENCES.join(", ")
            ),
        )
    })?;
    let frames = indices
        .iter()
        .map(|&i| i.max(0) as usize + 1)
        .max()
        .unwrap_or(1);
    let source = SyntheticSource::new(SyntheticConfig {
        width,
        height,
        frames,
        ..sky
    })?;
    Ok(indices.iter().map(|&i| source.frame_at(i)).collect())
}

/// One method to evaluate: a label, the estimator it builds, and options of its own.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MethodSpec {
    /// The label in the table (the method's name, or the row's own such as `mis-best`).
    pub label: &'static str,
    /// The estimator.
    pub method: Method,
    /// Sampling options that replace the run's own for this row (`None`: the run's).
    pub overrides: Option<SpecOverrides>,
}

/// Sampling options a row sets for itself, whatever the command line says.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct SpecOverrides {
    /// How the per-frame methods draw their light samples' uniforms.
    pub sampler: LightSampler,
    /// How the environment tables are sampled.
    pub env_sampler: SamplerKind,
    /// Whether the environment samples come from the cosine-bounded tables.
    pub env_cosine: bool,
}

/// The label of the strongest per-frame configuration of MIS: Sobol' nets
/// ([`LightSampler::Sobol`], through the binary-search tables that keep their stratification)
/// and cosine-aware environment sampling. It runs on the CPU (the cosine tables are sampled
/// there only).
pub const MIS_BEST: &str = "mis-best";

/// The options of [`MIS_BEST`].
pub const BEST_PER_FRAME: SpecOverrides = SpecOverrides {
    sampler: LightSampler::Sobol,
    env_sampler: SamplerKind::BinarySearch,
    env_cosine: true,
};

/// The labels of the per-frame methods (no state carried from frame to frame), among which
/// [`set_ratios`] finds the best per-frame row. It names `mis-cv` and `ratio` (the difference
/// and ratio estimators) ahead of their arrival: a row of either counts once it exists.
pub const PER_FRAME_METHODS: [&str; 9] = [
    "env", "brdf", "mis", MIS_BEST, "bir", "bir-env", "bir-brdf", "mis-cv", "ratio",
];

/// Every method `evaluate` runs by default, in table order.
pub const ALL_METHODS: [&str; 12] = [
    "env",
    "brdf",
    "mis",
    MIS_BEST,
    "mis-cv",
    "ratio",
    "bir",
    "restir",
    "restir-unbiased",
    "pf",
    "pf-fresh",
    "bir-env",
];

impl MethodSpec {
    /// The row named `label`: a [`Method`] name, or [`MIS_BEST`].
    ///
    /// # Errors
    /// [`Error::Config`] for an unknown name.
    pub fn parse(label: &str) -> Result<Self> {
        if label == MIS_BEST {
            return Ok(MethodSpec {
                label: MIS_BEST,
                method: Method::Mis,
                overrides: Some(BEST_PER_FRAME),
            });
        }
        let method = label
            .parse::<Method>()
            .map_err(|e| Error::config("method", e))?;
        Ok(MethodSpec {
            label: method.name(),
            method,
            overrides: None,
        })
    }

    /// Whether this row may run on the GPU: its method has a kernel there and it sets no
    /// sampling options of its own (those of [`MIS_BEST`] are the CPU's).
    pub fn runs_on_gpu(&self) -> bool {
        self.overrides.is_none() && has_kernel(self.method)
    }

    /// The budget at `level` for `budget`, with `base_spp` the equal-rays base (module
    /// documentation).
    pub fn knob(&self, budget: Budget, level: u32, base_spp: u32) -> Knob {
        let level = level.max(1);
        match (self.method, budget) {
            // Levels 1..=base: fewer reservoirs with one candidate each; above: every reservoir
            // with more candidates. Cost grows with the level either way.
            (Method::Restir { .. }, Budget::EqualTime) if level <= base_spp => Knob {
                spp: level,
                candidates: 1,
            },
            (Method::Restir { .. }, Budget::EqualTime) => Knob {
                spp: base_spp.max(1),
                candidates: level - base_spp + 1,
            },
            (Method::Restir { .. }, Budget::EqualRays) => Knob {
                spp: level,
                candidates: RESTIR_CANDIDATES,
            },
            _ => Knob {
                spp: level,
                candidates: (8 * level).max(8),
            },
        }
    }

    /// Where the equal-time search starts: the equal-rays budget `rays` scaled by `scale`, the
    /// ratio of MIS's time to the method's at `rays`. The reservoir method scales its candidates,
    /// and keeps fewer reservoirs when one candidate each is still too many.
    pub fn equal_time_start(&self, rays: Knob, scale: f64) -> Knob {
        let scaled = |x: u32| ((x as f64 * scale).round() as u32).max(1);
        match self.method {
            Method::Restir { .. } => {
                let m = scaled(rays.candidates);
                let level = if m > 1 {
                    rays.spp + m - 1
                } else {
                    scaled(rays.spp).min(rays.spp)
                };
                self.knob(Budget::EqualTime, level, rays.spp)
            }
            _ => self.knob(Budget::EqualTime, scaled(rays.spp), rays.spp),
        }
    }

    /// The level of `knob` (the inverse of [`Self::knob`]).
    fn level(&self, budget: Budget, knob: Knob, base_spp: u32) -> u32 {
        match (self.method, budget) {
            (Method::Restir { .. }, Budget::EqualTime) if knob.candidates <= 1 => knob.spp,
            (Method::Restir { .. }, Budget::EqualTime) => base_spp + knob.candidates - 1,
            _ => knob.spp,
        }
    }

    /// The estimator with budget `knob` and the options of `base`, through the estimator
    /// factory.
    pub fn build(&self, knob: Knob, seed: u32, base: &EstimatorConfig) -> Box<dyn Estimator> {
        estimator::estimator(self.method, self.config(knob, seed, base))
    }

    /// The estimator's configuration with budget `knob`, `seed`, the options of `base` and
    /// this row's own.
    pub fn config(&self, knob: Knob, seed: u32, base: &EstimatorConfig) -> EstimatorConfig {
        EstimatorConfig {
            spp: knob.spp,
            candidates: knob.candidates,
            seed,
            sampler: self.overrides.map_or(base.sampler, |o| o.sampler),
            ..*base
        }
    }
}

/// Candidates per reservoir of the reservoir method at equal rays (Bitterli et al. use 32 for
/// lights; 8 suits an environment, whose samples carry their radiance).
pub const RESTIR_CANDIDATES: u32 = 8;

/// A method's budget: samples per point (particles, reservoirs, rays) and candidates.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct Knob {
    /// `spp` of the estimator.
    pub spp: u32,
    /// `candidates` of the estimator.
    pub candidates: u32,
}

/// Which comparison a row belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Budget {
    /// Every method at the same `--spp`.
    EqualRays,
    /// Every method's `--spp` scaled so its time per frame matches MIS at the base budget.
    EqualTime,
}

impl Budget {
    /// The comparison's name in tables: `equal-rays` or `equal-time`.
    pub fn name(self) -> &'static str {
        match self {
            Budget::EqualRays => "equal-rays",
            Budget::EqualTime => "equal-time",
        }
    }
}

/// One row of the evaluation table.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Row {
    /// The method's label.
    pub method: String,
    /// Whether the method is biased by design ([`Method::is_biased`]).
    pub biased: bool,
    /// The comparison.
    pub budget: Budget,
    /// The `spp` the method ran with.
    pub spp: u32,
    /// The candidates per point (per reservoir for the reservoir method) it ran with.
    pub candidates: u32,
    /// Shadow rays actually traced per shading point per frame.
    pub rays_per_point: f64,
    /// Wall time per frame in milliseconds: the least over seeds of each seed's mean over
    /// frames.
    pub ms_per_frame: f64,
    /// `ms_per_frame` over MIS's at the base budget (filled in by the caller; 0 if unknown).
    pub time_ratio: f64,
    /// RMSE over frames and seeds, with the reference's own noise removed (module
    /// documentation).
    pub rmse: f64,
    /// relMSE over frames and seeds, against the reference as it is (not noise-corrected:
    /// module documentation).
    pub rel_mse: f64,
    /// tRMSE (flicker), root of the mean square over seeds, with the reference's own frame-to-
    /// frame noise removed.
    pub trmse: f64,
    /// RMSE against the reference as it is (its noise included).
    pub rmse_raw: f64,
    /// tRMSE against the reference as it is.
    pub trmse_raw: f64,
    /// Mean signed error of the seed-averaged render.
    pub bias: f64,
    /// Standard error of `bias` across seeds.
    pub bias_stderr: f64,
    /// Share of the geometry pixels whose luminance is below half, or above twice, the
    /// reference's, averaged over frames and seeds.
    pub outlier_share: f64,
    /// The 99th percentile of the relative luminance error over the geometry pixels, averaged
    /// over frames and seeds.
    pub p99_rel_error: f64,
    /// Mean LDR-FLIP of the frames tonemapped as `--png` writes them, averaged over the FLIP
    /// frames and seeds.
    pub ldr_flip: f64,
    /// Mean HDR-FLIP of the linear frames, averaged over the FLIP frames and seeds.
    pub hdr_flip: f64,
    /// The relative bias by shadowing.
    pub shadow: ShadowBias,
    /// Error ratios against per-frame MIS in the same budget (filled in by [`set_ratios`]).
    pub vs_mis: Ratios,
    /// Error ratios against the best per-frame row of the same budget (filled in by
    /// [`set_ratios`]).
    pub vs_best: Ratios,
    /// The label of that best per-frame row (filled in by [`set_ratios`]).
    pub best: String,
    /// RMSE per frame (over seeds), noise-corrected.
    pub rmse_per_frame: Vec<f64>,
    /// RMSE per frame against the reference as it is.
    pub rmse_per_frame_raw: Vec<f64>,
    /// The first seed's render of [`Evaluation::error_map_frame`] and its LDR-FLIP map, for
    /// the error-map PNGs (not serialised).
    #[serde(skip)]
    pub snapshot: Option<Snapshot>,
}

/// One frame of one seed's render, kept for pictures.
#[derive(Clone, Debug)]
pub struct Snapshot {
    /// The frame's position in the sequence.
    pub frame: usize,
    /// The render, linear.
    pub pixels: Vec<Vec3>,
    /// Its LDR-FLIP error map against the reference, one value per pixel.
    pub flip: Vec<f32>,
}

/// A row's errors over another row's (NaN where the other's is 0).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Ratios {
    /// Of the noise-corrected RMSE.
    pub rmse: f64,
    /// Of the noise-corrected tRMSE.
    pub trmse: f64,
    /// Of the mean LDR-FLIP.
    pub ldr_flip: f64,
    /// Of the mean HDR-FLIP.
    pub hdr_flip: f64,
}

impl Ratios {
    /// `row`'s errors over `base`'s.
    pub fn of(row: &Row, base: &Row) -> Self {
        let r = |a: f64, b: f64| if b == 0.0 { f64::NAN } else { a / b };
        Ratios {
            rmse: r(row.rmse, base.rmse),
            trmse: r(row.trmse, base.trmse),
            ldr_flip: r(row.ldr_flip, base.ldr_flip),
            hdr_flip: r(row.hdr_flip, base.hdr_flip),
        }
    }
}

/// The relative bias of one shadowing bin.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct BinBias {
    /// `Σ (Y(mean over seeds of the render) − Y(reference)) / Σ Y(reference)` over the bin's
    /// pixels, averaged over the frames where the bin has light (NaN, `null` in JSON, where it
    /// never has).
    pub bias: f64,
    /// Its standard error across seeds: the standard deviation of the per-seed relative
    /// biases over `sqrt(seeds)` (0 for one seed).
    pub stderr: f64,
    /// The standard error that the reference half it is measured against adds, the same for
    /// every seed and so not in `stderr`: from [`crate::metrics::bin_noise`], relative to the
    /// bin's light, over the frames averaged. A bias is significant against
    /// `sqrt(stderr² + reference_stderr²)`.
    pub reference_stderr: f64,
    /// The bin's share of the reference's light on the geometry, averaged over frames.
    pub light: f64,
}

impl BinBias {
    /// The standard error of [`Self::bias`], the seeds' and the reference's together.
    pub fn total_stderr(&self) -> f64 {
        self.stderr.hypot(self.reference_stderr)
    }
}

/// The relative bias of a row binned by shadowing: each geometry pixel by the visibility
/// fraction `v = Y(reference) / Y(unshadowed reference)` ([`ShadowBin`]). The bins are taken
/// from the reference's half `A` and its unshadowed twin, which share their samples (so `v` is
/// nearly free of noise), and the bias is measured against half `B`, which the binning never
/// saw: a noisy reference pixel would otherwise pick its own bin and bias it.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ShadowBias {
    /// `v < 0.1`.
    pub umbra: BinBias,
    /// `0.1 ≤ v < 0.9`.
    pub penumbra: BinBias,
    /// `v ≥ 0.9`.
    pub open: BinBias,
}

impl ShadowBias {
    /// The bin `bin`.
    pub fn get(&self, bin: ShadowBin) -> &BinBias {
        match bin {
            ShadowBin::Umbra => &self.umbra,
            ShadowBin::Penumbra => &self.penumbra,
            ShadowBin::Open => &self.open,
        }
    }

    fn get_mut(&mut self, bin: ShadowBin) -> &mut BinBias {
        match bin {
            ShadowBin::Umbra => &mut self.umbra,
            ShadowBin::Penumbra => &mut self.penumbra,
            ShadowBin::Open => &mut self.open,
        }
    }
}

/// Fills in every row's [`Row::vs_mis`] (against `mis`, per-frame MIS at the base budget, which
/// stands for MIS in both budgets) and [`Row::vs_best`] and [`Row::best`]: against the row of
/// least RMSE among `mis` and the rows of the same budget whose label is in
/// [`PER_FRAME_METHODS`].
pub fn set_ratios(rows: &mut [Row], mis: &Row) {
    let best: Vec<(Budget, Row)> = [Budget::EqualRays, Budget::EqualTime]
        .into_iter()
        .map(|budget| {
            let row = rows
                .iter()
                .filter(|r| r.budget == budget && PER_FRAME_METHODS.contains(&r.method.as_str()))
                .chain(std::iter::once(mis))
                .min_by(|a, b| a.rmse.total_cmp(&b.rmse))
                .expect("mis is a candidate");
            (budget, row.clone())
        })
        .collect();
    for r in rows {
        let (_, b) = best.iter().find(|(budget, _)| *budget == r.budget).unwrap();
        r.vs_mis = Ratios::of(r, mis);
        r.vs_best = Ratios::of(r, b);
        r.best = b.method.clone();
    }
}

/// The reference of an evaluation, per frame: two independent halves `A` and `B` of MIS at
/// half the reference budget each, their mean (what errors are taken against), and the
/// *unshadowed* twin of `A` (the same samples with visibility ignored), with the noise the
/// halves show.
#[derive(Clone, Debug)]
pub struct Reference {
    a: Vec<Vec<Vec3>>,
    b: Vec<Vec<Vec3>>,
    unshadowed: Vec<Vec<Vec3>>,
    mean: Vec<Vec<Vec3>>,
    noise: Vec<ReferenceNoise>,
    flicker_noise: f64,
}

impl Reference {
    /// The reference of halves `a` and `b` and `a`'s unshadowed twin `unshadowed`, one image
    /// per frame each.
    ///
    /// # Errors
    /// [`Error::Config`] when the three differ in frames or any two images in size.
    pub fn from_halves(
        a: Vec<Vec<Vec3>>,
        b: Vec<Vec<Vec3>>,
        unshadowed: Vec<Vec<Vec3>>,
    ) -> Result<Self> {
        let n = a.first().map_or(0, Vec::len);
        if b.len() != a.len()
            || unshadowed.len() != a.len()
            || a.iter().chain(&b).chain(&unshadowed).any(|i| i.len() != n)
        {
            return Err(Error::config(
                "reference",
                "the halves and the unshadowed reference differ in frames or size",
            ));
        }
        let mean: Vec<Vec<Vec3>> = a
            .iter()
            .zip(&b)
            .map(|(a, b)| a.iter().zip(b).map(|(a, b)| 0.5 * (*a + *b)).collect())
            .collect();
        let noise = a
            .iter()
            .zip(&b)
            .map(|(a, b)| reference_noise(a, b))
            .collect();
        let mut flicker = FlickerAccumulator::default();
        for (a, b) in a.iter().zip(&b) {
            flicker.push(a, b);
        }
        let flicker_noise = flicker.trmse().map_or(0.0, |t| 0.25 * t * t);
        Ok(Reference {
            a,
            b,
            unshadowed,
            mean,
            noise,
            flicker_noise,
        })
    }

    /// The number of frames.
    pub fn len(&self) -> usize {
        self.mean.len()
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.mean.is_empty()
    }

    /// Half `A`, per frame.
    pub fn half_a(&self) -> &[Vec<Vec3>] {
        &self.a
    }

    /// Half `B`, per frame.
    pub fn half_b(&self) -> &[Vec<Vec3>] {
        &self.b
    }

    /// `A`'s unshadowed twin, per frame.
    pub fn unshadowed(&self) -> &[Vec<Vec3>] {
        &self.unshadowed
    }

    /// The reference, `(A + B) / 2`, per frame.
    pub fn images(&self) -> &[Vec<Vec3>] {
        &self.mean
    }

    /// The reference's own noise in frame `k`'s MSE.
    pub fn noise(&self, k: usize) -> ReferenceNoise {
        self.noise[k]
    }

    /// The reference's own noise in tRMSE², `mean(((A_t − A_{t−1}) − (B_t − B_{t−1}))²) / 4`.
    pub fn flicker_noise(&self) -> f64 {
        self.flicker_noise
    }

    /// The reference's own RMSE, the root of its noise averaged over frames.
    pub fn noise_rmse(&self) -> f64 {
        (self.noise.iter().map(|n| n.mse).sum::<f64>() / self.noise.len().max(1) as f64).sqrt()
    }
}

/// Per pixel of `points`' image, whether it shows geometry: all its shading points hit a
/// surface.
pub fn geometry_mask(points: &ShadingPoints) -> Vec<bool> {
    let s = points.per_pixel().max(1) as usize;
    points
        .points()
        .chunks(s)
        .map(|c| c.iter().all(|p| matches!(p, ShadingPoint::Surface(_))))
        .collect()
}

/// The frames FLIP is evaluated on, of `n`: every frame up to 32, else every `⌈n / 32⌉`-th
/// from the first (at most 32).
pub fn flip_frames(n: usize) -> Vec<usize> {
    let stride = n.div_ceil(32).max(1);
    (0..n).step_by(stride).collect()
}

/// Everything an evaluation needs, prepared once.
pub struct Evaluation<'a> {
    /// The shading points.
    pub points: &'a ShadingPoints,
    /// The visibility structure.
    pub bvh: &'a Bvh,
    /// The environment frames, in order.
    pub frames: &'a [EnvFrame],
    /// The distributions of `frames`.
    pub distributions: Vec<EnvDistribution>,
    /// The reference, its halves and its unshadowed twin.
    pub reference: &'a Reference,
    /// Seeds per method.
    pub seeds: u32,
    /// The options of the stateful methods (its budget fields are ignored).
    pub base: EstimatorConfig,
    /// The clock of the time per frame.
    pub clock: Clock,
    /// Where the methods with a GPU kernel run: on the GPU when given, else on the CPU.
    pub gpu: Option<GpuRuns<'a>>,
    /// The exposure and tone curve of LDR-FLIP: those of the PNGs a render writes.
    pub display: DisplayTransform,
    /// The frames (positions in [`Self::frames`]) FLIP is evaluated on ([`flip_frames`]).
    pub flip_frames: Vec<usize>,
    /// The frame whose first seed's render and LDR-FLIP map each row keeps ([`Row::snapshot`]),
    /// or `None`.
    pub error_map_frame: Option<usize>,
    /// Distributions built for rows with sampling options of their own, by (sampler, cosine),
    /// on first use (start empty).
    pub extra_distributions: Vec<(SamplerKind, bool, Vec<EnvDistribution>)>,
}

/// The GPU side of an evaluation: the context, the distributions of the frames in the
/// binary-search form the GPU samples (the same distributions as the CPU's), and one kernel per
/// method over the CPU's own shading points, reconfigured for each run's budget and seed.
pub struct GpuRuns<'a> {
    ctx: GpuContext,
    scene: &'a Scene,
    points: &'a ShadingPoints,
    distributions: Vec<EnvDistribution>,
    kernels: HashMap<&'static str, GpuEstimator>,
}

impl<'a> GpuRuns<'a> {
    /// Runs on `ctx` over `scene` (its geometry, uploaded once per method) at `points`, under
    /// `frames`.
    pub fn new(
        ctx: GpuContext,
        scene: &'a Scene,
        points: &'a ShadingPoints,
        frames: &[EnvFrame],
    ) -> Self {
        GpuRuns {
            ctx,
            scene,
            points,
            distributions: distributions(frames, SamplerKind::BinarySearch, false),
            kernels: HashMap::new(),
        }
    }

    /// The adapter's name and backend.
    pub fn description(&self) -> String {
        self.ctx.description()
    }

    /// The renderer of `method` configured with `config`, its kernel built on first use.
    fn renderer(&mut self, method: Method, config: EstimatorConfig) -> Result<RunRenderer<'_>> {
        let kernel = match self.kernels.entry(method.name()) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(e) => {
                let scene = GpuScene::new(&self.ctx, self.scene);
                let points = GpuPoints::from_cpu(&self.ctx, self.points);
                e.insert(GpuEstimator::with_points(
                    &self.ctx, method, config, scene, points,
                )?)
            }
        };
        kernel.configure(&self.ctx, config)?;
        Ok(RunRenderer::Gpu {
            ctx: &self.ctx,
            kernel,
            distributions: &self.distributions,
        })
    }
}

/// One run's renderer: a CPU estimator, or a GPU kernel with its context and distributions.
enum RunRenderer<'r> {
    Cpu(Box<dyn Estimator>),
    Gpu {
        ctx: &'r GpuContext,
        kernel: &'r mut GpuEstimator,
        distributions: &'r [EnvDistribution],
    },
}

/// How close a calibrated budget must come to its target, relative.
pub const CALIBRATION_TOLERANCE: f64 = 0.05;
/// The most runs calibration spends on one method.
const CALIBRATION_RUNS: usize = 6;

/// The distributions of `frames` sampled by `sampler` (the renderer's default is
/// [`SamplerKind::Alias`]; the GPU samples [`SamplerKind::BinarySearch`]), with the
/// cosine-bounded tables if `cosine`.
pub fn distributions(
    frames: &[EnvFrame],
    sampler: SamplerKind,
    cosine: bool,
) -> Vec<EnvDistribution> {
    let options = EnvDistributionOptions {
        sampler,
        compensated: false,
        cosine,
    };
    frames
        .iter()
        .map(|f| EnvDistribution::with_options(f, options))
        .collect()
}

/// The seeds of the reference's halves `A` and `B` (the unshadowed reference uses `A`'s).
pub const REFERENCE_SEEDS: [u32; 2] = [0x5eed_0ef0, 0x5eed_0ef1];

/// Renders the reference: independent per-frame MIS, two halves `A` and `B` at `spp / 2`
/// samples per point each (at least 1) with the seeds [`REFERENCE_SEEDS`], and the unshadowed
/// twin of `A`: the same samples (`A`'s seed and budget) traced against no geometry, so that
/// visibility is ignored while the shading points stay where they are. The per-frame methods
/// key their random numbers by frame, so every frame is independent of the others.
/// `on_frame(k)` is called once frame `k` is done.
pub fn render_reference(
    points: &ShadingPoints,
    bvh: &Bvh,
    frames: &[EnvFrame],
    distributions: &[EnvDistribution],
    spp: u32,
    mut on_frame: impl FnMut(usize),
) -> Reference {
    let half = |seed: u32| {
        estimator::estimator(
            Method::Mis,
            EstimatorConfig {
                spp: (spp / 2).max(1),
                seed,
                ..EstimatorConfig::default()
            },
        )
    };
    let (mut a, mut b, mut u) = (
        half(REFERENCE_SEEDS[0]),
        half(REFERENCE_SEEDS[1]),
        half(REFERENCE_SEEDS[0]),
    );
    let open = Bvh::new(TriangleMesh::new());
    let (mut ha, mut hb, mut hu) = (Vec::new(), Vec::new(), Vec::new());
    for (k, (env, distribution)) in frames.iter().zip(distributions).enumerate() {
        let input = FrameInput {
            env,
            distribution,
            position: k as u32,
        };
        ha.push(a.render(points, bvh, &input).0.pixels);
        hb.push(b.render(points, bvh, &input).0.pixels);
        hu.push(u.render(points, &open, &input).0.pixels);
        on_frame(k);
    }
    Reference::from_halves(ha, hb, hu).expect("the halves are rendered alike")
}

/// Running sums of one run's metrics over its frames and seeds.
#[derive(Default)]
struct Sums {
    outlier_share: f64,
    p99: f64,
    outlier_images: usize,
    ldr_flip: f64,
    hdr_flip: f64,
    flip_images: usize,
}

impl Evaluation<'_> {
    /// The CPU distributions of `spec`: its own when it sets sampling options, built on first
    /// use, else [`Self::distributions`]. Returns the index in [`Self::extra_distributions`].
    fn prepare_distributions(&mut self, spec: &MethodSpec) -> Option<usize> {
        let o = spec.overrides?;
        let key = (o.env_sampler, o.env_cosine);
        if let Some(k) = self
            .extra_distributions
            .iter()
            .position(|(s, c, _)| (*s, *c) == key)
        {
            return Some(k);
        }
        let d = distributions(self.frames, o.env_sampler, o.env_cosine);
        self.extra_distributions.push((key.0, key.1, d));
        Some(self.extra_distributions.len() - 1)
    }

    /// Runs `spec` with budget `knob` over every seed and frame, on the GPU when [`Self::gpu`]
    /// is given and the row runs there ([`MethodSpec::runs_on_gpu`]; its time per frame is then
    /// the GPU's: the upload, the kernel, the read-back and the pixel averaging). Every metric
    /// of [`Row`] is taken but the ratios, which [`set_ratios`] fills in.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when a GPU run fails.
    pub fn run(&mut self, spec: &MethodSpec, knob: Knob, budget: Budget) -> Result<Row> {
        self.run_with(spec, knob, budget, true)
    }

    /// [`Self::run`], with the FLIP metrics and the snapshot only if `perceptual` (else 0 and
    /// `None`): the calibration's trial runs leave them out.
    fn run_with(
        &mut self,
        spec: &MethodSpec,
        knob: Knob,
        budget: Budget,
        perceptual: bool,
    ) -> Result<Row> {
        let n_frames = self.frames.len();
        let reference = self.reference;
        let n_pixels = reference.images().first().map_or(0, Vec::len);
        let (width, height) = (self.points.width(), self.points.height());
        let geometry = geometry_mask(self.points);
        let bins: Vec<Vec<Option<ShadowBin>>> = reference
            .half_a()
            .iter()
            .zip(reference.unshadowed())
            .map(|(a, u)| shadow_bins(a, u, &geometry))
            .collect();
        let extra = self.prepare_distributions(spec);
        let mut mse_per_frame = vec![0.0f64; n_frames];
        let mut rel_mse = 0.0;
        let mut trmse_sq = 0.0;
        let mut seed_bias = Vec::with_capacity(self.seeds as usize);
        // Per seed and bin: the sum over frames of the relative bias, and the frames counted.
        let mut seed_bins: Vec<[(f64, usize); 3]> = Vec::with_capacity(self.seeds as usize);
        let mut sums = Sums::default();
        let mut snapshot = None;
        let mut mean_image = vec![vec![Vec3::ZERO; n_pixels]; n_frames];
        let (mut rays, mut surface) = (0u64, 0u64);
        let mut fastest = f64::INFINITY;
        for seed in 0..self.seeds {
            let config = spec.config(knob, 1000 + seed, &self.base);
            let cpu_distributions: &[EnvDistribution] = match extra {
                Some(k) => &self.extra_distributions[k].2,
                None => &self.distributions,
            };
            let mut renderer = match &mut self.gpu {
                Some(gpu) if spec.runs_on_gpu() => gpu.renderer(spec.method, config)?,
                _ => RunRenderer::Cpu(spec.build(knob, config.seed, &self.base)),
            };
            let mut seconds = 0.0f64;
            let mut flicker = FlickerAccumulator::default();
            let mut signed = 0.0;
            let mut bin_bias = [(0.0f64, 0usize); 3];
            // Frames come back in order, later than they went in for a method that looks
            // ahead (the smoother), the last ones from `drain`.
            let mut written = 0usize;
            for k in 0..=n_frames {
                let t = self.clock.now();
                let done = if k < n_frames {
                    let distribution = match &renderer {
                        RunRenderer::Gpu { distributions, .. } => &distributions[k],
                        RunRenderer::Cpu(_) => &cpu_distributions[k],
                    };
                    let input = FrameInput {
                        env: &self.frames[k],
                        distribution,
                        position: k as u32,
                    };
                    match &mut renderer {
                        RunRenderer::Cpu(est) => est.submit(self.points, self.bvh, &input),
                        RunRenderer::Gpu { ctx, kernel, .. } => vec![kernel.render(ctx, &input)?],
                    }
                } else {
                    match &mut renderer {
                        RunRenderer::Cpu(est) => est.drain(self.points, self.bvh),
                        RunRenderer::Gpu { .. } => Vec::new(),
                    }
                };
                seconds += self.clock.now() - t;
                for (image, stats) in done {
                    let j = written;
                    written += 1;
                    rays += stats.shadow_rays;
                    surface += stats.surface_points;
                    if j >= n_frames {
                        continue;
                    }
                    let r = &reference.images()[j];
                    let e = image_error(&image.pixels, r);
                    mse_per_frame[j] += e.mse;
                    rel_mse += e.rel_mse;
                    signed += e.mean_signed;
                    flicker.push(&image.pixels, r);
                    if let Some(o) = outliers(&image.pixels, r, &geometry) {
                        sums.outlier_share += o.share;
                        sums.p99 += o.p99_rel_error;
                        sums.outlier_images += 1;
                    }
                    let bin = bin_sums(&image.pixels, &reference.half_b()[j], &bins[j]);
                    for (acc, (err, light)) in bin_bias.iter_mut().zip(bin) {
                        if light > 0.0 {
                            acc.0 += err / light;
                            acc.1 += 1;
                        }
                    }
                    let snap = perceptual && seed == 0 && self.error_map_frame == Some(j);
                    if perceptual && (self.flip_frames.contains(&j) || snap) {
                        let ldr_ref = self.display.to_srgb8_image(r);
                        let ldr = self.display.to_srgb8_image(&image.pixels);
                        let (ldr_map, hdr_map) = rayon::join(
                            || flip::ldr_flip(&ldr_ref, &ldr, width, height),
                            || {
                                self.flip_frames
                                    .contains(&j)
                                    .then(|| flip::hdr_flip(r, &image.pixels, width, height))
                            },
                        );
                        if let Some(hdr_map) = hdr_map {
                            sums.ldr_flip += flip::mean(&ldr_map);
                            sums.hdr_flip += flip::mean(&hdr_map);
                            sums.flip_images += 1;
                        }
                        if snap {
                            snapshot = Some(Snapshot {
                                frame: j,
                                pixels: image.pixels.clone(),
                                flip: ldr_map,
                            });
                        }
                    }
                    for (m, p) in mean_image[j].iter_mut().zip(&image.pixels) {
                        *m += *p;
                    }
                }
            }
            fastest = fastest.min(seconds);
            trmse_sq += flicker.trmse().map_or(0.0, |t| t * t);
            seed_bias.push(signed / n_frames.max(1) as f64);
            seed_bins.push(bin_bias);
        }
        let s = self.seeds.max(1) as f64;
        let nf = n_frames.max(1) as f64;
        // Bias of the seed-averaged images, and its standard error from the per-seed biases;
        // likewise per shadowing bin, relative to the bin's light.
        let mut bias = 0.0;
        let mut shadow = ShadowBias::default();
        let mut bin_frames = [0usize; 3];
        for (j, (img, r)) in mean_image.iter().zip(reference.images()).enumerate() {
            let scaled: Vec<Vec3> = img.iter().map(|&v| v / s as f32).collect();
            bias += image_error(&scaled, r).mean_signed;
            let half_b = &reference.half_b()[j];
            let bin = bin_sums(&scaled, half_b, &bins[j]);
            let noise = bin_noise(&reference.half_a()[j], half_b, &bins[j]);
            let light = bin_sums(r, r, &bins[j]);
            let total: f64 = light.iter().map(|l| l.1).sum();
            for b in ShadowBin::ALL {
                let (err, l) = bin[b.index()];
                let out = shadow.get_mut(b);
                if l > 0.0 {
                    out.bias += err / l;
                    // Summed variances here, divided by the frames squared below.
                    out.reference_stderr += noise[b.index()] / (l * l);
                    bin_frames[b.index()] += 1;
                }
                if total > 0.0 {
                    out.light += light[b.index()].1 / total;
                }
            }
        }
        bias /= nf;
        let stderr = |values: &[f64]| {
            let n = values.len() as f64;
            let mean = values.iter().sum::<f64>() / n.max(1.0);
            let var = values.iter().map(|b| (b - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
            (var / n.max(1.0)).sqrt()
        };
        for b in ShadowBin::ALL {
            let i = b.index();
            let out = shadow.get_mut(b);
            out.light /= nf;
            if bin_frames[i] == 0 {
                out.bias = f64::NAN;
                out.stderr = f64::NAN;
                out.reference_stderr = f64::NAN;
                continue;
            }
            out.bias /= bin_frames[i] as f64;
            out.reference_stderr = out.reference_stderr.sqrt() / bin_frames[i] as f64;
            let per_seed: Vec<f64> = seed_bins
                .iter()
                .map(|sb| sb[i].0 / sb[i].1.max(1) as f64)
                .collect();
            out.stderr = stderr(&per_seed);
        }
        // The reference's own noise, removed from each frame's MSE and from tRMSE².
        let corrected: Vec<f64> = mse_per_frame
            .iter()
            .enumerate()
            .map(|(j, m)| m / s - reference.noise(j).mse)
            .collect();
        let root = |x: f64| x.max(0.0).sqrt();
        let per = |x: f64, n: usize| if n == 0 { 0.0 } else { x / n as f64 };
        Ok(Row {
            method: spec.label.to_string(),
            biased: spec.method.is_biased(),
            budget,
            spp: knob.spp,
            candidates: knob.candidates,
            rays_per_point: rays as f64 / surface.max(1) as f64,
            ms_per_frame: 1e3 * fastest / nf,
            time_ratio: 0.0,
            rmse: root(corrected.iter().sum::<f64>() / nf),
            rel_mse: rel_mse / (s * nf),
            trmse: root(trmse_sq / s - reference.flicker_noise()),
            rmse_raw: (mse_per_frame.iter().sum::<f64>() / (s * nf)).sqrt(),
            trmse_raw: (trmse_sq / s).sqrt(),
            bias,
            bias_stderr: stderr(&seed_bias),
            outlier_share: per(sums.outlier_share, sums.outlier_images),
            p99_rel_error: per(sums.p99, sums.outlier_images),
            ldr_flip: per(sums.ldr_flip, sums.flip_images),
            hdr_flip: per(sums.hdr_flip, sums.flip_images),
            shadow,
            vs_mis: Ratios::default(),
            vs_best: Ratios::default(),
            best: String::new(),
            rmse_per_frame: corrected.iter().map(|&m| root(m)).collect(),
            rmse_per_frame_raw: mse_per_frame.iter().map(|m| (m / s).sqrt()).collect(),
            snapshot,
        })
    }
    /// The largest budget level `spec` runs at: the GPU filter's particle limit when it runs
    /// on the GPU (a budget beyond it is reported at the limit, its rays per point in the
    /// table), else unbounded.
    fn max_level(&self, spec: &MethodSpec) -> u32 {
        match spec.method {
            Method::ParticleFilter if self.gpu.is_some() => {
                crate::gpu::particle_filter::MAX_PARTICLES
            }
            _ => u32::MAX,
        }
    }

    /// Runs `spec` with its budget adjusted until `measure(row)` is within
    /// [`CALIBRATION_TOLERANCE`] of `target` (module documentation), starting from `start`;
    /// returns the run closest to the target. `measure` must grow with the budget (rays or
    /// time per frame). The trial runs leave out FLIP; the budget chosen is run once more with
    /// it, and keeps the time per frame its trial measured (the one the choice was made on).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when a GPU run fails.
    pub fn calibrate(
        &mut self,
        spec: &MethodSpec,
        budget: Budget,
        start: Knob,
        base_spp: u32,
        target: f64,
        measure: impl Fn(&Row) -> f64,
    ) -> Result<Row> {
        let max = self.max_level(spec);
        let mut level = spec.level(budget, start, base_spp).clamp(1, max);
        let mut tried: Vec<(u32, Row)> = Vec::new();
        for _ in 0..CALIBRATION_RUNS {
            let row = self.run_with(spec, spec.knob(budget, level, base_spp), budget, false)?;
            let value = measure(&row);
            tried.push((level, row));
            let ratio = value / target;
            if !(ratio.is_finite() && ratio > 0.0) || (ratio - 1.0).abs() <= CALIBRATION_TOLERANCE {
                break;
            }
            // The next level by proportion, at least one step in the right direction, within
            // what the device runs.
            let mut next = ((level as f64 / ratio).round() as u32).clamp(1, max);
            if next == level {
                next = if ratio > 1.0 {
                    level.saturating_sub(1).max(1)
                } else {
                    (level + 1).min(max)
                };
            }
            if next == level || tried.iter().any(|(l, _)| *l == next) {
                break;
            }
            level = next;
        }
        let error = |r: &Row| (measure(r) / target - 1.0).abs();
        // At equal rays, a run that traces more than the target (by over 1%) is kept only when
        // no run within twice the tolerance traces fewer, so that a coarse budget (a method
        // whose rays come in steps of 10%) is not compared with more rays than the target.
        let under = |r: &Row| measure(r) <= target * 1.01;
        let fallback = !tried
            .iter()
            .any(|(_, o)| under(o) && error(o) <= 2.0 * CALIBRATION_TOLERANCE);
        let over = |r: &Row| budget == Budget::EqualRays && !under(r) && !fallback;
        let chosen = tried
            .into_iter()
            .map(|(_, r)| r)
            .filter(|r| !over(r))
            .min_by(|a, b| error(a).total_cmp(&error(b)))
            .expect("at least one run");
        let knob = Knob {
            spp: chosen.spp,
            candidates: chosen.candidates,
        };
        let full = self.run_with(spec, knob, budget, true)?;
        Ok(Row {
            ms_per_frame: chosen.ms_per_frame,
            ..full
        })
    }
}
