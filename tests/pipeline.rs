//! Tests of the pipelined streamer: it renders exactly what rendering frame by frame renders;
//! a failure injected in each stage stops it without hanging, names the stage and the frame,
//! and leaves every earlier frame written and every sink finished; a slow sink bounds the frames
//! in flight; the profile adds up.

use dynibl::error::{Error, Result};
use dynibl::estimator::{
    self, Estimator, EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoints,
};
use dynibl::filter::{FilterConfig, FrameFilter};
use dynibl::frame::{EnvFrame, RenderedFrame};
use dynibl::io::exr::{ExrWriteOptions, read_exr};
use dynibl::output::{ExrSequenceSink, FrameSink};
use dynibl::pipeline::{
    self, EnvPreparer, PipelineConfig, PipelineError, Prepare, RenderJob, Stage, StageError,
};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::bvh::Bvh;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::EnvSource;
use dynibl::source::animated::rotate_about_y;
use dynibl::source::pattern::SequencePattern;
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

mod common;

const ALIAS: EnvDistributionOptions = EnvDistributionOptions {
    sampler: SamplerKind::Alias,
    compensated: false,
    cosine: false,
};

fn scene(w: u32, h: u32) -> Scene {
    Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((w, h)),
            ..Default::default()
        },
    )
    .unwrap()
}

fn sky(w: u32, h: u32, frames: usize) -> SyntheticSource {
    SyntheticSource::new(SyntheticConfig {
        width: w,
        height: h,
        frames,
        // A fast sun, so that frames differ.
        sun_speed: 20.0,
        ..Default::default()
    })
    .unwrap()
}

/// Runs `f` on a thread and fails the test if it takes longer than `secs`: a hung pipeline
/// fails instead of blocking the test binary.
fn within<T: Send + 'static>(secs: u64, f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(secs))
        .expect("the pipeline hung (or the test thread panicked)")
}

/// Keeps every frame written, and whether it was finished.
#[derive(Clone, Default)]
struct Collect {
    frames: Arc<Mutex<Vec<RenderedFrame>>>,
    finished: Arc<AtomicBool>,
}

impl FrameSink for Collect {
    fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        self.frames.lock().unwrap().push(frame.clone());
        Ok(())
    }
    fn finish(&mut self) -> Result<()> {
        assert!(
            !self.finished.swap(true, Ordering::SeqCst),
            "finish called twice"
        );
        Ok(())
    }
}

fn bits(f: &RenderedFrame) -> Vec<[u32; 3]> {
    f.pixels
        .iter()
        .map(|p| p.to_array().map(f32::to_bits))
        .collect()
}

/// Renders `frames` one by one as `dynibl render` did before the pipeline: filter, rotate,
/// a fresh distribution per frame, the estimator with its state.
fn frame_by_frame(
    method: Method,
    filter: FilterConfig,
    rotation_deg: f64,
    source: &mut dyn EnvSource,
    points: &ShadingPoints,
    bvh: &Bvh,
) -> Vec<RenderedFrame> {
    let mut filter = FrameFilter::new(filter).unwrap();
    let mut est = estimator::estimator(method, config());
    let mut out = Vec::new();
    let mut k = 0;
    while let Some(frame) = source.next_frame().unwrap() {
        let (env, _) = filter.process(frame);
        let env = if rotation_deg != 0.0 {
            rotate_about_y(&env, rotation_deg.to_radians())
        } else {
            env
        };
        let sampling = filter.sampling_frame(&env).unwrap();
        let dist = EnvDistribution::with_options(&sampling, ALIAS);
        let input = FrameInput {
            env: &env,
            distribution: &dist,
            position: k,
        };
        out.push(est.render(points, bvh, &input).0);
        k += 1;
    }
    out
}

/// The estimator parameters every test here renders with.
fn config() -> EstimatorConfig {
    common::config(4, 16, 7)
}

