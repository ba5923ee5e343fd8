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
//! **Budgets.** [`Evaluation::calibrate`] adjusts each method's budget [`Knob`] until the
//! measured quantity — rays actually traced per point and frame, or ms per frame — is within
//! ±5% of MIS's at the base budget (or as close as whole sample counts allow; the table shows
//! the ratio). The knob is the sample count `spp` (with `8 spp` candidates for the resampling
//! methods), except for the reservoir method at equal time, which keeps its reservoirs and scales
//! its candidates `M`, as a real-time renderer would (and when one candidate per reservoir is
//! still too slow, keeps fewer reservoirs).

use crate::estimator::{self, Estimator, EstimatorConfig, FrameInput, Method, ShadingPoints};
use crate::frame::EnvFrame;
use crate::gpu::GpuContext;
use crate::gpu::GpuEstimator;
use crate::gpu::estimator::has_kernel;
use crate::gpu::scene::{GpuPoints, GpuScene};
use crate::metrics::{FlickerAccumulator, image_error};
use crate::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use crate::scene::Scene;
use crate::scene::bvh::Bvh;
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

/// One method to evaluate: a label and the estimator it builds.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MethodSpec {
    /// The label in the table (the method's name).
    pub label: &'static str,
    /// The estimator.
    pub method: Method,
}

/// Every method `evaluate` runs by default, in table order.
pub const ALL_METHODS: [&str; 8] = [
    "env",
    "brdf",
    "mis",
    "bir",
    "restir",
    "restir-unbiased",
    "pf",
    "bir-env",
];

