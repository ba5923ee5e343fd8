//! `dynibl stream`: renders a scene under an environment stream through the pipelined streamer
//! (source → filter + CDF → render → encode on their own threads), with stage profiling, PFM or
//! raw `gbrpf32le` frames on standard input and a PFM stream on standard output.

use super::args::{EnvArgs, EstimatorArgs};
use super::limits::{self, MAX_CANDIDATES, MAX_PIXEL_SAMPLES, MAX_SPP, RenderMemory};
use super::outputs::{self, Output};
use super::render::scene_file;
use super::signals::Interrupt;
use super::{
    CliError, f32_in, parse_finite_f32, parse_image_size, parse_positive_f64, parse_size, progress,
    u32_in, usize_in,
};
use dynibl::Error;
use dynibl::estimator::{self, EstimatorConfig, Method, ShadingPoints};
use dynibl::frame::Frame;
use dynibl::io::exr::{Compression, ExrWriteOptions, Precision};
use dynibl::io::pfm::{PfmRowOrder, PfmWriter};
use dynibl::output::stream::STDOUT_NAME;
use dynibl::output::tonemap::{DisplayTransform, ToneCurve};
use dynibl::output::video::{self, FrameRate, VideoCodec, VideoSinkOptions};
use dynibl::output::{ExrSequenceSink, FrameSink, PngSequenceSink};
use dynibl::pipeline::{
    self, EnvPreparer, MAX_CAPACITY, MAX_STAGE_THREADS, PipelineConfig, PipelineError, RenderJob,
    StageError, StopOnFlag,
};
use dynibl::sampling::env::{EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::EnvSource;
use dynibl::source::pattern::SequencePattern;
use dynibl::source::stream::{self as stdin_stream, StreamLayout};
use std::path::PathBuf;
use std::time::Instant;

/// What a render needs besides its outputs: scene, estimator, budget, PNG look, EXR encoding,
/// environment. The options `dynibl render` and `dynibl stream` share.
#[derive(Debug, clap::Args)]
pub struct RenderOptions {
    /// The scene: `builtin:sphere-plane`, `builtin:furnace-sphere`, `builtin:roughness-row`, or a
    /// .gltf/.glb file.
    #[arg(long, default_value = "builtin:sphere-plane")]
    pub(crate) scene: String,
    /// Estimator: env, brdf, mis, bir, bir-env, bir-brdf, pf (particle filter), restir,
    /// restir-unbiased.
    #[arg(long, default_value = "mis")]
    pub(crate) method: Method,
    /// Light samples (shadow rays) per shading point per frame (1 to 65536).
    #[arg(long, default_value_t = 4, value_parser = u32_in(1, MAX_SPP))]
    pub(crate) spp: u32,
    /// Candidates per shading point for `bir` (default: 8 × --spp; 1 to 2²⁰).
    #[arg(long, value_parser = u32_in(1, MAX_CANDIDATES))]
    pub(crate) candidates: Option<u32>,
    /// Seed of every random number.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u32,
    /// Image size WIDTHxHEIGHT (default: the scene camera's aspect ratio, 256 wide): each side
    /// at most 32768, at most 2²⁶ pixels (e.g. 8192x8192). A run that needs more memory than
    /// the system grants stops before rendering.
    #[arg(long, value_parser = parse_image_size)]
    pub(crate) size: Option<(u32, u32)>,
    /// Fixed shading points per pixel (stratified; 1 = the pixel centre; at most 256, and at
    /// most 2²⁶ shading points in all).
    #[arg(long, default_value_t = 1, value_parser = u32_in(1, MAX_PIXEL_SAMPLES))]
    pub(crate) pixel_samples: u32,
    /// Tonemapped PNG sequence pattern.
    #[arg(long, value_name = "PATTERN")]
    pub(crate) png: Option<String>,
    /// Exposure of the PNGs in stops.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_finite_f32)]
    pub(crate) exposure: f32,
    /// Tone curve of the PNGs: aces, reinhard or clamp.
    #[arg(long, default_value = "aces")]
    pub(crate) tonemap: ToneCurve,
    /// EXR compression: none, rle, zip, zips, piz, pxr24, b44, b44a, dwaa, dwab.
    #[arg(long, default_value = "zip")]
    pub(crate) compression: Compression,
    /// Write 16-bit half-float EXRs.
    #[arg(long)]
    pub(crate) half: bool,
    /// Environment sampler: `alias` (O(1) per sample) or `binary` (binary search over CDFs).
    /// Both draw from the same distribution.
    #[arg(long, value_enum, default_value_t = EnvSampler::Alias)]
    pub(crate) env_sampler: EnvSampler,
    #[command(flatten)]
    pub(crate) estimator: EstimatorArgs,
    #[command(flatten)]
    pub(crate) env: EnvArgs,
}

/// The environment sampler, as the command line names it.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub(crate) enum EnvSampler {
    Alias,
    Binary,
}