#[test]
fn pipeline_renders_what_frame_by_frame_rendering_renders() {
    let cases = [
        // Stateless estimator, plain filter.
        (Method::Mis, FilterConfig::default(), 0.0),
        // Stateful estimator (particles carried across frames), moving average, reduced
        // sampling resolution and a rotation: every piece of state the stages carry.
        (
            Method::ParticleFilter,
            FilterConfig {
                ema: Some(0.5),
                sampling_size: Some((32, 16)),
            },
            30.0,
        ),
    ];
    within(60, move || {
        let scene = scene(40, 30);
        let points = ShadingPoints::build(&scene, 1);
        for (method, filter, rotation) in cases {
            let expected = frame_by_frame(
                method,
                filter,
                rotation,
                &mut sky(64, 32, 6),
                &points,
                scene.bvh(),
            );
            let sink = Collect::default();
            let job = RenderJob {
                estimator: Box::new(estimator::estimator(method, config())),
                points: &points,
                bvh: scene.bvh(),
            };
            let report = pipeline::run(
                Box::new(sky(64, 32, 6)),
                EnvPreparer::new(filter, rotation, ALIAS).unwrap(),
                job,
                vec![Box::new(sink.clone())],
                &PipelineConfig::default(),
            )
            .unwrap();
            assert_eq!(report.frames, 6);
            assert!(sink.finished.load(Ordering::SeqCst));
            let got = sink.frames.lock().unwrap();
            assert_eq!(got.len(), expected.len());
            for (k, (g, e)) in got.iter().zip(&expected).enumerate() {
                assert_eq!((g.number, g.time), (e.number, e.time));
                assert!(
                    bits(g) == bits(e),
                    "{method:?}: frame {k} differs from the frame-by-frame render"
                );
            }
            // The frames really change over time (a test over identical frames proves less).
            assert_ne!(bits(&got[0]), bits(&got[5]));
        }
    });
}

// ---- injected failures ----

/// The synthetic sky, failing at stream frame `at`.
struct FailingSource {
    inner: SyntheticSource,
    at: i64,
}

impl EnvSource for FailingSource {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        let f = self.inner.next_frame()?;
        match f {
            Some(f) if f.number == self.at => Err(Error::InvalidFile {
                path: "injected.exr".into(),
                frame: Some(f.number),
                reason: "injected source failure".into(),
            }),
            other => Ok(other),
        }
    }
    fn frame_rate(&self) -> f64 {
        self.inner.frame_rate()
    }
    fn len_hint(&self) -> Option<usize> {
        self.inner.len_hint()
    }
    fn describe(&self) -> String {
        "failing sky".into()
    }
    fn size(&self) -> Option<(u32, u32)> {
        self.inner.size()
    }
}

/// The standard preparer, failing at frame `at`.
struct FailingPrepare {
    inner: EnvPreparer,
    at: i64,
}

impl Prepare for FailingPrepare {
    fn prepare(
        &mut self,
        frame: EnvFrame,
        reuse: Option<EnvDistribution>,
    ) -> Result<(EnvFrame, EnvDistribution)> {
        if frame.number == self.at {
            return Err(Error::config("injected filter", "failure"));
        }
        self.inner.prepare(frame, reuse)
    }
}

/// An estimator that panics at sequence position `at`.
struct PanickingEstimator {
    inner: Box<dyn Estimator>,
    at: u32,
}

impl Estimator for PanickingEstimator {
    fn name(&self) -> &'static str {
        "panicking"
    }
    fn render(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> (RenderedFrame, RenderStats) {
        assert!(input.position != self.at, "injected estimator panic");
        self.inner.render(points, bvh, input)
    }
}

/// A sink whose write fails at frame `at`.
struct FailingSink {
    at: i64,
    finished: Arc<AtomicBool>,
}

impl FrameSink for FailingSink {
    fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        if frame.number == self.at {
            return Err(Error::io(
                format!("injected.{:04}.bin", frame.number),
                std::io::Error::other("injected write failure"),
            ));
        }
        Ok(())
    }
    fn finish(&mut self) -> Result<()> {
        self.finished.store(true, Ordering::SeqCst);
        Ok(())
    }
}

#[derive(Clone, Copy, Debug)]
enum Inject {
    Source,
    Filter,
    Estimator,
    Sink,
}

