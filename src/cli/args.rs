//! Option groups shared by several commands: what `render` and `stream` render with
//! ([`RenderOptions`]), the synthetic sky's parameters, the environment source with its
//! filtering, and the options of the stateful estimators.

use super::device::Device;
use super::limits::{MAX_CANDIDATES, MAX_PIXEL_SAMPLES, MAX_SPP};
use super::{
    f32_in, f32_positive_up_to, parse_finite_f32, parse_finite_f64, parse_frames, parse_image_size,
    parse_positive_f64, parse_size, u32_in,
};
use dynibl::Result;
use dynibl::estimator::particle_filter::{
    KernelMix, NormaliserOptions, PfOptions, ResamplingScheme,
};
use dynibl::estimator::restir::{MAX_SPATIAL_NEIGHBOURS, RestirOptions};
use dynibl::estimator::smoother::SmootherOptions;
use dynibl::estimator::{EstimatorConfig, LightSampler, Method, ShadingPoints};
use dynibl::filter::FilterConfig;
use dynibl::io::exr::{Compression, ExrWriteOptions, Precision};
use dynibl::output::tonemap::{DisplayTransform, ToneCurve};
use dynibl::sampling::env::{EnvDistributionOptions, SamplerKind};
use dynibl::source::pattern::{FrameRange, SequencePattern};
use dynibl::source::synthetic::SyntheticConfig;
use dynibl::source::{self, EnvSource, SourceOptions};
use dynibl::tile::{Region, parse_tile};
use std::path::PathBuf;

/// Parameters of the built-in synthetic sky.
#[derive(Debug, Clone, clap::Args)]
#[command(next_help_heading = "Synthetic sky")]
pub struct SkyArgs {
    /// Speed of the sun along its arc, degrees per second.
    #[arg(long, default_value_t = SyntheticConfig::default().sun_speed, value_parser = parse_finite_f32, allow_negative_numbers = true)]
    pub sun_speed: f32,
    /// Sun luminance relative to the clear zenith sky (10⁴–10⁵ is a real sun; more than 0, at
    /// most 1e9).
    #[arg(long, default_value_t = SyntheticConfig::default().sun_intensity, value_parser = f32_positive_up_to(1.0e9))]
    pub sun_intensity: f32,
    /// Angular radius of the sun disk, degrees (0.001 to 45).
    #[arg(long, default_value_t = SyntheticConfig::default().sun_radius_deg, value_parser = f32_in(1.0e-3, 45.0))]
    pub sun_radius: f32,
    /// Where the sun starts on its arc, degrees from sunrise (90 = highest).
    #[arg(long, default_value_t = SyntheticConfig::default().sun_start_deg, value_parser = parse_finite_f32, allow_negative_numbers = true)]
    pub sun_start: f32,
    /// Fraction of the sky covered by cloud, 0 to 1 (0: a clear sky).
    #[arg(long, default_value_t = SyntheticConfig::default().cloud_cover, value_parser = f32_in(0.0, 1.0))]
    pub cloud_cover: f32,
    /// Wind speed of the clouds, cloud sizes per second.
    #[arg(long, default_value_t = SyntheticConfig::default().cloud_speed, value_parser = parse_finite_f32, allow_negative_numbers = true)]
    pub cloud_speed: f32,
    /// Leave out the coloured area lights that switch on and off.
    #[arg(long)]
    pub no_lights: bool,
}

impl SkyArgs {
    /// The synthetic sky's configuration with these parameters (size, rate, frames and seed are
    /// set by the caller).
    pub fn config(&self) -> SyntheticConfig {
        SyntheticConfig {
            sun_speed: self.sun_speed,
            sun_intensity: self.sun_intensity,
            sun_radius_deg: self.sun_radius,
            sun_start_deg: self.sun_start,
            cloud_cover: self.cloud_cover,
            cloud_speed: self.cloud_speed,
            lights: !self.no_lights,
            ..SyntheticConfig::default()
        }
    }
}