impl RenderOptions {
    /// The estimator's parameters.
    fn estimator_config(&self) -> EstimatorConfig {
        self.estimator.apply(EstimatorConfig {
            spp: self.spp,
            candidates: self.candidates.unwrap_or(8 * self.spp).max(1),
            seed: self.seed,
            ..EstimatorConfig::default()
        })
    }

    /// The EXR encoding, with the run's parameters as header attributes.
    fn exr_options(&self, estimator: &str, points: &ShadingPoints, env: &str) -> ExrWriteOptions {
        let config = self.estimator_config();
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
            ],
        }
    }

    /// The distribution options of the chosen sampler.
    fn distribution_options(&self) -> EnvDistributionOptions {
        EnvDistributionOptions {
            sampler: match self.env_sampler {
                EnvSampler::Alias => SamplerKind::Alias,
                EnvSampler::Binary => SamplerKind::BinarySearch,
            },
            ..Default::default()
        }
    }
}

/// The help heading of the options only `stream` has.
const HEADING: &str = "Output and pipeline";

/// Render a scene lit by an environment stream through the pipelined streamer.
///
/// The source, the filter and CDF rebuild, the estimator and the encoders run on threads of
/// their own, joined by bounded queues (--queue frames each), so reading, filtering, rendering
/// and writing overlap. The options are those of `dynibl render`, and more:
///
/// `--env -` reads frames of linear light from standard input: concatenated PFM frames (what
/// `ffmpeg … -c:v pfm -f image2pipe -` writes), or with --video-size headerless planar
/// gbrpf32le (`ffmpeg … -f rawvideo -`). From a PQ or HLG video the frames must be linearised
/// first (`-vf zscale=t=linear:npl=100:p=bt709,format=gbrpf32le`: 1.0 = 100 cd/m², as
/// `--env FILE` decodes a video itself); without it they carry PQ/HLG code values.
///
/// `-o -` writes the rendered frames to standard output as a PFM stream, for
/// `ffmpeg -f image2pipe -c:v pfm -i - …`; --video writes an H.264 SDR, HEVC HDR10 or FFV1
/// video, finalised even when the run stops on an error.
///
/// --profile prints each stage's busy, starved and blocked time and queue occupancy, and names
/// the bottleneck.
///
/// Example: ffmpeg -i hdr.mkv -vf 'scale=1024:512,zscale=t=linear:npl=100:p=bt709,format=gbrpf32le'
///          -f rawvideo - | dynibl stream --env - --video-size 1024x512 --framerate 30
///          -o 'out/frame.%04d.exr' --profile
#[derive(Debug, clap::Args)]
pub struct StreamArgs {
    #[command(flatten)]
    render: RenderOptions,
    /// Output: an EXR sequence pattern, or `-` for a PFM stream on standard output.
    #[arg(
        short,
        long,
        value_name = "PATTERN|-",
        help_heading = HEADING
    )]
    output: Option<String>,
    /// Print the stage profile (busy, starved and blocked time per stage, queue occupancy,
    /// bottleneck) to standard error at the end.
    #[arg(long, help_heading = HEADING)]
    profile: bool,
    /// Write the stage profile as JSON to FILE.
    #[arg(long, value_name = "FILE", help_heading = HEADING)]
    profile_json: Option<PathBuf>,
    /// With `--env -`: read headerless planar gbrpf32le frames of this size, WIDTHxHEIGHT
    /// (without it, standard input is read as PFM frames).
    #[arg(long, value_parser = parse_size, help_heading = HEADING)]
    video_size: Option<(u32, u32)>,
    /// With `--env -`: frames per second of the stream on standard input (default: --fps).
    #[arg(long, value_parser = parse_positive_f64, help_heading = HEADING)]
    framerate: Option<f64>,
    /// Row order of PFM frames on standard input and output: `top-down` (ffmpeg's and
    /// Photoshop's) or `bottom-up` (Netpbm's and GIMP's).
    #[arg(long, default_value = "top-down", value_name = "ORDER", help_heading = HEADING)]
    pfm_rows: PfmRowOrder,
    /// Encoded video output: .mp4, .mov or .m4v (h264, hevc) or .mkv (any codec), finalised even
    /// when the run stops on an error.
    #[arg(long, value_name = "FILE", help_heading = HEADING)]
    video: Option<PathBuf>,
    /// Codec of --video: `h264` (8-bit SDR, tonemapped with --exposure and --tonemap, BT.709),
    /// `hevc` (Main10 HDR10: PQ, BT.2020, mastering and content-light metadata) or `ffv1`
    /// (lossless 16-bit linear, .mkv only).
    #[arg(long, default_value = "h264", value_name = "CODEC", help_heading = HEADING)]
    video_codec: VideoCodec,
    /// Constant rate factor of --video for h264/hevc, 0–51, lower is better (default 18 for
    /// h264, 20 for hevc).
    #[arg(long, value_name = "CRF", value_parser = f32_in(0.0, 51.0), help_heading = HEADING)]
    video_crf: Option<f32>,
    /// Frames each queue between two stages holds (0 to 64; each frame held costs its memory).
    #[arg(long, default_value_t = PipelineConfig::default().capacity, value_parser = usize_in(0, MAX_CAPACITY), help_heading = HEADING)]
    queue: usize,
    /// Threads of the pools the source, filter and encode stages each run their parallel work
    /// on (0: share rayon's global pool with the renderer; default: half the cores; at most
    /// 256).
    #[arg(long, value_name = "N", value_parser = usize_in(0, MAX_STAGE_THREADS), help_heading = HEADING)]
    stage_threads: Option<usize>,
}