/// Runs 8 frames with a failure injected at frame `at`, writing EXRs into `dir`.
fn run_failing(inject: Inject, at: i64, dir: &Path) -> (PipelineError, bool, bool) {
    let scene = scene(24, 16);
    let points = ShadingPoints::build(&scene, 1);
    let source: Box<dyn EnvSource> = match inject {
        Inject::Source => Box::new(FailingSource {
            inner: sky(32, 16, 8),
            at,
        }),
        _ => Box::new(sky(32, 16, 8)),
    };
    let standard = EnvPreparer::new(FilterConfig::default(), 0.0, ALIAS).unwrap();
    let prepare = FailingPrepare {
        inner: standard,
        at: if matches!(inject, Inject::Filter) {
            at
        } else {
            -1
        },
    };
    let mut est = estimator::estimator(Method::Mis, config());
    if matches!(inject, Inject::Estimator) {
        est = Box::new(PanickingEstimator {
            inner: est,
            at: at as u32,
        });
    }
    let failing_finished = Arc::new(AtomicBool::new(false));
    let collect = Collect::default();
    let exr = ExrSequenceSink::new(
        SequencePattern::parse(dir.join("f.%04d.exr").to_str().unwrap()).unwrap(),
        ExrWriteOptions::default(),
    );
    let sinks: Vec<Box<dyn FrameSink>> = vec![
        Box::new(FailingSink {
            at: if matches!(inject, Inject::Sink) {
                at
            } else {
                -1
            },
            finished: failing_finished.clone(),
        }),
        Box::new(exr),
        Box::new(collect.clone()),
    ];
    let job = RenderJob {
        estimator: Box::new(est),
        points: &points,
        bvh: scene.bvh(),
    };
    let e = pipeline::run(source, prepare, job, sinks, &PipelineConfig::default())
        .expect_err("the pipeline must fail");
    (
        e,
        failing_finished.load(Ordering::SeqCst),
        collect.finished.load(Ordering::SeqCst),
    )
}

#[test]
fn a_failure_in_any_stage_stops_the_pipeline_cleanly() {
    let at = 5;
    for (inject, stage) in [
        (Inject::Source, Stage::Source),
        (Inject::Filter, Stage::Filter),
        (Inject::Estimator, Stage::Render),
        (Inject::Sink, Stage::Encode),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().to_path_buf();
        let (e, failing_finished, collect_finished) =
            within(30, move || run_failing(inject, at, &path));
        let message = e.to_string();
        assert_eq!(e.stage, stage, "{inject:?}: {message}");
        assert_eq!(e.position, at as u64, "{inject:?}: {message}");
        assert!(
            message.contains(&format!("the {} stage failed", stage.name())),
            "{inject:?}: {message}"
        );
        match inject {
            // The source had not produced the frame; the cause names it.
            Inject::Source => {
                assert_eq!(e.frame, None);
                assert!(!message.contains("stream frame"), "{message}");
                assert!(message.contains("injected.exr (frame 5)"), "{message}");
            }
            _ => {
                assert_eq!(e.frame, Some(at), "{inject:?}");
                assert!(message.contains("at frame 5"), "{message}");
            }
        }
        match (&e.cause, inject) {
            (StageError::Panicked(m), Inject::Estimator) => {
                assert!(m.contains("injected estimator panic"), "{m}")
            }
            (StageError::Failed(_), Inject::Estimator) => panic!("expected a panic: {message}"),
            (StageError::Failed(_), _) => {}
            (StageError::Panicked(m), _) => panic!("{inject:?} panicked: {m}"),
        }
        // Every sink was finished, and exactly the frames before the failure were written, each
        // one complete and readable.
        assert!(
            failing_finished && collect_finished,
            "{inject:?}: a sink was not finished"
        );
        assert_eq!(e.report.frames, at as u64, "{inject:?}");
        let mut files: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|f| f.unwrap().file_name().into_string().unwrap())
            .collect();
        files.sort();
        let expected: Vec<String> = (0..at).map(|k| format!("f.{k:04}.exr")).collect();
        assert_eq!(
            files, expected,
            "{inject:?}: files left in the output folder"
        );
        for f in &files {
            let image = read_exr(dir.path().join(f)).unwrap();
            assert_eq!((image.width(), image.height()), (24, 16));
        }
    }
}

// ---- backpressure and the profile ----