impl MethodSpec {
    /// The method named `label` (a [`Method`] name).
    ///
    /// # Errors
    /// [`Error::Config`] for an unknown name.
    pub fn parse(label: &str) -> Result<Self> {
        let method = label
            .parse::<Method>()
            .map_err(|e| Error::config("method", e))?;
        Ok(MethodSpec {
            label: method.name(),
            method,
        })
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
        estimator::estimator(
            self.method,
            EstimatorConfig {
                spp: knob.spp,
                candidates: knob.candidates,
                seed,
                ..*base
            },
        )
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
    /// RMSE over frames and seeds.
    pub rmse: f64,
    /// relMSE over frames and seeds.
    pub rel_mse: f64,
    /// tRMSE (flicker), root of the mean square over seeds.
    pub trmse: f64,
    /// Mean signed error of the seed-averaged render.
    pub bias: f64,
    /// Standard error of `bias` across seeds.
    pub bias_stderr: f64,
    /// RMSE per frame (over seeds).
    pub rmse_per_frame: Vec<f64>,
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
    /// The reference images, one per frame.
    pub reference: &'a [Vec<Vec3>],
    /// Seeds per method.
    pub seeds: u32,
    /// The options of the stateful methods (its budget fields are ignored).
    pub base: EstimatorConfig,
    /// The clock of the time per frame.
    pub clock: Clock,
    /// Where the methods with a GPU kernel run: on the GPU when given, else on the CPU.
    pub gpu: Option<GpuRuns<'a>>,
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

/// Renders the reference: independent per-frame MIS at `spp` (the per-frame methods key their
/// random numbers by frame, so every frame is independent of the others).
pub fn render_reference(
    points: &ShadingPoints,
    bvh: &Bvh,
    frames: &[EnvFrame],
    distributions: &[EnvDistribution],
    spp: u32,
    mut on_frame: impl FnMut(usize),
) -> Vec<Vec<Vec3>> {
    let config = EstimatorConfig {
        spp,
        seed: 0x5eed_0ef0,
        ..EstimatorConfig::default()
    };
    let mut mis = estimator::estimator(Method::Mis, config);
    frames
        .iter()
        .zip(distributions)
        .enumerate()
        .map(|(k, (env, distribution))| {
            let input = FrameInput {
                env,
                distribution,
                position: k as u32,
            };
            let pixels = mis.render(points, bvh, &input).0.pixels;
            on_frame(k);
            pixels
        })
        .collect()
}

impl Evaluation<'_> {
    /// Runs `spec` with budget `knob` over every seed and frame, on the GPU when [`Self::gpu`]
    /// is given and the method has a kernel there (its time per frame is then the GPU's: the
    /// upload, the kernel, the read-back and the pixel averaging).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when a GPU run fails.
    pub fn run(&mut self, spec: &MethodSpec, knob: Knob, budget: Budget) -> Result<Row> {
        let n_frames = self.frames.len();
        let n_pixels = self.reference.first().map_or(0, Vec::len);
        let mut mse_per_frame = vec![0.0f64; n_frames];
        let mut rel_mse = 0.0;
        let mut trmse_sq = 0.0;
        let mut seed_bias = Vec::with_capacity(self.seeds as usize);
        let mut mean_image = vec![vec![Vec3::ZERO; n_pixels]; n_frames];
        let (mut rays, mut surface) = (0u64, 0u64);
        let mut fastest = f64::INFINITY;
        for seed in 0..self.seeds {
            let config = EstimatorConfig {
                spp: knob.spp,
                candidates: knob.candidates,
                seed: 1000 + seed,
                ..self.base
            };
            let mut renderer = match &mut self.gpu {
                Some(gpu) if has_kernel(spec.method) => gpu.renderer(spec.method, config)?,
                _ => RunRenderer::Cpu(spec.build(knob, config.seed, &self.base)),
            };
            let mut seconds = 0.0f64;
            let mut flicker = FlickerAccumulator::default();
            let mut signed = 0.0;
            // Frames come back in order, later than they went in for a method that looks
            // ahead (the smoother), the last ones from `drain`.
            let mut written = 0usize;
            for k in 0..=n_frames {
                let t = self.clock.now();
                let done = if k < n_frames {
                    let distribution = match &renderer {
                        RunRenderer::Gpu { distributions, .. } => &distributions[k],
                        RunRenderer::Cpu(_) => &self.distributions[k],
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
                    let e = image_error(&image.pixels, &self.reference[j]);
                    mse_per_frame[j] += e.mse;
                    rel_mse += e.rel_mse;
                    signed += e.mean_signed;
                    flicker.push(&image.pixels, &self.reference[j]);
                    for (m, p) in mean_image[j].iter_mut().zip(&image.pixels) {
                        *m += *p;
                    }
                }
            }
            fastest = fastest.min(seconds);
            trmse_sq += flicker.trmse().map_or(0.0, |t| t * t);
            seed_bias.push(signed / n_frames.max(1) as f64);
        }
        let s = self.seeds.max(1) as f64;
        let nf = n_frames.max(1) as f64;
        // Bias of the seed-averaged images, and its standard error from the per-seed biases.
        let mut bias = 0.0;
        for (img, r) in mean_image.iter().zip(self.reference) {
            let scaled: Vec<Vec3> = img.iter().map(|&v| v / s as f32).collect();
            bias += image_error(&scaled, r).mean_signed;
        }
        bias /= nf;
        let mean_seed_bias = seed_bias.iter().sum::<f64>() / s;
        let var = seed_bias
            .iter()
            .map(|b| (b - mean_seed_bias).powi(2))
            .sum::<f64>()
            / (s - 1.0).max(1.0);
        Ok(Row {
            method: spec.label.to_string(),
            budget,
            spp: knob.spp,
            candidates: knob.candidates,
            rays_per_point: rays as f64 / surface.max(1) as f64,
            ms_per_frame: 1e3 * fastest / nf,
            time_ratio: 0.0,
            rmse: (mse_per_frame.iter().sum::<f64>() / (s * nf)).sqrt(),
            rel_mse: rel_mse / (s * nf),
            trmse: (trmse_sq / s).sqrt(),
            bias,
            bias_stderr: (var / s).sqrt(),
            rmse_per_frame: mse_per_frame.iter().map(|m| (m / s).sqrt()).collect(),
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
    /// time per frame).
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
            let row = self.run(spec, spec.knob(budget, level, base_spp), budget)?;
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
        Ok(tried
            .into_iter()
            .map(|(_, r)| r)
            .filter(|r| !over(r))
            .min_by(|a, b| error(a).total_cmp(&error(b)))
            .expect("at least one run"))
    }
}
