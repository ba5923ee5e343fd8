//! The pipelined streamer: four stages on their own threads, joined by bounded crossbeam
//! channels.
//!
//! ```text
//! source ──EnvFrame──▶ filter + CDF ──(EnvFrame, EnvDistribution)──▶ render ──RenderedFrame──▶ encode
//!    ▲ EnvSource        ▲ Prepare           ◀── used distributions ──  ▲ RenderJob    ▲ FrameSinks
//! ```
//!
//! * **Backpressure**: every channel holds at most [`PipelineConfig::capacity`] frames, so a
//!   slow stage stalls the ones before it instead of letting frames pile up in memory.
//! * **Shutdown**: at the end of the stream the source drops its sender; each stage drains its
//!   input, drops its own sender and ends, and the encode stage finishes its sinks.
//! * **Failure**: a stage whose work fails (or panics) stops and drops both of its channel ends.
//!   The stages after it drain the frames already sent and end as at the end of the stream;
//!   the stages before it find their output closed, or — waiting for input — see the next
//!   stage's thread end, and end too; a source blocked inside a read (standard input from an
//!   idle writer) is waited for [`PipelineConfig::shutdown_grace`], then left behind. Nothing
//!   waits forever, every frame that reached the encode stage is written completely to every
//!   sink, and [`FrameSink::finish`] is called on every sink all the same (a video gets its
//!   trailer). [`run`] then returns a [`PipelineError`] naming the stage and the frame.
//! * **Threads**: the render stage's estimator parallelises over rayon's global pool; the other
//!   stages run their parallel work on small pools of their own
//!   ([`PipelineConfig::stage_threads`]).
//! * **Stopping early**: a source wrapped in [`StopOnFlag`] ends its stream once a flag is set
//!   (by a signal handler), and the pipeline ends as at the end of the stream: the frames in
//!   flight are rendered and written and every sink is finished.
//! * **Limits**: [`PipelineConfig::validate`] bounds the queues ([`MAX_CAPACITY`]) and the
//!   stage pools ([`MAX_STAGE_THREADS`]); a pool the system refuses is an error, not a
//!   fallback.
//! * **Profiling**: each stage times its work, its waits for input and its waits for room
//!   downstream, and samples its output channel's length; see [`report`].
//!
//! The render stage numbers frames by their position in the stream, as `dynibl render` does, so
//! a pipeline renders exactly the images that rendering the frames one by one renders.
//!
//! ## Example
//! ```
//! use dynibl::estimator::{self, EstimatorConfig, Method, ShadingPoints};
//! use dynibl::frame::RenderedFrame;
//! use dynibl::output::FrameSink;
//! use dynibl::pipeline::{self, EnvPreparer, PipelineConfig, RenderJob};
//! use dynibl::scene::{LoadOptions, Scene};
//! use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
//!
//! struct Count(usize);
//! impl FrameSink for Count {
//!     fn write(&mut self, _: &RenderedFrame) -> dynibl::Result<()> { self.0 += 1; Ok(()) }
//!     fn finish(&mut self) -> dynibl::Result<()> { Ok(()) }
//! }
//!
//! let scene = Scene::load("builtin:sphere-plane", &LoadOptions { size: Some((32, 24)), ..Default::default() }).unwrap();
//! let points = ShadingPoints::build(&scene, 1);
//! let sky = SyntheticSource::new(SyntheticConfig { width: 32, height: 16, frames: 3, ..Default::default() }).unwrap();
//! let job = RenderJob {
//!     estimator: Box::new(estimator::estimator(Method::Mis, EstimatorConfig { spp: 2, ..Default::default() })),
//!     points: &points,
//!     bvh: scene.bvh(),
//! };
//! let prepare = EnvPreparer::new(Default::default(), 0.0, Default::default()).unwrap();
//! let report = pipeline::run(Box::new(sky), prepare, job, vec![Box::new(Count(0))], &PipelineConfig::default()).unwrap();
//! assert_eq!(report.frames, 3);
//! println!("{report}");
//! ```

pub mod prepare;
pub mod report;
mod stages;
pub mod stop;