/// Where the environment comes from and how it is filtered before sampling.
#[derive(Debug, Clone, clap::Args)]
#[command(next_help_heading = "Environment")]
pub struct EnvArgs {
    /// The environment: `synthetic` (the built-in moving-sun sky), a sequence pattern
    /// (`env.%04d.exr`, `env.####.exr`), or one EXR/.hdr image animated by --spin and
    /// --exposure-ramp.
    #[arg(long, default_value = "synthetic", value_name = "SOURCE")]
    pub env: String,
    /// Frames to use (oiiotool syntax: `1-100`, `1-100x2`, `3,4,10-20`). Default: every frame
    /// of a sequence on disk, else 0 to --frame-count − 1.
    #[arg(long, value_parser = parse_frames)]
    pub frames: Option<FrameRange>,
    /// Frames generated for `synthetic` or an animated image when --frames is not given.
    /// Default: 24, or 1 for a single image that neither --spin nor --exposure-ramp animates.
    #[arg(long)]
    pub frame_count: Option<usize>,
    /// Frames per second of the environment stream.
    #[arg(long, default_value_t = 30.0, value_parser = parse_positive_f64)]
    pub fps: f64,
    /// Size of synthetic environment frames, WIDTHxHEIGHT (at most 2²⁸ texels).
    #[arg(long, value_parser = parse_size, default_value = "1024x512")]
    pub env_size: (u32, u32),
    /// Seed of the synthetic sky's clouds and lights.
    #[arg(long, default_value_t = 0)]
    pub sky_seed: u32,
    /// Spin of an animated image about +Y, degrees per second.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_finite_f64)]
    pub spin: f64,
    /// Exposure ramp of an animated image, `START:END` in EV over the frames.
    #[arg(long, value_parser = parse_ev_ramp, default_value = "0:0", allow_hyphen_values = true)]
    pub exposure_ramp: (f32, f32),
    /// Fixed rotation of the environment about +Y, degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_finite_f64)]
    pub env_rotation: f64,
    /// Temporal smoothing: weight of each new frame in an exponential moving average, (0, 1].
    #[arg(long, value_parser = f32_positive_up_to(1.0))]
    pub ema: Option<f32>,
    /// Resolution the sampling distributions are built at, WIDTHxHEIGHT (default: the frame's).
    #[arg(long, value_parser = parse_size)]
    pub sampling_size: Option<(u32, u32)>,
    #[command(flatten)]
    pub sky: SkyArgs,
}

fn parse_ev_ramp(s: &str) -> Result<(f32, f32), String> {
    let (a, b) = s
        .split_once(':')
        .ok_or_else(|| format!("`{s}` is not START:END (e.g. -2:1)"))?;
    match (a.trim().parse::<f32>(), b.trim().parse::<f32>()) {
        (Ok(a), Ok(b)) if a.is_finite() && b.is_finite() => Ok((a, b)),
        _ => Err(format!("`{s}`: START and END must be numbers of stops")),
    }
}

/// Frames generated for `synthetic` or an animated image without --frame-count or --frames.
pub const DEFAULT_FRAME_COUNT: usize = 24;

impl EnvArgs {
    /// Whether the source is one image file (not `synthetic`, a sequence, a video or standard
    /// input).
    fn is_single_image(&self) -> bool {
        let spec = self.env.trim();
        !(spec.is_empty()
            || spec == "-"
            || spec.eq_ignore_ascii_case(source::SYNTHETIC_SPEC)
            || SequencePattern::looks_like_pattern(&self.env)
            || dynibl::io::video::has_video_extension(std::path::Path::new(spec)))
    }

    /// The frames generated without --frames: --frame-count, else one frame of a single image
    /// that neither --spin nor --exposure-ramp animates (every frame would be the same), else
    /// [`DEFAULT_FRAME_COUNT`].
    pub fn frame_count(&self) -> usize {
        self.frame_count.unwrap_or_else(|| {
            let still = self.spin == 0.0 && self.exposure_ramp.0 == self.exposure_ramp.1;
            if self.is_single_image() && still {
                1
            } else {
                DEFAULT_FRAME_COUNT
            }
        })
    }

