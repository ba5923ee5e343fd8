//! The four stages as threads, each a function from its input receiver to its output receiver
//! (after rav1e): the stage owns its work object, loops `recv → work → send`, times each of the
//! three, and ends when its input is closed (end of stream, or an upstream stage stopped), when
//! its output is closed (a downstream stage stopped), or when its own work fails or panics —
//! then it drops both ends, which is how every other stage learns to stop.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::thread::{self, Scope, ScopedJoinHandle};
use std::time::Instant;

use crossbeam_channel::{Receiver, Sender, bounded, select};

use super::report::StageStats;
use super::{Prepare, RenderJob, Stage, StageError};
use crate::error::Result;
use crate::estimator::FrameInput;
use crate::frame::{EnvFrame, RenderedFrame};
use crate::output::FrameSink;
use crate::sampling::env::EnvDistribution;
use crate::source::EnvSource;

/// One frame on its way through the pipeline.
pub(crate) struct Item<T> {
    /// Position in the stream (0 for the first frame the source yields).
    pub position: u64,
    /// The frame's number.
    pub frame: i64,
    /// The payload.
    pub value: T,
}

/// What the filter stage hands the render stage.
pub(crate) type Prepared = (EnvFrame, EnvDistribution);

/// Where and why a stage stopped early.
pub(crate) struct Failure {
    pub position: u64,
    pub frame: Option<i64>,
    pub cause: StageError,
}

/// What a stage's thread returns.
pub(crate) struct Outcome {
    pub stats: StageStats,
    pub failure: Option<Failure>,
}

/// The frame a stage is working on.
#[derive(Clone, Copy, Default)]
struct Cursor {
    position: u64,
    frame: Option<i64>,
}

/// A rayon pool of `threads` threads for `stage`'s parallel work; `None` (rayon's global pool)
/// for 0 threads.
///
/// # Errors
/// [`crate::Error::Config`] naming the stage when the pool cannot be built (the system refuses
/// the threads).
pub(crate) fn stage_pool(stage: Stage, threads: usize) -> Result<Option<rayon::ThreadPool>> {
    if threads == 0 {
        return Ok(None);
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(move |k| format!("dynibl-{}-{k}", stage.name()))
        .build()
        .map(Some)
        .map_err(|e| {
            crate::Error::config(
                "stage threads",
                format!(
                    "cannot start a pool of {threads} threads for the {stage} stage ({e}); give \
                     fewer stage threads (or 0 to share the renderer's pool)"
                ),
            )
        })
}

/// Runs `f` on `pool`, or on the calling thread (parallel work going to the global pool).
fn on_pool<T: Send>(pool: Option<&rayon::ThreadPool>, f: impl FnOnce() -> T + Send) -> T {
    match pool {
        Some(p) => p.install(f),
        None => f(),
    }
}

/// The text of a panic's payload.
pub(crate) fn panic_message(payload: &(dyn Any + Send)) -> String {
    if let Some(s) = payload.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = payload.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".into()
    }
}

/// The outcome of a stage body run under `catch_unwind`.
fn outcome(stats: StageStats, cursor: Cursor, run: std::thread::Result<Result<()>>) -> Outcome {
    let cause = match run {
        Ok(Ok(())) => None,
        Ok(Err(e)) => Some(StageError::Failed(e)),
        Err(payload) => Some(StageError::Panicked(panic_message(&*payload))),
    };
    Outcome {
        stats,
        failure: cause.map(|cause| Failure {
            position: cursor.position,
            frame: cursor.frame,
            cause,
        }),
    }
}

/// Sends `item`, timing the wait and sampling the channel's length; `false` when the receiving
/// stage has stopped.
fn send_timed<T>(tx: &Sender<Item<T>>, item: Item<T>, stats: &mut StageStats) -> bool {
    let t = Instant::now();
    let sent = tx.send(item).is_ok();
    stats.blocked += t.elapsed();
    if sent {
        stats.sample_queue(tx.len());
    }
    sent
}

/// A stage's sign of life for the stage before it: nothing is ever sent; the channel closes
/// when the stage's thread ends, which wakes the stage before it even while it waits for input.
pub(crate) type Alive = (Sender<()>, Receiver<()>);

/// The loop of every stage with an input: `recv` (starved), `work` (busy), `send` (blocked).
/// Returns `Ok` when the input closes, when the output closes or the next stage ends (seen
/// through `downstream`, even while waiting for input), and the work's error otherwise.
fn transform<I, O>(
    stats: &mut StageStats,
    cursor: &mut Cursor,
    rx: &Receiver<Item<I>>,
    tx: Option<(&Sender<Item<O>>, &Receiver<()>)>,
    mut work: impl FnMut(Item<I>, &mut StageStats) -> Result<Item<O>>,
) -> Result<()> {
    loop {
        let t = Instant::now();
        let received = match tx {
            Some((_, downstream)) => select! {
                recv(rx) -> item => item.ok(),
                recv(downstream) -> _ => None,
            },
            None => rx.recv().ok(),
        };
        stats.starved += t.elapsed();
        let Some(item) = received else {
            return Ok(());
        };
        *cursor = Cursor {
            position: item.position,
            frame: Some(item.frame),
        };
        let t = Instant::now();
        let out = work(item, stats);
        stats.busy += t.elapsed();
        let out = out?;
        match tx {
            Some((tx, _)) if !send_timed(tx, out, stats) => return Ok(()),
            _ => stats.frames += 1,
        }
    }
}

