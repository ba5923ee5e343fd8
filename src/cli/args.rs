//! Option groups shared by several commands: the synthetic sky's parameters and the environment
//! source with its filtering.

use super::{parse_frames, parse_size};
use dynibl::Result;
use dynibl::filter::FilterConfig;
use dynibl::source::pattern::FrameRange;
use dynibl::source::synthetic::SyntheticConfig;
use dynibl::source::{self, EnvSource, SourceOptions};

/// Parameters of the built-in synthetic sky.
#[derive(Debug, Clone, clap::Args)]
#[command(next_help_heading = "Synthetic sky")]
pub struct SkyArgs {
    /// Speed of the sun along its arc, degrees per second.
    #[arg(long, default_value_t = SyntheticConfig::default().sun_speed)]
    pub sun_speed: f32,
    /// Sun luminance relative to the clear zenith sky (10⁴–10⁵ is a real sun).
    #[arg(long, default_value_t = SyntheticConfig::default().sun_intensity)]
    pub sun_intensity: f32,
    /// Angular radius of the sun disk, degrees.
    #[arg(long, default_value_t = SyntheticConfig::default().sun_radius_deg)]
    pub sun_radius: f32,
    /// Where the sun starts on its arc, degrees from sunrise (90 = highest).
    #[arg(long, default_value_t = SyntheticConfig::default().sun_start_deg)]
    pub sun_start: f32,
    /// Fraction of the sky covered by cloud, 0 to 1 (0: a clear sky).
    #[arg(long, default_value_t = SyntheticConfig::default().cloud_cover)]
    pub cloud_cover: f32,
    /// Wind speed of the clouds, cloud sizes per second.
    #[arg(long, default_value_t = SyntheticConfig::default().cloud_speed)]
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
    #[arg(long, default_value_t = 24)]
    pub frame_count: usize,
    /// Frames per second of the environment stream.
    #[arg(long, default_value_t = 30.0)]
    pub fps: f64,
    /// Size of synthetic environment frames, WIDTHxHEIGHT.
    #[arg(long, value_parser = parse_size, default_value = "1024x512")]
    pub env_size: (u32, u32),
    /// Seed of the synthetic sky's clouds and lights.
    #[arg(long, default_value_t = 0)]
    pub sky_seed: u32,
    /// Spin of an animated image about +Y, degrees per second.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub spin: f64,
    /// Exposure ramp of an animated image, `START:END` in EV over the frames.
    #[arg(long, value_parser = parse_ev_ramp, default_value = "0:0", allow_hyphen_values = true)]
    pub exposure_ramp: (f32, f32),
    /// Fixed rotation of the environment about +Y, degrees.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub env_rotation: f64,
    /// Temporal smoothing: weight of each new frame in an exponential moving average, (0, 1].
    #[arg(long)]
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

impl EnvArgs {
    /// Opens the source.
    pub fn open(&self) -> Result<Box<dyn EnvSource>> {
        let opts = SourceOptions {
            frames: self.frames.clone(),
            frame_rate: self.fps,
            frame_count: self.frame_count,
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