pub use prepare::{EnvPreparer, FrameRenderer, InvalidTexels, Prepare, RenderJob};
pub use report::{PipelineReport, QueueReport, StageReport};
pub use stop::StopOnFlag;

use std::fmt;
use std::time::{Duration, Instant};

use crossbeam_channel::bounded;

use self::report::StageStats;
use self::stages::{Failure, Outcome};
use crate::error::Error;
use crate::output::FrameSink;
use crate::source::EnvSource;

/// The stages, in pipeline order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// Reading or generating environment frames ([`EnvSource`]).
    Source,
    /// Sanitising and filtering frames and building their sampling distributions ([`Prepare`]).
    Filter,
    /// Rendering with the estimator ([`RenderJob`]).
    Render,
    /// Writing the rendered frames ([`FrameSink`]s).
    Encode,
}

impl Stage {
    /// Every stage, in pipeline order.
    pub const ALL: [Stage; 4] = [Stage::Source, Stage::Filter, Stage::Render, Stage::Encode];

    /// The stage's name in messages and reports.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Source => "source",
            Stage::Filter => "filter",
            Stage::Render => "render",
            Stage::Encode => "encode",
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(self.name())
    }
}

/// The most frames a channel between two stages may hold ([`PipelineConfig::capacity`]).
pub const MAX_CAPACITY: usize = 64;

/// The most threads of a stage's own pool ([`PipelineConfig::stage_threads`]).
pub const MAX_STAGE_THREADS: usize = 256;

/// How a pipeline runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PipelineConfig {
    /// Frames each channel between two stages holds (default 2; 0 makes every hand-over a
    /// rendezvous; at most [`MAX_CAPACITY`]). Each frame held costs its memory: an environment
    /// frame, its distribution or a rendered image.
    pub capacity: usize,
    /// After a failure, how long to wait for a source still blocked reading its input (standard
    /// input from an idle writer, say) before leaving its thread behind (default 2 s).
    pub shutdown_grace: Duration,
    /// Threads of the rayon pool that each of the source, filter and encode stages runs its
    /// parallel work on; 0 runs it on rayon's global pool, shared with the render stage.
    ///
    /// A stage on the global pool waits behind the render stage's queued tasks every time it
    /// starts parallel work (rayon workers finish their own tasks before taking injected
    /// ones), so the stages end up taking turns instead of overlapping; pools of their own let
    /// the operating system share the cores among all four stages. Default: half the
    /// available cores, at least 1; at most [`MAX_STAGE_THREADS`].
    pub stage_threads: usize,
}

impl PipelineConfig {
    /// Checks the values that have a limit.
    ///
    /// # Errors
    /// [`Error::Config`] for a capacity above [`MAX_CAPACITY`] or more stage threads than
    /// [`MAX_STAGE_THREADS`].
    pub fn validate(&self) -> Result<(), Error> {
        if self.capacity > MAX_CAPACITY {
            return Err(Error::config(
                "queue capacity",
                format!(
                    "{} frames is more than the limit of {MAX_CAPACITY}",
                    self.capacity
                ),
            ));
        }
        if self.stage_threads > MAX_STAGE_THREADS {
            return Err(Error::config(
                "stage threads",
                format!(
                    "{} threads is more than the limit of {MAX_STAGE_THREADS}",
                    self.stage_threads
                ),
            ));
        }
        Ok(())
    }
}

impl Default for PipelineConfig {
    fn default() -> Self {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        PipelineConfig {
            capacity: 2,
            shutdown_grace: Duration::from_secs(2),
            stage_threads: (cores / 2).max(1),
        }
    }
}

/// Why a stage stopped.
#[derive(Debug)]
pub enum StageError {
    /// Its work returned an error.
    Failed(Error),
    /// Its work panicked (a bug); the panic's message.
    Panicked(String),
}

impl fmt::Display for StageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StageError::Failed(e) => e.fmt(f),
            StageError::Panicked(m) => write!(f, "panicked: {m}"),
        }
    }
}

