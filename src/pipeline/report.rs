//! Stage-throughput profiling: what each stage's thread spent its time on, how full its output
//! channel ran, and which stage limits the pipeline.
//!
//! Every stage's wall time splits into **busy** (doing its work: reading, filtering, rendering,
//! encoding), **starved** (blocked in `recv`, waiting for input) and **blocked** (in `send`,
//! waiting for room downstream). In a balanced pipeline the slowest stage is busy all the time
//! and the others are starved or blocked; the pipeline's rate is then the slowest stage's busy
//! rate `frames / busy`. [`PipelineReport::efficiency`] is the pipeline's measured rate over
//! that bound.

use std::fmt;
use std::path::Path;
use std::time::Duration;

use serde::Serialize;

use super::Stage;
use crate::error::{Error, Result};

/// Counters one stage keeps while it runs.
#[derive(Clone, Debug, Default)]
pub(crate) struct StageStats {
    pub frames: u64,
    pub busy: Duration,
    pub starved: Duration,
    pub blocked: Duration,
    /// Sum, count and maximum of the output channel's length sampled after each send.
    pub queue_sum: u64,
    pub queue_samples: u64,
    pub queue_max: usize,
    pub shadow_rays: u64,
    pub shading_samples: u64,
    pub kernel_ns: u64,
    pub kernel_clock: Option<crate::estimator::KernelClock>,
}

impl StageStats {
    /// Records the output channel's length after a send.
    pub fn sample_queue(&mut self, len: usize) {
        self.queue_sum += len as u64;
        self.queue_samples += 1;
        self.queue_max = self.queue_max.max(len);
    }
}

/// Occupancy of a stage's output channel, sampled after every send.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct QueueReport {
    /// The channel's capacity.
    pub capacity: usize,
    /// Mean number of frames waiting in the channel.
    pub mean: f64,
    /// Largest number of frames seen waiting.
    pub max: usize,
    /// Number of samples (sends).
    pub samples: u64,
}

/// The profile of one stage.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StageReport {
    /// Which stage.
    pub stage: Stage,
    /// Frames it completed.
    pub frames: u64,
    /// Seconds doing its work.
    pub busy_s: f64,
    /// Seconds waiting for input.
    pub starved_s: f64,
    /// Seconds waiting for room in its output channel.
    pub blocked_s: f64,
    /// `busy_s` over the pipeline's wall time.
    pub busy_fraction: f64,
    /// Busy-time rate `frames / busy_s`: the pipeline's rate if this stage were the only limit.
    pub frames_per_s: f64,
    /// Its output channel (none for the last stage).
    pub output_queue: Option<QueueReport>,
    /// False when the stage was still blocked (in a read of its input stream) when the pipeline
    /// stopped on an error, and was left behind; its counters are then zero.
    pub finished: bool,
}

impl StageReport {
    pub(crate) fn new(
        stage: Stage,
        stats: &StageStats,
        wall: Duration,
        capacity: Option<usize>,
        finished: bool,
    ) -> Self {
        let busy = stats.busy.as_secs_f64();
        let wall = wall.as_secs_f64();
        StageReport {
            stage,
            frames: stats.frames,
            busy_s: busy,
            starved_s: stats.starved.as_secs_f64(),
            blocked_s: stats.blocked.as_secs_f64(),
            busy_fraction: if wall > 0.0 { busy / wall } else { 0.0 },
            frames_per_s: if busy > 0.0 {
                stats.frames as f64 / busy
            } else {
                0.0
            },
            output_queue: capacity.map(|capacity| QueueReport {
                capacity,
                mean: if stats.queue_samples > 0 {
                    stats.queue_sum as f64 / stats.queue_samples as f64
                } else {
                    0.0
                },
                max: stats.queue_max,
                samples: stats.queue_samples,
            }),
            finished,
        }
    }
}

/// The profile of a whole pipeline run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PipelineReport {
    /// Capacity of every channel between stages.
    pub capacity: usize,
    /// Frames that went through every stage (written by the encode stage).
    pub frames: u64,
    /// Seconds from the start to the encode stage's end.
    pub wall_s: f64,
    /// `frames / wall_s`.
    pub frames_per_s: f64,
    /// The stages in pipeline order.
    pub stages: Vec<StageReport>,
    /// The stage with the highest busy fraction.
    pub bottleneck: Stage,
    /// The lowest busy-time rate of any stage that completed frames: the bound on
    /// `frames_per_s`.
    pub slowest_stage_frames_per_s: f64,
    /// `frames_per_s / slowest_stage_frames_per_s` (1 = the pipeline runs at the slowest stage's
    /// rate; less is lost to start-up, draining and contention between stages).
    pub efficiency: f64,
    /// Shadow rays the render stage traced.
    pub shadow_rays: u64,
    /// Integrand evaluations of the render stage.
    pub shading_samples: u64,
    /// Mean time of the render stage's GPU kernels per frame, ms (none on the CPU).
    pub kernel_ms_per_frame: Option<f64>,
    /// How the kernels were timed: `GPU timestamps`, or the host's wall clock per submit where
    /// the adapter has no timestamp queries (none on the CPU).
    pub kernel_clock: Option<&'static str>,
}

