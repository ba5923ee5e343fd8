//! The one render path of `dynibl render` and `dynibl stream`: from the options they share
//! ([`RenderOptions`]), where the frames go ([`Outputs`]) and how they run ([`Schedule`]),
//! [`RenderPath::run`] assembles source → prepare → estimator → sinks once — scene, environment,
//! output checks and locks, memory check, shading points, [`EnvPreparer`], estimator, EXR, PNG,
//! PFM and video sinks, the stop on a signal and the progress bar — and hands the parts to the
//! command's driver: `render` runs them one frame at a time on this thread ([`Run::one_by_one`]),
//! `stream` through the pipelined streamer (`pipeline::run`), which renders the same images.

use super::CliError;
use super::args::{EnvArgs, RenderOptions};
use super::device::{Device, Renderer};
use super::limits::{self, RenderMemory};
use super::outputs::{self, Output, OutputLocks};
use super::progress;
use super::signals::Interrupt;
use dynibl::Error;
use dynibl::estimator::smoother::Smoother;
use dynibl::estimator::{FrameInput, Method, RenderStats, ShadingPoints};
use dynibl::frame::RenderedFrame;
use dynibl::io::pfm::PfmRowOrder;
use dynibl::io::pfm::PfmWriter;
use dynibl::output::video::{self, FrameRate, VideoCodec, VideoSinkOptions};
use dynibl::output::{ExrSequenceSink, FrameSink, PngSequenceSink};
use dynibl::pipeline::FrameRenderer;
use dynibl::pipeline::{EnvPreparer, Prepare, RenderJob, StopOnFlag};
use dynibl::sampling::env::SamplerKind;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::EnvSource;
use dynibl::source::pattern::SequencePattern;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// Where the rendered frames go, each output already checked by its command's flags.
#[derive(Debug, Default)]
pub struct Outputs {
    /// A PFM stream on standard output, with its row order (`stream -o -`).
    pub pfm: Option<PfmRowOrder>,
    /// An EXR sequence (`-o PATTERN`).
    pub exr: Option<SequencePattern>,
    /// A tonemapped PNG sequence (`--png PATTERN`).
    pub png: Option<SequencePattern>,
    /// An encoded video (`stream --video FILE`).
    pub video: Option<VideoOutput>,
}

/// A video output and its encoding.
#[derive(Debug)]
pub struct VideoOutput {
    /// The file (`--video`).
    pub path: PathBuf,
    /// The codec (`--video-codec`).
    pub codec: VideoCodec,
    /// The constant rate factor (`--video-crf`; `None`: the codec's default).
    pub crf: Option<f32>,
}

impl Outputs {
    /// Whether each frame is written to a file of its own (an EXR or PNG sequence).
    pub fn has_sequences(&self) -> bool {
        self.exr.is_some() || self.png.is_some()
    }

    /// The files the run writes, named by their flags, for the overwrite checks and locks.
    fn files(&self) -> Vec<Output> {
        let mut files = Vec::new();
        files.extend(self.exr.iter().map(|p| Output::sequence("-o", p)));
        files.extend(self.png.iter().map(|p| Output::sequence("--png", p)));
        files.extend(self.video.iter().map(|v| Output::file("--video", &v.path)));
        files
    }

    /// The sinks in the order each frame is written to them: PFM, EXR, PNG, video.
    fn sinks(
        self,
        options: &RenderOptions,
        method: &str,
        points: &ShadingPoints,
        source: &dyn EnvSource,
    ) -> Result<Vec<Box<dyn FrameSink>>, Error> {
        let mut sinks: Vec<Box<dyn FrameSink>> = Vec::new();
        if let Some(rows) = self.pfm {
            sinks.push(Box::new(PfmWriter::stdout().with_row_order(rows)));
        }
        if let Some(p) = self.exr {
            let exr = options.exr_options(method, points, &source.describe());
            sinks.push(Box::new(ExrSequenceSink::new(p, exr)));
        }
        if let Some(p) = self.png {
            sinks.push(Box::new(PngSequenceSink::new(p, options.display())));
        }
        if let Some(v) = self.video {
            let encoding = VideoSinkOptions {
                codec: v.codec,
                frame_rate: FrameRate::from_fps(source.frame_rate())?,
                crf: v.crf,
                display: options.display(),
                ..Default::default()
            };
            let sink = video::open_sink(&v.path, points.width(), points.height(), &encoding)?;
            sinks.push(Box::new(sink));
        }
        Ok(sinks)
    }
}

