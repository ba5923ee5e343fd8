//! The quality benchmark behind `dynibl evaluate`: every method on one scene and environment
//! sequence, at equal shadow rays per shading point per frame and at equal wall time, against a
//! reference of independent per-frame high-budget MIS renders.
//!
//! For each method and seed the sequence is rendered in frame order (stateful methods carry
//! their state), and per frame the error against the reference is taken. Reported per method:
//! shadow rays per shading point per frame actually traced, ms per frame, RMSE (the root of the
//! MSE averaged over frames and seeds), relMSE (likewise), tRMSE (the flicker metric of
//! [`crate::metrics`], averaged over seeds in the square), and bias: the mean over frames and
//! pixels of (mean over seeds of the render − reference), with its standard error across seeds.

use crate::estimator::{self, Estimator, EstimatorConfig, FrameInput, Method, ShadingPoints};
use crate::frame::EnvFrame;
use crate::metrics::{FlickerAccumulator, image_error};
use crate::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use crate::scene::bvh::Bvh;
use crate::source::synthetic::{SyntheticConfig, SyntheticSource};
use crate::{Error, Result};
use glam::Vec3;
use std::time::Instant;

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

/// Frames `0..frames` of a named sequence at `width`×`height`.
///
/// # Errors
/// [`Error::Config`] for an unknown name or invalid sizes.
pub fn named_sequence(name: &str, frames: usize, width: u32, height: u32) -> Result<Vec<EnvFrame>> {
    let sky = named_sky(name).ok_or_else(|| {
        Error::config(
            "sequence",
            format!(
                "unknown sequence `{name}` (known: {})",
                NAMED_SEQUENCES.join(", ")
            ),
        )
    })?;
    let source = SyntheticSource::new(SyntheticConfig {
        width,
        height,
        frames,
        ..sky
    })?;
    Ok((0..frames as i64).map(|i| source.frame_at(i)).collect())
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

    /// The estimator at `spp` with the options of `base` (its candidates when set, else
    /// `8 × spp` per point for BIR and the particle filter's initialisation, and 8 per
    /// reservoir for the reservoir method), through the estimator factory.
    pub fn build(&self, spp: u32, seed: u32, base: &EstimatorConfig) -> Box<dyn Estimator> {
        let candidates = match self.method {
            Method::Restir { .. } => 8,
            _ => (8 * spp).max(8),
        };
        estimator::estimator(
            self.method,
            EstimatorConfig {
                spp,
                candidates,
                seed,
                ..*base
            },
        )
    }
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
    /// Shadow rays actually traced per shading point per frame.
    pub rays_per_point: f64,
    /// Wall time per frame, mean over frames and seeds, in milliseconds.
    pub ms_per_frame: f64,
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
}

/// The distributions the renderer uses by default (alias sampling) for `frames`.
pub fn distributions(frames: &[EnvFrame]) -> Vec<EnvDistribution> {
    let options = EnvDistributionOptions {
        sampler: SamplerKind::Alias,
        compensated: false,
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
                sequence_index: k as u32,
            };
            mis.render(points, bvh, &input).0.pixels
        })
        .collect()
}

impl Evaluation<'_> {
    /// Runs `spec` at `spp` over every seed and frame.
    pub fn run(&self, spec: &MethodSpec, spp: u32, budget: Budget) -> Row {
        let n_frames = self.frames.len();
        let n_pixels = self.reference.first().map_or(0, Vec::len);
        let mut mse_per_frame = vec![0.0f64; n_frames];
        let mut rel_mse = 0.0;
        let mut trmse_sq = 0.0;
        let mut seed_bias = Vec::with_capacity(self.seeds as usize);
        let mut mean_image = vec![vec![Vec3::ZERO; n_pixels]; n_frames];
        let (mut rays, mut surface, mut seconds) = (0u64, 0u64, 0.0f64);
        for seed in 0..self.seeds {
            let mut est = spec.build(spp, 1000 + seed, &self.base);
            let mut flicker = FlickerAccumulator::default();
            let mut signed = 0.0;
            for k in 0..n_frames {
                let input = FrameInput {
                    env: &self.frames[k],
                    distribution: &self.distributions[k],
                    sequence_index: k as u32,
                };
                let t = Instant::now();
                let (image, stats) = est.render(self.points, self.bvh, &input);
                seconds += t.elapsed().as_secs_f64();
                rays += stats.shadow_rays;
                surface += stats.surface_points;
                let e = image_error(&image.pixels, &self.reference[k]);
                mse_per_frame[k] += e.mse;
                rel_mse += e.rel_mse;
                signed += e.mean_signed;
                flicker.push(&image.pixels, &self.reference[k]);
                for (m, p) in mean_image[k].iter_mut().zip(&image.pixels) {
                    *m += *p;
                }
            }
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
        Row {
            method: spec.label.to_string(),
            budget,
            spp,
            rays_per_point: rays as f64 / surface.max(1) as f64,
            ms_per_frame: 1e3 * seconds / (s * nf),
            rmse: (mse_per_frame.iter().sum::<f64>() / (s * nf)).sqrt(),
            rel_mse: rel_mse / (s * nf),
            trmse: (trmse_sq / s).sqrt(),
            bias,
            bias_stderr: (var / s).sqrt(),
            rmse_per_frame: mse_per_frame.iter().map(|m| (m / s).sqrt()).collect(),
        }
    }
}