    /// The frame numbers the run will write, where they are known before the source is read:
    /// --frames, the files of a sequence on disk, or 0 to --frame-count − 1 for a generated
    /// source; `None` for a video or standard input.
    pub fn planned_frames(&self) -> Option<Vec<i64>> {
        if let Some(r) = &self.frames {
            return Some(r.to_vec());
        }
        let spec = self.env.trim();
        if spec == "-" || dynibl::io::video::has_video_extension(std::path::Path::new(spec)) {
            return None;
        }
        if SequencePattern::looks_like_pattern(&self.env) {
            return SequencePattern::parse(&self.env).ok()?.discover().ok();
        }
        Some((0..self.frame_count() as i64).collect())
    }

    /// The files the source reads (none for `synthetic` and standard input).
    pub fn input_files(&self) -> Vec<PathBuf> {
        let spec = self.env.trim();
        if spec == "-" || spec.eq_ignore_ascii_case(source::SYNTHETIC_SPEC) || spec.is_empty() {
            return Vec::new();
        }
        if SequencePattern::looks_like_pattern(&self.env) {
            let Ok(pattern) = SequencePattern::parse(&self.env) else {
                return Vec::new();
            };
            let frames = match &self.frames {
                Some(r) => r.to_vec(),
                None => pattern.discover().unwrap_or_default(),
            };
            return frames.into_iter().map(|n| pattern.path(n)).collect();
        }
        vec![PathBuf::from(spec)]
    }

    /// Refuses a frame listed twice when each frame is written to a file of its own.
    ///
    /// # Errors
    /// [`dynibl::Error::Config`] naming --frames and the repeated frame.
    pub fn check_no_repeats(&self) -> Result<()> {
        match self
            .frames
            .as_ref()
            .and_then(|r| r.first_repeat().map(|f| (r, f)))
        {
            Some((range, frame)) => Err(dynibl::Error::config(
                "--frames",
                format!(
                    "`{range}` lists frame {frame} more than once, and each frame is written to \
                     a file of its own; list every frame once"
                ),
            )),
            None => Ok(()),
        }
    }

    /// Opens the source.
    pub fn open(&self) -> Result<Box<dyn EnvSource>> {
        let opts = SourceOptions {
            frames: self.frames.clone(),
            frame_rate: self.fps,
            frame_count: self.frame_count(),
            size: self.env_size,
            seed: self.sky_seed,
            rotation_deg_per_s: self.spin,
            exposure_ev: self.exposure_ramp,
            synthetic: self.sky.config(),
        };
        source::open(&self.env, &opts)
    }

    /// The filter settings.
    pub fn filter(&self) -> FilterConfig {
        FilterConfig {
            ema: self.ema,
            sampling_size: self.sampling_size,
        }
    }
}