/// How the frames run, which sets the memory they need at once and the progress bar's name.
#[derive(Clone, Copy, Debug)]
pub enum Schedule {
    /// One frame at a time on this thread (`dynibl render`, [`Run::one_by_one`]).
    OneByOne,
    /// Through the pipeline, with queues of `queue` frames between its stages (`dynibl stream`).
    Pipelined {
        /// Frames each queue holds (`--queue`).
        queue: usize,
    },
}

impl Schedule {
    /// The frames held at once.
    fn frames_in_flight(self) -> u64 {
        match self {
            Schedule::OneByOne => 1,
            // Every queue full, a frame in each stage, and the recycled distributions.
            Schedule::Pipelined { queue } => 3 * queue as u64 + 6,
        }
    }

    /// The run, as the memory check names it.
    fn describe(self, (width, height): (u32, u32), points: u64) -> String {
        let render = format!("a {width}x{height} render with {points} shading points");
        match self {
            Schedule::OneByOne => render,
            Schedule::Pipelined { queue } => format!("{render} and queues of {queue} frames"),
        }
    }

    /// The progress bar's name.
    fn label(self) -> &'static str {
        match self {
            Schedule::OneByOne => "render",
            Schedule::Pipelined { .. } => "stream",
        }
    }
}

/// The environment a run reads, opened: the source, and what the output checks need to know
/// about it.
pub struct Environment {
    /// The source.
    pub source: Box<dyn EnvSource>,
    /// The files it reads, which no output may overwrite.
    pub inputs: Vec<PathBuf>,
    /// The frame numbers the run will write, where they are known before the source is read.
    pub frames: Option<Vec<i64>>,
}

impl Environment {
    /// The environment `--env` names, opened by [`EnvArgs::open`].
    ///
    /// # Errors
    /// Whatever opening the source fails with.
    pub fn open(env: &EnvArgs) -> dynibl::Result<Self> {
        let source = env.open()?;
        Ok(Environment {
            source,
            inputs: env.input_files(),
            frames: env.planned_frames(),
        })
    }

    /// `source` reading standard input: no input files, frame numbers not known in advance.
    pub fn stdin(source: Box<dyn EnvSource>) -> Self {
        Environment {
            source,
            inputs: Vec::new(),
            frames: None,
        }
    }
}

/// What a command asks to be rendered: the shared options, its outputs and its schedule.
#[derive(Debug)]
pub struct RenderPath<'a> {
    /// The options `render` and `stream` share.
    pub options: &'a RenderOptions,
    /// Where the frames go.
    pub outputs: Outputs,
    /// How they run.
    pub schedule: Schedule,
}

/// The assembled run, for the command's driver: the source (ending early on a signal), the
/// filter stage's work, the render stage's and the sinks, the progress bar last among them.
pub struct Run<'a> {
    /// The environment frames.
    pub source: Box<dyn EnvSource>,
    /// Sanitise, smooth, rotate, build the sampling distribution.
    pub prepare: EnvPreparer,
    /// The estimator with the shading points and geometry.
    pub job: RenderJob<'a>,
    /// Every output, then the progress bar.
    pub sinks: Vec<Box<dyn FrameSink>>,
}

/// What a run leaves its command: the driver's result, the estimator's name, the signal
/// handlers (to ask whether a signal stopped the run), when the run started, and the outputs'
/// locks, held until dropped.
pub struct Ran<T> {
    /// The driver's result.
    pub value: T,
    /// The estimator's name.
    pub method: &'static str,
    /// The handlers of SIGINT and SIGTERM, installed before the scene was loaded.
    pub interrupt: Interrupt,
    /// When the run started (before the scene was loaded).
    pub started: Instant,
    /// The outputs' locks.
    _locks: OutputLocks,
}