/// Advances the progress bar, as the last sink of the encode stage.
struct ProgressSink(indicatif::ProgressBar);

impl FrameSink for ProgressSink {
    fn write(&mut self, _: &Frame) -> dynibl::Result<()> {
        self.0.inc(1);
        Ok(())
    }

    fn finish(&mut self) -> dynibl::Result<()> {
        Ok(())
    }
}

/// Opens the environment: standard input for `--env -`, else as `dynibl render` does.
fn open_source(a: &StreamArgs) -> Result<Box<dyn EnvSource>, CliError> {
    let env = &a.render.env;
    if env.env.trim() == "-" {
        let rate = a.framerate.unwrap_or(env.fps);
        let layout = match a.video_size {
            Some((w, h)) => StreamLayout::RawGbrpf32le(w, h),
            None => StreamLayout::Pfm(a.pfm_rows),
        };
        return Ok(stdin_stream::open_stdin(layout, rate)?);
    }
    if a.video_size.is_some() || a.framerate.is_some() {
        return Err(Error::config(
            "--video-size/--framerate",
            "they describe a stream on standard input; give --env - (or use --fps)",
        )
        .into());
    }
    Ok(env.open()?)
}

/// Whether `e` is standard output closed by its reader.
fn is_closed_stdout(e: &PipelineError) -> bool {
    matches!(
        &e.cause,
        StageError::Failed(Error::Io { path, source })
            if path.as_os_str() == STDOUT_NAME && source.kind() == std::io::ErrorKind::BrokenPipe
    )
}