/// The options of the stateful estimators: the particle filter (`--method pf`) and the
/// reservoir method (`restir`, `restir-unbiased`). Each method reads only its own.
#[derive(Debug, Clone, clap::Args)]
#[command(next_help_heading = "Particle filter (--method pf)")]
pub struct EstimatorArgs {
    /// Resample when the effective sample size falls below this fraction of the particles.
    #[arg(long, value_name = "FRACTION", default_value_t = PfOptions::default().ess_threshold)]
    pub pf_ess_threshold: f32,
    /// Resampling scheme: systematic, stratified or residual.
    #[arg(long, value_name = "SCHEME", default_value = "systematic")]
    pub pf_resampling: ResamplingScheme,
    /// Metropolis-Hastings moves per particle per frame (at most 64).
    #[arg(long, value_name = "K", default_value_t = PfOptions::default().moves)]
    pub pf_moves: u32,
    /// Share of the particles that move in each round of moves, (0, 1]; the others stay.
    #[arg(long, value_name = "FRACTION", default_value_t = PfOptions::default().move_fraction)]
    pub pf_move_fraction: f32,
    /// Kernel mix of the moves, `WALK:ENV:BRDF` (relative probabilities of the random walk and
    /// of independent proposals from the environment and from the BRDF).
    #[arg(long, value_name = "WALK:ENV:BRDF", value_parser = parse_kernel_mix, default_value = "0.5:0.25:0.25")]
    pub pf_kernel: KernelMix,
    /// Acceptance rate the random walk's width adapts towards.
    #[arg(long, value_name = "RATE", default_value_t = PfOptions::default().target_acceptance)]
    pub pf_target_acceptance: f32,
    /// Births per particle per frame: fresh directions that carry newly appearing light (0
    /// disables them).
    #[arg(long, value_name = "FRACTION", default_value_t = PfOptions::default().birth_fraction)]
    pub pf_births: f32,
    /// Normaliser: shared directions per frame from the environment distribution.
    #[arg(long, value_name = "N", default_value_t = NormaliserOptions::default().shared_env)]
    pub pf_shared_env: u32,
    /// Normaliser: shared directions per frame uniform on the sphere.
    #[arg(long, value_name = "N", default_value_t = NormaliserOptions::default().shared_uniform)]
    pub pf_shared_uniform: u32,
    /// Normaliser: samples per glossy point and frame for the non-Lambertian residual.
    #[arg(long, value_name = "N", default_value_t = NormaliserOptions::default().residual)]
    pub pf_residual: u32,
    /// Normaliser: how much of the last frame's residual estimate each frame carries over, in
    /// [0, 0.99] (less as the map changes; 0: a fresh estimate each frame).
    #[arg(long, value_name = "ALPHA", default_value_t = NormaliserOptions::default().memory)]
    pub pf_residual_memory: f32,
    /// Normaliser: lattice shifts per frame; each shading point sums over one, picked by a hash
    /// of the point and kept from frame to frame, so that the lattice's error is not shared by
    /// the whole image (1: one lattice for every point).
    #[arg(long, value_name = "S", default_value_t = NormaliserOptions::default().lattice_sets)]
    pub pf_lattice_sets: u32,
    /// Shadow rays per point and frame towards the bright texels (a sun), which then leave the
    /// particles' target (0: the particles cover the whole map).
    #[arg(long, value_name = "N", default_value_t = PfOptions::default().bright_rays)]
    pub pf_bright_rays: u32,
    /// Reservoirs: history cap, in multiples of the candidates (0: no temporal reuse).
    #[arg(long, value_name = "CAP", default_value_t = RestirOptions::default().history_cap, help_heading = "Reservoirs (--method restir, restir-unbiased)")]
    pub restir_history_cap: u32,
    /// Reservoirs: spatial neighbours merged per reservoir and frame (0: temporal only).
    #[arg(long, value_name = "K", default_value_t = RestirOptions::default().spatial_neighbours, help_heading = "Reservoirs (--method restir, restir-unbiased)")]
    pub restir_neighbours: u32,
    /// Reservoirs: radius in pixels within which spatial neighbours are drawn.
    #[arg(long, value_name = "PIXELS", default_value_t = RestirOptions::default().spatial_radius, help_heading = "Reservoirs (--method restir, restir-unbiased)")]
    pub restir_radius: f32,
    /// Reservoirs: keep occluded samples' weight for the next frame (no visibility reuse).
    #[arg(long, help_heading = "Reservoirs (--method restir, restir-unbiased)")]
    pub restir_no_visibility_reuse: bool,
    /// Light samples of env, brdf and mis: `independent` (each sample its own random numbers)
    /// or `sobol` (each technique's samples at a pixel's shading points form one
    /// Owen-scrambled Sobol' net: stratified, unbiased, less noise), on the CPU and the GPU.
    #[arg(long, value_enum, default_value_t = SamplerArg::Independent, help_heading = "Per-frame sampling (--method env, brdf, mis)")]
    pub sampler: SamplerArg,
    /// Environment samples of env and mis drawn in proportion to the luminance times a bound on
    /// the cosine at the shading normal (product sampling by cells of normals: few samples below
    /// a diffuse point's horizon, much less noise; unbiased). On the CPU.
    #[arg(long, help_heading = "Per-frame sampling (--method env, brdf, mis)")]
    pub env_cosine: bool,
    /// Smoother: lookahead in frames; frame t is written once frame t + L has been seen (0: the
    /// forward filter alone, from past frames only; default: the reach), at most 64.
    #[arg(
        long,
        value_name = "L",
        value_parser = u32_in(0, SmootherOptions::MAX_REACH),
        help_heading = "Smoother (--method smoother)"
    )]
    pub window: Option<u32>,
    /// Smoother: how many frames before each frame (and after it, without --window) its
    /// estimate pools, at most 64.
    #[arg(
        long,
        value_name = "R",
        default_value_t = 16,
        value_parser = u32_in(0, SmootherOptions::MAX_REACH),
        help_heading = "Smoother (--method smoother)"
    )]
    pub reach: u32,
}