/// A source of small frames that counts what it produced and the frames in flight.
struct Counting {
    inner: SyntheticSource,
    produced: Arc<AtomicU64>,
    written: Arc<AtomicU64>,
    max_in_flight: Arc<AtomicU64>,
}

impl EnvSource for Counting {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        let f = self.inner.next_frame()?;
        if f.is_some() {
            let produced = self.produced.fetch_add(1, Ordering::SeqCst) + 1;
            let in_flight = produced - self.written.load(Ordering::SeqCst);
            self.max_in_flight.fetch_max(in_flight, Ordering::SeqCst);
        }
        Ok(f)
    }
    fn frame_rate(&self) -> f64 {
        self.inner.frame_rate()
    }
    fn len_hint(&self) -> Option<usize> {
        self.inner.len_hint()
    }
    fn describe(&self) -> String {
        "counting sky".into()
    }
    fn size(&self) -> Option<(u32, u32)> {
        self.inner.size()
    }
}

/// A sink that takes 40 ms per frame, far longer than the other stages take even on a loaded
/// machine.
struct Slow {
    written: Arc<AtomicU64>,
}

impl FrameSink for Slow {
    fn write(&mut self, _: &RenderedFrame) -> Result<()> {
        std::thread::sleep(Duration::from_millis(40));
        self.written.fetch_add(1, Ordering::SeqCst);
        Ok(())
    }
    fn finish(&mut self) -> Result<()> {
        Ok(())
    }
}

#[test]
fn a_slow_sink_bounds_the_frames_in_flight_and_is_named_the_bottleneck() {
    let frames = 16u64;
    for capacity in [1usize, 2] {
        let produced = Arc::new(AtomicU64::new(0));
        let written = Arc::new(AtomicU64::new(0));
        let max_in_flight = Arc::new(AtomicU64::new(0));
        let source = Counting {
            inner: sky(16, 8, frames as usize),
            produced: produced.clone(),
            written: written.clone(),
            max_in_flight: max_in_flight.clone(),
        };
        let sink_written = written.clone();
        let report = within(30, move || {
            let scene = scene(8, 8);
            let points = ShadingPoints::build(&scene, 1);
            let job = RenderJob {
                estimator: Box::new(estimator::estimator(Method::Env, config())),
                points: &points,
                bvh: scene.bvh(),
            };
            pipeline::run(
                Box::new(source),
                EnvPreparer::new(FilterConfig::default(), 0.0, ALIAS).unwrap(),
                job,
                vec![Box::new(Slow {
                    written: sink_written,
                })],
                &PipelineConfig {
                    capacity,
                    ..Default::default()
                },
            )
            .unwrap()
        });
        assert_eq!(produced.load(Ordering::SeqCst), frames);
        assert_eq!(written.load(Ordering::SeqCst), frames);
        // At most `capacity` frames wait in each of the three channels, plus one in the hands of
        // each stage (the source's counted one included) and one at a channel's door: without
        // backpressure the fast source would run all 16 frames ahead.
        let bound = 3 * capacity as u64 + 5;
        let seen = max_in_flight.load(Ordering::SeqCst);
        assert!(
            seen <= bound,
            "capacity {capacity}: {seen} frames in flight > {bound}"
        );
        assert!(
            seen >= capacity as u64,
            "capacity {capacity}: the queues never filled"
        );

        assert_eq!(report.frames, frames);
        assert_eq!(report.bottleneck, Stage::Encode, "\n{report}");
        for s in &report.stages {
            assert_eq!(s.frames, frames, "{:?}", s.stage);
            let accounted = s.busy_s + s.starved_s + s.blocked_s;
            assert!(
                accounted <= report.wall_s * 1.02 + 1e-3,
                "{:?}: {accounted} s accounted in {} s",
                s.stage,
                report.wall_s
            );
            if let Some(q) = s.output_queue {
                assert!(
                    q.max <= capacity && q.capacity == capacity,
                    "{:?}: {q:?}",
                    s.stage
                );
                assert_eq!(q.samples, frames);
            }
        }
        // The sink is busy most of the time (start-up aside, which a loaded test machine
        // stretches); the stages ahead of it are blocked, the render stage's output queue mostly
        // full.
        let encode = report.stage(Stage::Encode);
        assert!(encode.busy_fraction > 0.6, "\n{report}");
        // Every stage before the sink waits for room downstream more than for input.
        for stage in [Stage::Source, Stage::Filter, Stage::Render] {
            let s = report.stage(stage);
            assert!(s.blocked_s > s.starved_s, "{stage}:\n{report}");
        }
        let render = report.stage(Stage::Render);
        let q = render.output_queue.unwrap();
        assert!(q.mean >= capacity as f64 - 0.5, "\n{report}");
        // The pipeline runs at the sink's rate: 40 ms a frame.
        assert!(
            report.efficiency > 0.6 && report.efficiency <= 1.0 + 1e-9,
            "\n{report}"
        );
        let json: serde_json::Value = serde_json::from_str(&report.to_json()).unwrap();
        assert_eq!(json["bottleneck"], "encode");
        assert_eq!(json["stages"].as_array().unwrap().len(), 4);
        assert_eq!(json["stages"][2]["stage"], "render");
        let table = report.to_string();
        assert!(table.contains("bottleneck: encode"), "{table}");
    }
}