impl PipelineReport {
    pub(crate) fn new(
        capacity: usize,
        wall: Duration,
        stages: Vec<StageReport>,
        render: &StageStats,
    ) -> Self {
        let frames = stages.last().map_or(0, |s| s.frames);
        let wall_s = wall.as_secs_f64();
        let frames_per_s = if wall_s > 0.0 {
            frames as f64 / wall_s
        } else {
            0.0
        };
        let bottleneck = stages
            .iter()
            .max_by(|a, b| a.busy_fraction.total_cmp(&b.busy_fraction))
            .map_or(Stage::Render, |s| s.stage);
        let slowest = stages
            .iter()
            .filter(|s| s.frames > 0 && s.frames_per_s > 0.0)
            .map(|s| s.frames_per_s)
            .fold(f64::INFINITY, f64::min);
        let slowest = if slowest.is_finite() { slowest } else { 0.0 };
        PipelineReport {
            capacity,
            frames,
            wall_s,
            frames_per_s,
            stages,
            bottleneck,
            slowest_stage_frames_per_s: slowest,
            efficiency: if slowest > 0.0 {
                frames_per_s / slowest
            } else {
                0.0
            },
            shadow_rays: render.shadow_rays,
            shading_samples: render.shading_samples,
            kernel_ms_per_frame: render
                .kernel_clock
                .map(|_| render.kernel_ns as f64 * 1e-6 / render.frames.max(1) as f64),
            kernel_clock: render.kernel_clock.map(|c| c.describe()),
        }
    }

    /// The report of `stage`.
    pub fn stage(&self, stage: Stage) -> &StageReport {
        // Every report holds all four stages in pipeline order.
        &self.stages[stage as usize]
    }

    /// The report as pretty-printed JSON.
    pub fn to_json(&self) -> String {
        // Serialising plain numbers and strings cannot fail.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Writes the JSON report to `path`, atomically.
    ///
    /// # Errors
    /// [`Error::Io`] naming `path`.
    pub fn write_json(&self, path: &Path) -> Result<()> {
        let json = self.to_json();
        crate::io::write_atomically(path, |w| {
            std::io::Write::write_all(w, json.as_bytes()).map_err(|e| Error::io(path, e))
        })
    }
}

/// The stage table: one row per stage, then the pipeline's rate and its bottleneck.
impl fmt::Display for PipelineReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:<7} {:>6} {:>8} {:>9} {:>9} {:>6} {:>9}  out queue",
            "stage", "frames", "busy s", "starved s", "blocked s", "busy%", "frames/s"
        )?;
        for s in &self.stages {
            let queue = match s.output_queue {
                Some(q) => format!("{:.2} mean, {} max of {}", q.mean, q.max, q.capacity),
                None => "-".into(),
            };
            writeln!(
                f,
                "{:<7} {:>6} {:>8.3} {:>9.3} {:>9.3} {:>6.1} {:>9.2}  {}{}",
                s.stage.name(),
                s.frames,
                s.busy_s,
                s.starved_s,
                s.blocked_s,
                100.0 * s.busy_fraction,
                s.frames_per_s,
                queue,
                if s.finished { "" } else { " (left blocked)" }
            )?;
        }
        if let (Some(ms), Some(clock)) = (self.kernel_ms_per_frame, self.kernel_clock) {
            writeln!(f, "render kernels: {ms:.3} ms/frame on the GPU ({clock})")?;
        }
        let b = self.stage(self.bottleneck);
        write!(
            f,
            "pipeline: {} frames in {:.3} s = {:.2} frames/s; bottleneck: {} ({:.1}% busy, {:.2} \
             frames/s); pipeline / slowest stage = {:.3}",
            self.frames,
            self.wall_s,
            self.frames_per_s,
            self.bottleneck.name(),
            100.0 * b.busy_fraction,
            b.frames_per_s,
            self.efficiency
        )
    }
}