fn parse_kernel_mix(s: &str) -> Result<KernelMix, String> {
    let parts: Vec<&str> = s.split(':').collect();
    let values: Vec<f32> = parts
        .iter()
        .map(|p| p.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| {
            format!("`{s}` is not WALK:ENV:BRDF with three numbers (e.g. 0.5:0.25:0.25)")
        })?;
    match values[..] {
        [a, b, c] if [a, b, c].iter().all(|x| x.is_finite() && *x >= 0.0) && a + b + c > 0.0 => {
            Ok(KernelMix {
                random_walk: a,
                environment: b,
                brdf: c,
            })
        }
        _ => Err(format!(
            "`{s}`: give three non-negative numbers WALK:ENV:BRDF, not all 0"
        )),
    }
}

impl EstimatorArgs {
    /// Checks the values that have a range.
    ///
    /// # Errors
    /// [`dynibl::Error::Config`] naming the flag.
    pub fn validate(&self) -> Result<()> {
        let unit = |name: &'static str, x: f32| {
            if (0.0..=1.0).contains(&x) {
                Ok(())
            } else {
                Err(dynibl::Error::config(name, format!("{x} is not in [0, 1]")))
            }
        };
        unit("--pf-ess-threshold", self.pf_ess_threshold)?;
        unit("--pf-target-acceptance", self.pf_target_acceptance)?;
        unit("--pf-move-fraction", self.pf_move_fraction)?;
        if !(0.0..=4.0).contains(&self.pf_births) {
            return Err(dynibl::Error::config(
                "--pf-births",
                format!("{} is not in [0, 4]", self.pf_births),
            ));
        }
        if self.pf_moves > 64 {
            return Err(dynibl::Error::config(
                "--pf-moves",
                format!("{} is more than 64", self.pf_moves),
            ));
        }
        if self.pf_bright_rays > PfOptions::MAX_BRIGHT_RAYS {
            return Err(dynibl::Error::config(
                "--pf-bright-rays",
                format!(
                    "{} is more than {}",
                    self.pf_bright_rays,
                    PfOptions::MAX_BRIGHT_RAYS
                ),
            ));
        }
        if self.pf_shared_env + self.pf_shared_uniform == 0 {
            return Err(dynibl::Error::config(
                "--pf-shared-env",
                "--pf-shared-env and --pf-shared-uniform cannot both be 0",
            ));
        }
        let max = NormaliserOptions::MAX_SHARED;
        for (name, v) in [
            ("--pf-shared-env", self.pf_shared_env),
            ("--pf-shared-uniform", self.pf_shared_uniform),
        ] {
            if v > max {
                return Err(dynibl::Error::config(
                    name,
                    format!("{v} is more than {max}"),
                ));
            }
        }
        if !(1..=NormaliserOptions::MAX_LATTICE_SETS).contains(&self.pf_lattice_sets) {
            return Err(dynibl::Error::config(
                "--pf-lattice-sets",
                format!(
                    "{} is not in [1, {}]",
                    self.pf_lattice_sets,
                    NormaliserOptions::MAX_LATTICE_SETS
                ),
            ));
        }
        if !(0.0..=NormaliserOptions::MAX_MEMORY).contains(&self.pf_residual_memory) {
            return Err(dynibl::Error::config(
                "--pf-residual-memory",
                format!(
                    "{} is not in [0, {}]",
                    self.pf_residual_memory,
                    NormaliserOptions::MAX_MEMORY
                ),
            ));
        }
        if self.pf_residual > NormaliserOptions::MAX_RESIDUAL {
            return Err(dynibl::Error::config(
                "--pf-residual",
                format!(
                    "{} is more than {}",
                    self.pf_residual,
                    NormaliserOptions::MAX_RESIDUAL
                ),
            ));
        }
        if self.restir_neighbours as usize > MAX_SPATIAL_NEIGHBOURS {
            return Err(dynibl::Error::config(
                "--restir-neighbours",
                format!(
                    "{} is more than {MAX_SPATIAL_NEIGHBOURS}",
                    self.restir_neighbours
                ),
            ));
        }
        if !(self.restir_radius.is_finite() && self.restir_radius >= 0.0) {
            return Err(dynibl::Error::config(
                "--restir-radius",
                format!("{} is not a radius in pixels", self.restir_radius),
            ));
        }
        Ok(())
    }

    /// `base` with these options (its budget fields kept).
    pub fn apply(&self, base: EstimatorConfig) -> EstimatorConfig {
        EstimatorConfig {
            pf: PfOptions {
                ess_threshold: self.pf_ess_threshold,
                resampling: self.pf_resampling,
                moves: self.pf_moves,
                move_fraction: self.pf_move_fraction,
                kernel: self.pf_kernel,
                target_acceptance: self.pf_target_acceptance,
                birth_fraction: self.pf_births,
                normaliser: NormaliserOptions {
                    shared_env: self.pf_shared_env,
                    shared_uniform: self.pf_shared_uniform,
                    residual: self.pf_residual,
                    memory: self.pf_residual_memory,
                    lattice_sets: self.pf_lattice_sets,
                },
                bright_rays: self.pf_bright_rays,
            },
            smoother: SmootherOptions {
                window: self.window,
                reach: self.reach,
            },
            restir: RestirOptions {
                history_cap: self.restir_history_cap,
                visibility_reuse: !self.restir_no_visibility_reuse,
                spatial_neighbours: self.restir_neighbours,
                spatial_radius: self.restir_radius,
            },
            sampler: match self.sampler {
                SamplerArg::Independent => LightSampler::Independent,
                SamplerArg::Sobol => LightSampler::Sobol,
            },
            ..base
        }
    }
}