/// A pipeline stopped by a failing stage: which stage, at which frame, why, and the profile of
/// the run up to there.
#[derive(Debug)]
pub struct PipelineError {
    /// The stage that failed.
    pub stage: Stage,
    /// The number of the frame it failed on; `None` for the source (which had not produced
    /// it: the cause names it where it can) and for a failure finishing the sinks at the end.
    pub frame: Option<i64>,
    /// The position in the stream (from 0) of the frame it failed on; for a failure finishing
    /// the sinks, the number of frames written.
    pub position: u64,
    /// Why it failed.
    pub cause: StageError,
    /// The profile up to the failure; `report.frames` frames were written completely.
    pub report: Box<PipelineReport>,
}

impl PipelineError {
    /// The message without its cause: stage, frame and how many frames were written. Frames
    /// are named by their own number (the sequence's), never by their position in the stream;
    /// a source failure leaves the frame to its cause, which names it where there is one.
    pub fn summary(&self) -> String {
        let written = self.report.frames;
        if self.report.stages.iter().all(|s| !s.finished) {
            return format!("the pipeline did not start (the {} stage)", self.stage);
        }
        match (self.stage, self.frame) {
            (Stage::Source, _) => {
                format!("the source stage failed reading a frame ({written} frames written)")
            }
            (stage, Some(frame)) => {
                format!("the {stage} stage failed at frame {frame} ({written} frames written)")
            }
            (stage, None) => {
                format!("the {stage} stage failed finishing its outputs ({written} frames written)")
            }
        }
    }
}

impl fmt::Display for PipelineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.summary(), self.cause)
    }
}

impl std::error::Error for PipelineError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.cause {
            StageError::Failed(e) => Some(e),
            StageError::Panicked(_) => None,
        }
    }
}