/// [`transform`] for a stage whose work may hold items back: each received item gives zero or
/// more items to send, and when the input ends `finish` gives the ones still held.
fn transform_many<I, O>(
    stats: &mut StageStats,
    cursor: &mut Cursor,
    rx: &Receiver<Item<I>>,
    (tx, downstream): (&Sender<Item<O>>, &Receiver<()>),
    mut work: impl FnMut(Item<I>, &mut StageStats) -> Result<Vec<Item<O>>>,
    finish: impl FnOnce(&mut StageStats) -> Result<Vec<Item<O>>>,
) -> Result<()> {
    let send_all = |items: Vec<Item<O>>, stats: &mut StageStats| {
        for out in items {
            if !send_timed(tx, out, stats) {
                return false;
            }
            stats.frames += 1;
        }
        true
    };
    loop {
        let t = Instant::now();
        let received = select! {
            recv(rx) -> item => item.ok(),
            recv(downstream) -> _ => return Ok(()),
        };
        stats.starved += t.elapsed();
        let Some(item) = received else {
            break;
        };
        *cursor = Cursor {
            position: item.position,
            frame: Some(item.frame),
        };
        let t = Instant::now();
        let out = work(item, stats);
        stats.busy += t.elapsed();
        if !send_all(out?, stats) {
            return Ok(());
        }
    }
    let t = Instant::now();
    let out = finish(stats);
    stats.busy += t.elapsed();
    send_all(out?, stats);
    Ok(())
}

/// Starts the source stage on a thread of its own (not scoped: a source blocked reading its
/// input can be left behind). Returns the frames and, once the thread ends, its outcome.
pub(crate) fn source(
    mut source: Box<dyn EnvSource>,
    capacity: usize,
    pool: Option<rayon::ThreadPool>,
) -> std::io::Result<(Receiver<Item<EnvFrame>>, Receiver<Outcome>)> {
    let (tx, rx) = bounded(capacity);
    let (done_tx, done_rx) = bounded(1);
    thread::Builder::new()
        .name(format!("dynibl-{}", Stage::Source.name()))
        .spawn(move || {
            let mut stats = StageStats::default();
            let mut cursor = Cursor::default();
            let run = catch_unwind(AssertUnwindSafe(|| -> Result<()> {
                loop {
                    let t = Instant::now();
                    let next = on_pool(pool.as_ref(), || source.next_frame());
                    stats.busy += t.elapsed();
                    let Some(frame) = next? else {
                        return Ok(());
                    };
                    let item = Item {
                        position: cursor.position,
                        frame: frame.number,
                        value: frame,
                    };
                    if !send_timed(&tx, item, &mut stats) {
                        return Ok(());
                    }
                    stats.frames += 1;
                    cursor.position += 1;
                }
            }));
            drop(tx);
            let _ = done_tx.send(outcome(stats, cursor, run));
        })?;
    Ok((rx, done_rx))
}

/// Starts the filter stage: frames in, `(environment, distribution)` out, reusing the
/// distributions the render stage sends back on `recycle`.
pub(crate) fn filter<'s, P: Prepare + 's>(
    scope: &'s Scope<'s, '_>,
    rx: Receiver<Item<EnvFrame>>,
    mut prepare: P,
    recycle: Receiver<EnvDistribution>,
    capacity: usize,
    pool: Option<rayon::ThreadPool>,
    downstream: Receiver<()>,
) -> std::io::Result<(Receiver<Item<Prepared>>, ScopedJoinHandle<'s, Outcome>)> {
    let (tx, out) = bounded(capacity);
    let handle = thread::Builder::new()
        .name(format!("dynibl-{}", Stage::Filter.name()))
        .spawn_scoped(scope, move || {
            let (mut stats, mut cursor) = (StageStats::default(), Cursor::default());
            let run = catch_unwind(AssertUnwindSafe(|| {
                transform(
                    &mut stats,
                    &mut cursor,
                    &rx,
                    Some((&tx, &downstream)),
                    |item, _| {
                        let reuse = recycle.try_recv().ok();
                        let value = on_pool(pool.as_ref(), || prepare.prepare(item.value, reuse))?;
                        Ok(Item {
                            position: item.position,
                            frame: item.frame,
                            value,
                        })
                    },
                )
            }));
            outcome(stats, cursor, run)
        })?;
    Ok((out, handle))
}