/// The light-sample uniforms of the per-frame methods, as the command line names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SamplerArg {
    Independent,
    Sobol,
}

/// What a render needs besides its outputs: scene, estimator, budget, PNG look, EXR encoding,
/// environment. The options `dynibl render` and `dynibl stream` share, flattened into both;
/// each command adds its own outputs (`-o`, and `stream`'s pipeline options).
#[derive(Debug, clap::Args)]
pub struct RenderOptions {
    /// The scene: `builtin:sphere-plane`, `builtin:furnace-sphere`, `builtin:roughness-row`, or a
    /// .gltf/.glb file.
    #[arg(long, default_value = "builtin:sphere-plane")]
    pub scene: String,
    /// Estimator: env, brdf, mis, bir, bir-env, bir-brdf, pf (particle filter), restir,
    /// restir-unbiased, smoother (two-filter smoothing over recorded frames: each frame pools the
    /// light samples of the frames around it, see --window and --reach); and, on the filter's
    /// unshadowed integral without its particles: mis-cv (less a fresh MIS estimate of the
    /// blocked light, unbiased), ratio (times the visible share of fresh MIS samples, Heitz et
    /// al. 2018; biased), pf-fresh (the filter with its particles drawn afresh every frame).
    #[arg(long, default_value = "mis")]
    pub method: Method,
    /// Light samples (shadow rays) per shading point per frame (1 to 65536).
    #[arg(long, default_value_t = 4, value_parser = u32_in(1, MAX_SPP))]
    pub spp: u32,
    /// Candidates per shading point for `bir` (default: 8 × --spp; 1 to 2²⁰).
    #[arg(long, value_parser = u32_in(1, MAX_CANDIDATES))]
    pub candidates: Option<u32>,
    /// Seed of every random number.
    #[arg(long, default_value_t = 0)]
    pub seed: u32,
    /// Image size WIDTHxHEIGHT (default: the scene camera's aspect ratio, 256 wide): each side
    /// at most 32768, at most 2²⁶ pixels (e.g. 8192x8192). A run that needs more memory than
    /// the system grants stops before rendering.
    #[arg(long, value_parser = parse_image_size)]
    pub size: Option<(u32, u32)>,
    /// Fixed shading points per pixel (stratified; 1 = the pixel centre; at most 256, and at
    /// most 2²⁶ shading points in all).
    #[arg(long, default_value_t = 1, value_parser = u32_in(1, MAX_PIXEL_SAMPLES))]
    pub pixel_samples: u32,
    /// Tonemapped PNG sequence pattern.
    #[arg(long, value_name = "PATTERN")]
    pub png: Option<String>,
    /// Exposure of the PNGs in stops.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_finite_f32)]
    pub exposure: f32,
    /// Tone curve of the PNGs: aces, reinhard or clamp.
    #[arg(long, default_value = "aces")]
    pub tonemap: ToneCurve,
    /// EXR compression: none, rle, zip, zips, piz, pxr24, b44, b44a, dwaa, dwab.
    #[arg(long, default_value = "zip")]
    pub compression: Compression,
    /// Write 16-bit half-float EXRs.
    #[arg(long)]
    pub half: bool,
    /// Environment sampler: `alias` (O(1) per sample) or `binary` (binary search over CDFs).
    /// Both draw from the same distribution; only the binary search maps stratified uniforms
    /// to stratified directions. Default: `binary` with --sampler sobol, else `alias`.
    #[arg(long, value_enum)]
    pub env_sampler: Option<EnvSampler>,
    /// Where the estimator runs: `cpu`, `gpu` (wgpu; env, brdf, mis, bir; an error without an
    /// adapter) or `auto` (the GPU when there is one, else the CPU). The GPU samples the
    /// environment with the binary-search tables whatever --env-sampler says.
    #[arg(long, value_enum, default_value_t = Device::Cpu)]
    pub device: Device,
    /// Render only tile I of N (counted from 0): the image cut into N bands of whole rows, every
    /// frame, with that band's own temporal state. `dynibl assemble` puts the tiles back
    /// together, bit for bit the whole image's render (restir's spatial reuse stops at a
    /// tile's edge; see the README). On --device cpu.
    #[arg(long, value_name = "I/N", value_parser = parse_tile, conflicts_with = "region")]
    pub tile: Option<(u32, u32)>,
    /// Render only the rectangle of pixels X0 ≤ x < X1, Y0 ≤ y < Y1 of the image (as --tile).
    #[arg(long, value_name = "X0,Y0,X1,Y1")]
    pub region: Option<Region>,
    #[command(flatten)]
    pub estimator: EstimatorArgs,
    #[command(flatten)]
    pub env: EnvArgs,
}