impl RenderPath<'_> {
    /// Installs the signal handlers, loads the scene, opens the environment (`open`: each
    /// command names its source), checks and locks the outputs, checks the memory, builds the
    /// shading points, the preparation, the estimator and the sinks, and runs `drive` on them;
    /// then clears the progress bar and warns once about invalid environment texels.
    ///
    /// # Errors
    /// Whatever assembling the run fails with, before any frame is read; the driver's own
    /// failures are in its result.
    pub fn run<T>(
        self,
        open: impl FnOnce() -> Result<Environment, CliError>,
        drive: impl FnOnce(Run<'_>) -> T,
    ) -> Result<Ran<T>, CliError> {
        let RenderPath {
            options: r,
            outputs,
            schedule,
        } = self;
        let interrupt = Interrupt::install();
        let started = Instant::now();
        let scene = Scene::load(
            &r.scene,
            &LoadOptions {
                size: r.size,
                ..Default::default()
            },
        )?;
        let image = (scene.camera().width(), scene.camera().height());
        limits::check_render_size(image, r.pixel_samples)?;
        let region = r.region(image)?;
        let size = (region.width(), region.height());
        let device = tile_device(r.device, region.is_full(image.0, image.1))?;
        let device = super::device::cosine_device(device, r.env_cosine())?;
        let Environment {
            source,
            mut inputs,
            frames,
        } = open()?;
        inputs.extend(scene_file(&r.scene));
        let locks = outputs::prepare(&outputs.files(), &inputs, frames.as_deref())?;
        let env_texels = source.size().map(|(w, h)| u64::from(w) * u64::from(h));
        // The smoother holds the frames within its reach and lookahead.
        let smoother = r.estimator_config().smoother;
        let window = (r.method == Method::Smoother).then(|| {
            let held = u64::from(smoother.held_frames());
            source.len_hint().map_or(held, |n| held.min(n as u64))
        });
        let memory = RenderMemory {
            size,
            pixel_samples: r.pixel_samples,
            spp: r.spp,
            method: r.method,
            env_texels,
            env_cosine: r.env_cosine(),
            frames_in_flight: schedule.frames_in_flight(),
            held_frames: window.unwrap_or(0),
        };
        limits::ensure_memory(&schedule.describe(size, memory.points()), memory.bytes())?;
        if let Some(held) = window {
            let config = r.estimator_config();
            let per_frame = Smoother::bytes_per_window_frame(
                memory.points(),
                env_texels.unwrap_or(0),
                config.spp,
                config.pf.normaliser.sanitised().residual,
            );
            let lookahead = match smoother.window {
                Some(0) => "window 0: the forward filter alone".to_string(),
                Some(l) => format!("window {l}: each frame written {l} frames late"),
                None => format!(
                    "no window: each frame written {} frames late",
                    smoother.lookahead()
                ),
            };
            eprintln!(
                "smoother, {lookahead}, pooling {} frames before it; {held} frames held, at most \
                 {:.1} MB per held frame ({:.1} MB in all)",
                smoother.reach,
                per_frame as f64 / 1e6,
                per_frame.saturating_mul(held) as f64 / 1e6
            );
        }
        let points = ShadingPoints::build_region(&scene, r.pixel_samples, region)?;
        tracing::info!(
            "scene {}: {}x{} (region {region} of {}x{}), {} triangles, {} surface points, ready in {:.2?}",
            r.scene,
            points.width(),
            points.height(),
            image.0,
            image.1,
            scene.mesh().len(),
            points.surface_count(),
            started.elapsed()
        );
        // The same preparation in both schedules: sanitise, smooth, rotate, and rebuild the
        // sampling distribution in the buffers of a used one.
        let renderer = Renderer::new(
            device,
            r.method,
            r.estimator_config(),
            &scene,
            r.pixel_samples,
        )?;
        let mut distribution = r.distribution_options();
        if renderer.is_gpu() {
            distribution.sampler = SamplerKind::BinarySearch;
        }
        let prepare = EnvPreparer::new(r.env.filter(), r.env.env_rotation, distribution)?;
        let invalid = prepare.invalid_texels();
        let method = renderer.name();
        let mut sinks = outputs.sinks(r, method, &points, &*source)?;
        let source = Box::new(StopOnFlag::new(source, interrupt.flag()));
        let bar = progress::frames(source.len_hint(), schedule.label());
        sinks.push(Box::new(ProgressSink(bar.clone())));

        let job = RenderJob {
            estimator: Box::new(renderer),
            points: &points,
            bvh: scene.bvh(),
        };
        let value = drive(Run {
            source,
            prepare,
            job,
            sinks,
        });
        bar.finish_and_clear();
        if let Some(summary) = invalid.summary() {
            tracing::warn!("{summary}");
        }
        Ok(Ran {
            value,
            method,
            interrupt,
            started,
            _locks: locks,
        })
    }
}