/// Runs `source → prepare → render → sinks` to the end of the stream (see the module docs).
///
/// # Errors
/// [`PipelineError`] naming the first stage that failed (the failure earliest in the stream;
/// upstream first among equals) and the frame; the frames before it were written to every sink
/// and every sink was finished. A thread that cannot be started is reported as an
/// [`Error::Io`] of that stage; a configuration over its limits ([`PipelineConfig::validate`])
/// or a stage pool that cannot be built as an [`Error::Config`], before any frame is read.
pub fn run<'a, P: Prepare + 'a>(
    source: Box<dyn EnvSource>,
    prepare: P,
    render: RenderJob<'a>,
    sinks: Vec<Box<dyn FrameSink + 'a>>,
    config: &PipelineConfig,
) -> Result<PipelineReport, PipelineError> {
    let capacity = config.capacity;
    let start = Instant::now();
    let spawn_failure = |stage: Stage, e: std::io::Error| {
        let thread = format!("<{stage} thread>");
        (
            stage,
            Failure {
                position: 0,
                frame: None,
                cause: StageError::Failed(Error::io(thread, e)),
            },
        )
    };
    let mut outcomes: Vec<(Stage, Outcome)> = Vec::with_capacity(4);
    let mut failures: Vec<(Stage, Failure)> = Vec::new();

    // Limits and thread pools first: a pipeline that cannot start runs nothing, but its sinks
    // are finished all the same.
    let pools = config
        .validate()
        .map_err(|e| (Stage::Source, e))
        .and_then(|()| {
            let pool = |stage: Stage| {
                stages::stage_pool(stage, config.stage_threads).map_err(|e| (stage, e))
            };
            Ok([
                pool(Stage::Source)?,
                pool(Stage::Filter)?,
                pool(Stage::Encode)?,
            ])
        });
    let [source_pool, filter_pool, encode_pool] = match pools {
        Ok(pools) => pools,
        Err((stage, e)) => return Err(not_started(stage, e, sinks, capacity)),
    };
    let source_done = match stages::source(source, capacity, source_pool) {
        Ok((frames, source_done)) => {
            let (recycle_tx, recycle_rx) = bounded(capacity + 2);
            let (render_alive, encode_alive) = (bounded(0), bounded::<()>(0));
            std::thread::scope(|s| {
                let spawned = (|| {
                    let (prepared, filter) = stages::filter(
                        s,
                        frames,
                        prepare,
                        recycle_rx,
                        capacity,
                        filter_pool,
                        render_alive.1,
                    )
                    .map_err(|e| spawn_failure(Stage::Filter, e))?;
                    let (rendered, render) = stages::render(
                        s,
                        prepared,
                        render,
                        recycle_tx,
                        capacity,
                        (render_alive.0, encode_alive.1),
                    )
                    .map_err(|e| spawn_failure(Stage::Render, e))?;
                    let encode = stages::encode(s, rendered, sinks, encode_pool, encode_alive.0)
                        .map_err(|e| spawn_failure(Stage::Encode, e))?;
                    Ok([
                        (Stage::Filter, filter),
                        (Stage::Render, render),
                        (Stage::Encode, encode),
                    ])
                })();
                match spawned {
                    Ok(handles) => {
                        for (stage, handle) in handles {
                            let outcome = handle.join().unwrap_or_else(|payload| Outcome {
                                stats: StageStats::default(),
                                failure: Some(Failure {
                                    position: 0,
                                    frame: None,
                                    cause: StageError::Panicked(stages::panic_message(&*payload)),
                                }),
                            });
                            outcomes.push((stage, outcome));
                        }
                    }
                    Err(failure) => failures.push(failure),
                }
            });
            Some(source_done)
        }
        Err(e) => {
            failures.push(spawn_failure(Stage::Source, e));
            None
        }
    };
    let wall = start.elapsed();

    let clean = failures.is_empty() && outcomes.iter().all(|(_, o)| o.failure.is_none());
    let mut source_finished = false;
    if let Some(done) = source_done {
        // Without a failure the source has already closed its channel and is ending.
        let outcome = if clean {
            done.recv().ok()
        } else {
            done.recv_timeout(config.shutdown_grace).ok()
        };
        match outcome {
            Some(o) => {
                source_finished = true;
                outcomes.insert(0, (Stage::Source, o));
            }
            None => tracing::warn!(
                "the source stage is still blocked reading its input; leaving it behind"
            ),
        }
    }

    let mut stats: [StageStats; 4] = Default::default();
    let mut finished = [false; 4];
    for (stage, outcome) in outcomes {
        stats[stage as usize] = outcome.stats;
        finished[stage as usize] = true;
        if let Some(f) = outcome.failure {
            failures.push((stage, f));
        }
    }
    finished[Stage::Source as usize] = source_finished;
    let reports = Stage::ALL
        .iter()
        .map(|&stage| {
            let queue = (stage != Stage::Encode).then_some(capacity);
            let i = stage as usize;
            StageReport::new(stage, &stats[i], wall, queue, finished[i])
        })
        .collect();
    let report = PipelineReport::new(capacity, wall, reports, &stats[Stage::Render as usize]);

    failures.sort_by_key(|(stage, f)| (f.position, *stage));
    let mut failures = failures.into_iter();
    match failures.next() {
        None => Ok(report),
        Some((stage, first)) => {
            for (other, f) in failures {
                match f.frame {
                    Some(frame) => {
                        tracing::warn!(
                            "the {other} stage also failed at frame {frame}: {}",
                            f.cause
                        )
                    }
                    None => tracing::warn!("the {other} stage also failed: {}", f.cause),
                }
            }
            Err(PipelineError {
                stage,
                frame: first.frame,
                position: first.position,
                cause: first.cause,
                report: Box::new(report),
            })
        }
    }
}

/// The error of a pipeline that could not start (a limit exceeded, a thread pool refused), after
/// finishing its sinks as a run that wrote nothing would.
fn not_started<'a>(
    stage: Stage,
    cause: Error,
    mut sinks: Vec<Box<dyn FrameSink + 'a>>,
    capacity: usize,
) -> PipelineError {
    for sink in &mut sinks {
        if let Err(e) = sink.finish() {
            tracing::warn!("finishing an output of a pipeline that did not start: {e}");
        }
    }
    let idle = StageStats::default();
    let reports = Stage::ALL
        .iter()
        .map(|&s| {
            let queue = (s != Stage::Encode).then_some(capacity);
            StageReport::new(s, &idle, Duration::ZERO, queue, false)
        })
        .collect();
    PipelineError {
        stage,
        frame: None,
        position: 0,
        cause: StageError::Failed(cause),
        report: Box::new(PipelineReport::new(
            capacity,
            Duration::ZERO,
            reports,
            &idle,
        )),
    }
}