/// The EXR attribute holding the whole image's size, `WIDTHxHEIGHT`.
pub const IMAGE_SIZE_ATTRIBUTE: &str = "dynibl.imageSize";
/// The EXR attribute holding the region of the whole image a file holds, `x0,y0,x1,y1`.
pub const REGION_ATTRIBUTE: &str = "dynibl.region";

/// The environment sampler, as the command line names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum EnvSampler {
    Alias,
    Binary,
}

impl EnvSampler {
    /// The distribution's sampler this names.
    pub fn kind(self) -> SamplerKind {
        match self {
            EnvSampler::Alias => SamplerKind::Alias,
            EnvSampler::Binary => SamplerKind::BinarySearch,
        }
    }

    /// The default for light samples drawn by `sampler`: the alias tables for independent
    /// uniforms (O(1) per sample); the binary search for a Sobol' net, since only a monotone
    /// map keeps the net's stratification (the alias method sends neighbouring uniforms to a
    /// bucket's own texel or to its alias, far apart).
    pub fn suiting(sampler: SamplerArg) -> Self {
        match sampler {
            SamplerArg::Independent => EnvSampler::Alias,
            SamplerArg::Sobol => EnvSampler::Binary,
        }
    }
}

impl RenderOptions {
    /// The estimator's parameters.
    pub fn estimator_config(&self) -> EstimatorConfig {
        self.estimator.apply(EstimatorConfig {
            spp: self.spp,
            candidates: self.candidates.unwrap_or(8 * self.spp).max(1),
            seed: self.seed,
            ..EstimatorConfig::default()
        })
    }

    /// The part of the `width × height` image to render: `--tile`, `--region` or the whole.
    ///
    /// # Errors
    /// [`dynibl::Error::Config`] naming the flag when the tile or region does not fit the image.
    pub fn region(&self, (width, height): (u32, u32)) -> Result<Region> {
        if let Some((i, n)) = self.tile {
            return Region::tile(i, n, width, height);
        }
        match self.region {
            Some(r) => {
                r.check_inside(width, height, "--region")?;
                Ok(r)
            }
            None => Ok(Region::full(width, height)),
        }
    }