pub fn run(a: StreamArgs) -> Result<(), CliError> {
    let r = &a.render;
    r.estimator.validate()?;
    if a.output.is_none() && r.png.is_none() && a.video.is_none() {
        return Err(Error::config(
            "output",
            "give -o PATTERN (EXR), -o - (PFM on standard output), --png PATTERN and/or \
             --video FILE",
        )
        .into());
    }
    if a.output.as_deref() == Some("-") && std::io::IsTerminal::is_terminal(&std::io::stdout()) {
        return Err(Error::config(
            "-o -",
            "standard output is a terminal; pipe the PFM stream into a program (or a file)",
        )
        .into());
    }
    let exr_pattern = match a.output.as_deref() {
        Some("-") | None => None,
        Some(p) => Some(SequencePattern::parse(p)?),
    };
    let png_pattern = r.png.as_deref().map(SequencePattern::parse).transpose()?;
    if exr_pattern.is_some() || png_pattern.is_some() {
        r.env.check_no_repeats()?;
    }
    let defaults = PipelineConfig::default();
    let config = PipelineConfig {
        capacity: a.queue,
        stage_threads: a.stage_threads.unwrap_or(defaults.stage_threads),
        ..defaults
    };
    config.validate()?;
    let interrupt = Interrupt::install();

    let t0 = Instant::now();
    let scene = Scene::load(
        &r.scene,
        &LoadOptions {
            size: r.size,
            ..Default::default()
        },
    )?;
    let size = (scene.camera().width(), scene.camera().height());
    limits::check_render_size(size, r.pixel_samples)?;
    let source = open_source(&a)?;
    tracing::info!("environment: {}", source.describe());

    let mut outputs = Vec::new();
    outputs.extend(exr_pattern.iter().map(|p| Output::sequence("-o", p)));
    outputs.extend(png_pattern.iter().map(|p| Output::sequence("--png", p)));
    outputs.extend(a.video.iter().map(|v| Output::file("--video", v)));
    let reads_stdin = r.env.env.trim() == "-";
    let mut inputs = if reads_stdin {
        Vec::new()
    } else {
        r.env.input_files()
    };
    inputs.extend(scene_file(&r.scene));
    let frames = if reads_stdin {
        None
    } else {
        r.env.planned_frames()
    };
    let _locks = outputs::prepare(&outputs, &inputs, frames.as_deref())?;
    let memory = RenderMemory {
        size,
        pixel_samples: r.pixel_samples,
        spp: r.spp,
        method: r.method,
        env_texels: source.size().map(|(w, h)| u64::from(w) * u64::from(h)),
        // Every queue full, a frame in each stage, and the recycled distributions.
        frames_in_flight: 3 * a.queue as u64 + 6,
    };
    limits::ensure_memory(
        &format!(
            "a {}x{} render with {} shading points and queues of {} frames",
            size.0,
            size.1,
            memory.points(),
            a.queue
        ),
        memory.bytes(),
    )?;
    let points = ShadingPoints::build(&scene, r.pixel_samples);
    tracing::info!(
        "scene {}: {}x{}, {} triangles, {} surface points, ready in {:.2?}",
        r.scene,
        points.width(),
        points.height(),
        scene.mesh().len(),
        points.surface_count(),
        t0.elapsed()
    );
    let prepare = EnvPreparer::new(r.env.filter(), r.env.env_rotation, r.distribution_options())?;
    let invalid = prepare.invalid_texels();
    let estimator = estimator::estimator(r.method, r.estimator_config());
    let method = estimator.name();

    let mut sinks: Vec<Box<dyn FrameSink>> = Vec::new();
    if a.output.as_deref() == Some("-") {
        sinks.push(Box::new(PfmWriter::stdout().with_row_order(a.pfm_rows)));
    }
    if let Some(p) = exr_pattern {
        let options = r.exr_options(method, &points, &source.describe());
        sinks.push(Box::new(ExrSequenceSink::new(p, options)));
    }
    if let Some(p) = png_pattern {
        let display = DisplayTransform {
            exposure: r.exposure,
            curve: r.tonemap,
        };
        sinks.push(Box::new(PngSequenceSink::new(p, display)));
    }
    if let Some(path) = &a.video {
        let options = VideoSinkOptions {
            codec: a.video_codec,
            frame_rate: FrameRate::from_fps(source.frame_rate())?,
            crf: a.video_crf,
            display: DisplayTransform {
                exposure: r.exposure,
                curve: r.tonemap,
            },
            ..Default::default()
        };
        let sink = video::open_sink(path, points.width(), points.height(), &options)?;
        sinks.push(Box::new(sink));
    }
    let source = Box::new(StopOnFlag::new(source, interrupt.flag()));
    let bar = progress::frames(source.len_hint(), "stream");
    sinks.push(Box::new(ProgressSink(bar.clone())));

    let job = RenderJob {
        estimator,
        points: &points,
        bvh: scene.bvh(),
    };
    let result = pipeline::run(source, prepare, job, sinks, &config);
    bar.finish_and_clear();
    if let Some(summary) = invalid.summary() {
        tracing::warn!("{summary}");
    }
    let report = match &result {
        Ok(report) => report,
        Err(e) => &*e.report,
    };
    if let Some(path) = &a.profile_json {
        report.write_json(path)?;
    }
    if a.profile {
        eprintln!("{report}");
    }
    if let (Ok(report), Some(signal)) = (&result, interrupt.received()) {
        return Err(CliError::Interrupted {
            signal,
            frames: report.frames,
        });
    }
    match result {
        Ok(report) => {
            let (frames, secs) = (report.frames, report.wall_s.max(1e-9));
            eprintln!(
                "{frames} frames with {method} at {} spp: {:.2} frames/s through the pipeline \
                 (bottleneck: {}), {:.2} M shadow rays/s, {:.2?} in all",
                r.spp,
                report.frames_per_s,
                report.bottleneck,
                report.shadow_rays as f64 / secs / 1e6,
                t0.elapsed()
            );
            Ok(())
        }
        // The reader of a PFM stream on standard output went away: its choice, not a failure.
        Err(e) if is_closed_stdout(&e) => {
            Err(CliError::Output(std::io::ErrorKind::BrokenPipe.into()))
        }
        Err(e) => {
            tracing::error!("{}", e.summary());
            match e.cause {
                StageError::Failed(cause) => Err(cause.into()),
                // A bug: the panic was reported where it happened; end as a panic does.
                StageError::Panicked(message) => std::panic::resume_unwind(Box::new(message)),
            }
        }
    }
}