/// Starts the render stage: the estimator renders each prepared frame, the distribution goes
/// back to the filter stage on `recycle`.
pub(crate) fn render<'s, 'a: 's>(
    scope: &'s Scope<'s, '_>,
    rx: Receiver<Item<Prepared>>,
    mut job: RenderJob<'a>,
    recycle: Sender<EnvDistribution>,
    capacity: usize,
    (alive, downstream): Alive,
) -> std::io::Result<(Receiver<Item<RenderedFrame>>, ScopedJoinHandle<'s, Outcome>)> {
    let (tx, out) = bounded(capacity);
    let handle = thread::Builder::new()
        .name(format!("dynibl-{}", Stage::Render.name()))
        .spawn_scoped(scope, move || {
            let _alive = alive;
            let (mut stats, mut cursor) = (StageStats::default(), Cursor::default());
            // The positions and numbers of the frames handed to the estimator and not yet
            // rendered (an estimator with lookahead returns them later, in order).
            let pending = std::cell::RefCell::new(std::collections::VecDeque::new());
            let run = catch_unwind(AssertUnwindSafe(|| {
                let label = |done: Vec<(RenderedFrame, crate::estimator::RenderStats)>,
                             stats: &mut StageStats| {
                    let mut pending = pending.borrow_mut();
                    done.into_iter()
                        .map(|(image, work)| {
                            stats.shadow_rays += work.shadow_rays;
                            stats.shading_samples += work.shading_samples;
                            stats.kernel_ns += work.kernel_ns;
                            stats.kernel_clock = stats.kernel_clock.or(work.kernel_clock);
                            let (position, frame) =
                                pending.pop_front().unwrap_or((0, image.number));
                            Item {
                                position,
                                frame,
                                value: image,
                            }
                        })
                        .collect::<Vec<_>>()
                };
                let job = std::cell::RefCell::new(&mut job);
                transform_many(
                    &mut stats,
                    &mut cursor,
                    &rx,
                    (&tx, &downstream),
                    |item, stats| {
                        let (env, distribution) = &item.value;
                        let input = FrameInput {
                            env,
                            distribution,
                            position: u32::try_from(item.position).unwrap_or(u32::MAX),
                        };
                        pending.borrow_mut().push_back((item.position, item.frame));
                        let job = &mut **job.borrow_mut();
                        let done = job.estimator.render_frames(job.points, job.bvh, &input)?;
                        let (_, distribution) = item.value;
                        // A full or closed return channel only costs the filter an allocation.
                        let _ = recycle.try_send(distribution);
                        Ok(label(done, stats))
                    },
                    |stats| {
                        let job = &mut **job.borrow_mut();
                        let done = job.estimator.finish_frames(job.points, job.bvh)?;
                        Ok(label(done, stats))
                    },
                )
            }));
            outcome(stats, cursor, run)
        })?;
    Ok((out, handle))
}

/// Starts the encode stage: every frame to every sink in order, then `finish` on every sink —
/// also after a failure anywhere, so that what was written stays complete.
pub(crate) fn encode<'s, 'a: 's>(
    scope: &'s Scope<'s, '_>,
    rx: Receiver<Item<RenderedFrame>>,
    mut sinks: Vec<Box<dyn FrameSink + 'a>>,
    pool: Option<rayon::ThreadPool>,
    alive: Sender<()>,
) -> std::io::Result<ScopedJoinHandle<'s, Outcome>> {
    thread::Builder::new()
        .name(format!("dynibl-{}", Stage::Encode.name()))
        .spawn_scoped(scope, move || {
            let _alive = alive;
            let (mut stats, mut cursor) = (StageStats::default(), Cursor::default());
            let run = catch_unwind(AssertUnwindSafe(|| {
                transform::<RenderedFrame, RenderedFrame>(
                    &mut stats,
                    &mut cursor,
                    &rx,
                    None,
                    |item, _| {
                        on_pool(pool.as_ref(), || {
                            sinks
                                .iter_mut()
                                .try_for_each(|sink| sink.write(&item.value))
                        })?;
                        Ok(item)
                    },
                )
            }));
            drop(rx);
            let mut result = outcome(stats, cursor, run);
            let t = Instant::now();
            for sink in sinks.iter_mut() {
                let finish = || on_pool(pool.as_ref(), || sink.finish());
                let finished = match catch_unwind(AssertUnwindSafe(finish)) {
                    Ok(r) => r.map_err(StageError::Failed),
                    Err(payload) => Err(StageError::Panicked(panic_message(&*payload))),
                };
                if let Err(cause) = finished {
                    if result.failure.is_some() {
                        tracing::warn!("finishing an output after an earlier failure: {cause}");
                    } else {
                        result.failure = Some(Failure {
                            position: result.stats.frames,
                            frame: None,
                            cause,
                        });
                    }
                }
            }
            result.stats.busy += t.elapsed();
            result
        })
}