    /// The options of the chosen method that shape its images beyond the budget and seed, as
    /// text (for the per-frame methods, a sampler other than the default and `--env-cosine`),
    /// so that `dynibl assemble` can check that tiles were rendered alike.
    fn method_options(&self) -> String {
        let config = self.estimator_config();
        match self.method {
            Method::ParticleFilter | Method::PfFresh => format!("{:?}", config.pf),
            Method::MisCv | Method::Ratio => {
                format!("{:?}, sampler {:?}", config.pf, config.sampler)
            }
            Method::Restir { .. } => format!("{:?}", config.restir),
            Method::Env | Method::Brdf | Method::Mis => {
                let mut options = Vec::new();
                if config.sampler != LightSampler::default() {
                    options.push(format!("sampler {:?}", config.sampler));
                }
                if self.env_cosine() {
                    options.push("env cosine".to_string());
                }
                options.join(", ")
            }
            _ => String::new(),
        }
    }

    /// The frames the run renders, as text: `--frames`, else `--frame-count`'s count from 0
    /// (or every frame of a sequence, video or stream).
    fn frames_text(&self) -> String {
        match &self.env.frames {
            Some(r) => r.to_string(),
            None => format!("default, count {}", self.env.frame_count()),
        }
    }

    /// The EXR encoding, with the run's parameters as header attributes: method, budget, seed,
    /// scene, environment, frames, filtering and method options (which the tiles of one image
    /// share), the whole image's size and the region of it the file holds.
    pub fn exr_options(
        &self,
        estimator: &str,
        points: &ShadingPoints,
        env: &str,
    ) -> ExrWriteOptions {
        let config = self.estimator_config();
        let (width, height) = points.image_size();
        ExrWriteOptions {
            compression: self.compression,
            precision: if self.half {
                Precision::Half
            } else {
                Precision::Float
            },
            attributes: vec![
                ("dynibl.method".into(), estimator.into()),
                ("dynibl.spp".into(), self.spp.to_string()),
                ("dynibl.candidates".into(), config.candidates.to_string()),
                ("dynibl.pixelSamples".into(), points.per_pixel().to_string()),
                ("dynibl.seed".into(), self.seed.to_string()),
                ("dynibl.scene".into(), self.scene.clone()),
                ("dynibl.environment".into(), env.into()),
                ("dynibl.frames".into(), self.frames_text()),
                ("dynibl.filter".into(), self.filter_text()),
                ("dynibl.methodOptions".into(), self.method_options()),
                (IMAGE_SIZE_ATTRIBUTE.into(), format!("{width}x{height}")),
                (REGION_ATTRIBUTE.into(), points.region().to_string()),
            ],
        }
    }

    /// What is done to the environment before sampling, as text: smoothing, sampling size,
    /// rotation, sampler.
    fn filter_text(&self) -> String {
        format!(
            "ema {:?}, sampling size {:?}, rotation {}, sampler {:?}",
            self.env.ema,
            self.env.sampling_size,
            self.env.env_rotation,
            self.env_sampler()
        )
    }

    /// The environment sampler: --env-sampler, else the one that suits --sampler.
    pub fn env_sampler(&self) -> EnvSampler {
        self.env_sampler
            .unwrap_or_else(|| EnvSampler::suiting(self.estimator.sampler))
    }

    /// The exposure and tone curve of the PNGs (and of an SDR video).
    pub fn display(&self) -> DisplayTransform {
        DisplayTransform {
            exposure: self.exposure,
            curve: self.tonemap,
        }
    }

    /// Whether the environment samples come from the cosine-bounded tables: `--env-cosine`
    /// with a method that samples the environment per frame (`env`, `mis`); the other methods
    /// never read them, so they are not built.
    pub fn env_cosine(&self) -> bool {
        self.estimator.env_cosine && matches!(self.method, Method::Env | Method::Mis)
    }

    /// The distribution options of the chosen sampler.
    pub fn distribution_options(&self) -> EnvDistributionOptions {
        EnvDistributionOptions {
            sampler: self.env_sampler().kind(),
            cosine: self.env_cosine(),
            ..Default::default()
        }
    }
}