/// What [`Run::one_by_one`] did.
#[derive(Debug)]
pub struct OneByOne {
    /// The first failure: reading, preparing or writing a frame, or finishing an output.
    pub result: Result<(), Error>,
    /// Frames rendered and written to every output.
    pub frames: u32,
    /// The estimator's work over every frame.
    pub stats: RenderStats,
    /// Time spent in the estimator.
    pub render_time: Duration,
    /// Time spent reading and preparing the environment frames (decoding, sanitising,
    /// smoothing, rotating, building the sampling distribution): the fixed cost per frame that
    /// every tile of an image pays whatever its size.
    pub prepare_time: Duration,
}

impl Run<'_> {
    /// Runs the frames one by one on this thread: the pipeline's four stages in one loop —
    /// read, prepare (reusing the previous frame's distribution), render (frames numbered by
    /// their position in the stream, as the pipeline numbers them), write to every sink — to
    /// the end of the stream or the first failure; then finishes every sink, as the pipeline's
    /// encode stage does, also after a failure.
    pub fn one_by_one(self) -> OneByOne {
        let Run {
            mut source,
            mut prepare,
            mut job,
            mut sinks,
        } = self;
        let (mut frames, mut position) = (0u32, 0u32);
        let mut stats = RenderStats::default();
        let mut render_time = Duration::ZERO;
        let mut prepare_time = Duration::ZERO;
        let mut spare = None;
        let mut result = (|| -> Result<(), Error> {
            loop {
                let start = Instant::now();
                let Some(frame) = source.next_frame()? else {
                    break;
                };
                let (env, distribution) = prepare.prepare(frame, spare.take())?;
                prepare_time += start.elapsed();
                let input = FrameInput {
                    env: &env,
                    distribution: &distribution,
                    position,
                };
                let start = Instant::now();
                let done = job.estimator.render_frames(job.points, job.bvh, &input)?;
                render_time += start.elapsed();
                for (image, work) in done {
                    stats += work;
                    for sink in &mut sinks {
                        sink.write(&image)?;
                    }
                    frames += 1;
                }
                spare = Some(distribution);
                position += 1;
            }
            // A stop on a signal also writes the frames held back for their lookahead.
            let start = Instant::now();
            let done = job.estimator.finish_frames(job.points, job.bvh)?;
            render_time += start.elapsed();
            for (image, work) in done {
                stats += work;
                for sink in &mut sinks {
                    sink.write(&image)?;
                }
                frames += 1;
            }
            Ok(())
        })();
        for sink in &mut sinks {
            if let Err(e) = sink.finish() {
                if result.is_err() {
                    tracing::warn!("finishing an output after an earlier failure: {e}");
                } else {
                    result = Err(e);
                }
            }
        }
        OneByOne {
            result,
            frames,
            stats,
            render_time,
            prepare_time,
        }
    }
}

/// Advances the progress bar, as the last sink.
struct ProgressSink(indicatif::ProgressBar);

impl FrameSink for ProgressSink {
    fn write(&mut self, _: &RenderedFrame) -> dynibl::Result<()> {
        self.0.inc(1);
        Ok(())
    }

    fn finish(&mut self) -> dynibl::Result<()> {
        Ok(())
    }
}

/// The device a run of the whole image (`full`) or of a tile or region runs on: the GPU
/// backend traces the whole image's primary rays on the device, so a part of the image renders
/// on the CPU — `auto` says so and uses it, `gpu` is an error.
fn tile_device(device: Device, full: bool) -> Result<Device, Error> {
    match device {
        _ if full => Ok(device),
        Device::Cpu => Ok(Device::Cpu),
        Device::Auto => {
            eprintln!("--device auto: --tile and --region render on the CPU");
            Ok(Device::Cpu)
        }
        Device::Gpu => Err(Error::config(
            "--device",
            "the GPU backend renders whole images only; render --tile or --region with \
             --device cpu (or auto)",
        )),
    }
}

/// The scene's file, when the scene is one (an input no output may overwrite).
fn scene_file(scene: &str) -> Option<PathBuf> {
    (!scene.starts_with("builtin:")).then(|| PathBuf::from(scene))
}
