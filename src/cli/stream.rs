//! `dynibl stream`: renders a scene under an environment stream through the pipelined streamer
//! (source → filter + CDF → render → encode on their own threads), with stage profiling, PFM or
//! raw `gbrpf32le` frames on standard input and a PFM stream on standard output. The run is
//! assembled by the render path `dynibl render` shares ([`super::render_path`]).

use super::args::RenderOptions;
use super::render_path::{Environment, Outputs, RenderPath, Schedule, VideoOutput};
use super::{CliError, f32_in, parse_positive_f64, parse_size, usize_in};
use dynibl::Error;
use dynibl::io::pfm::PfmRowOrder;
use dynibl::output::stream::STDOUT_NAME;
use dynibl::output::video::VideoCodec;
use dynibl::pipeline::{
    self, MAX_CAPACITY, MAX_STAGE_THREADS, PipelineConfig, PipelineError, StageError,
};
use dynibl::source::pattern::SequencePattern;
use dynibl::source::stream::{self as stdin_stream, StreamLayout};
use std::path::PathBuf;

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

/// Opens the environment: standard input for `--env -`, else as `dynibl render` does.
fn open_source(a: &StreamArgs) -> Result<Environment, CliError> {
    let env = &a.render.env;
    if env.env.trim() == "-" {
        let rate = a.framerate.unwrap_or(env.fps);
        let layout = match a.video_size {
            Some((w, h)) => StreamLayout::RawGbrpf32le(w, h),
            None => StreamLayout::Pfm(a.pfm_rows),
        };
        return Ok(Environment::stdin(stdin_stream::open_stdin(layout, rate)?));
    }
    if a.video_size.is_some() || a.framerate.is_some() {
        return Err(Error::config(
            "--video-size/--framerate",
            "they describe a stream on standard input; give --env - (or use --fps)",
        )
        .into());
    }
    Ok(Environment::open(env)?)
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
    let exr = match a.output.as_deref() {
        Some("-") | None => None,
        Some(p) => Some(SequencePattern::parse(p)?),
    };
    let png = r.png.as_deref().map(SequencePattern::parse).transpose()?;
    let outputs = Outputs {
        pfm: (a.output.as_deref() == Some("-")).then_some(a.pfm_rows),
        exr,
        png,
        video: a.video.clone().map(|path| VideoOutput {
            path,
            codec: a.video_codec,
            crf: a.video_crf,
        }),
    };
    if outputs.has_sequences() {
        r.env.check_no_repeats()?;
    }
    let defaults = PipelineConfig::default();
    let config = PipelineConfig {
        capacity: a.queue,
        stage_threads: a.stage_threads.unwrap_or(defaults.stage_threads),
        ..defaults
    };
    config.validate()?;

    let path = RenderPath {
        options: r,
        outputs,
        schedule: Schedule::Pipelined { queue: a.queue },
    };
    let open = || {
        let env = open_source(&a)?;
        tracing::info!("environment: {}", env.source.describe());
        Ok(env)
    };
    let ran = path.run(open, |run| {
        pipeline::run(run.source, run.prepare, run.job, run.sinks, &config)
    })?;
    let (method, result) = (ran.method, ran.value);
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
    if let (Ok(report), Some(signal)) = (&result, ran.interrupt.received()) {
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
                ran.started.elapsed()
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