#[test]
fn an_empty_source_finishes_the_sinks() {
    let sink = Collect::default();
    let s2 = sink.clone();
    let report = within(30, move || {
        let scene = scene(8, 8);
        let points = ShadingPoints::build(&scene, 1);
        let job = RenderJob {
            estimator: Box::new(estimator::estimator(Method::Mis, config())),
            points: &points,
            bvh: scene.bvh(),
        };
        let source =
            dynibl::source::stream::PfmStream::new(std::io::empty(), "<empty>", 30.0).unwrap();
        pipeline::run(
            Box::new(source),
            EnvPreparer::new(FilterConfig::default(), 0.0, ALIAS).unwrap(),
            job,
            vec![Box::new(s2)],
            &PipelineConfig::default(),
        )
        .unwrap()
    });
    assert_eq!(report.frames, 0);
    assert!(sink.finished.load(Ordering::SeqCst));
    assert!(sink.frames.lock().unwrap().is_empty());
}

/// A source that yields `frames` frames, then blocks in its next read for a minute, like an idle
/// standard input.
struct Stalling {
    inner: SyntheticSource,
    frames: i64,
}

impl EnvSource for Stalling {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        let f = self.inner.next_frame()?;
        if f.as_ref().is_some_and(|f| f.number >= self.frames) {
            std::thread::sleep(Duration::from_secs(60));
        }
        Ok(f)
    }
    fn frame_rate(&self) -> f64 {
        self.inner.frame_rate()
    }
    fn len_hint(&self) -> Option<usize> {
        None
    }
    fn describe(&self) -> String {
        "stalling sky".into()
    }
    fn size(&self) -> Option<(u32, u32)> {
        self.inner.size()
    }
}

#[test]
fn a_source_blocked_in_a_read_is_left_behind_after_a_failure() {
    let start = std::time::Instant::now();
    let e = within(20, move || {
        let scene = scene(8, 8);
        let points = ShadingPoints::build(&scene, 1);
        let job = RenderJob {
            estimator: Box::new(Box::new(PanickingEstimator {
                inner: estimator::estimator(Method::Env, config()),
                at: 1,
            })),
            points: &points,
            bvh: scene.bvh(),
        };
        pipeline::run(
            Box::new(Stalling {
                inner: sky(16, 8, 10),
                frames: 2,
            }),
            EnvPreparer::new(FilterConfig::default(), 0.0, ALIAS).unwrap(),
            job,
            vec![Box::new(Collect::default())],
            &PipelineConfig {
                shutdown_grace: Duration::from_millis(300),
                ..Default::default()
            },
        )
        .unwrap_err()
    });
    assert!(start.elapsed() < Duration::from_secs(10));
    assert_eq!((e.stage, e.frame), (Stage::Render, Some(1)), "{e}");
    assert!(!e.report.stage(Stage::Source).finished);
    assert!(e.report.stage(Stage::Render).finished);
    assert_eq!(e.report.frames, 1);
    assert!(e.report.to_string().contains("(left blocked)"));
}
