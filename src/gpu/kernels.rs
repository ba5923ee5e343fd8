//! Building compute pipelines and moving data: storage buffers from slices, dispatches over a
//! 1-D range of threads, and read-back, with wgpu's errors (validation, out of memory, a lost
//! device) turned into [`Error::Gpu`] naming the frame.

use super::GpuContext;
use super::layout::{RngAnswer, RngQuery};
use super::shaders::{Program, RNG_TEST};
use crate::error::{Error, Result};
use crate::estimator::KernelClock;
use bytemuck::Pod;
use wgpu::util::DeviceExt;

/// Threads per workgroup of every 1-D kernel (`@workgroup_size(64)` in the WGSL).
pub const WORKGROUP_SIZE: u32 = 64;

/// A compute pipeline with its bind-group layouts taken from the shader.
#[derive(Debug)]
pub struct Kernel {
    pipeline: wgpu::ComputePipeline,
    name: &'static str,
}

impl Kernel {
    /// Compiles `program` and builds the pipeline of its entry point `entry`.
    ///
    /// # Errors
    /// [`Error::Gpu`] when the shader does not compile or the pipeline cannot be built.
    pub fn new(ctx: &GpuContext, program: &Program, entry: &'static str) -> Result<Self> {
        let device = ctx.device();
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(program.name),
            source: wgpu::ShaderSource::Wgsl(program.source().into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(program.name),
            layout: None,
            module: &module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions::default(),
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::gpu(
                None,
                format!("cannot build kernel `{}::{entry}`: {e}", program.name),
            ));
        }
        Ok(Kernel {
            pipeline,
            name: program.name,
        })
    }

    /// A bind group for group `group` of this kernel, binding `buffers[k]` at binding `k`.
    pub fn bind(&self, ctx: &GpuContext, group: u32, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let pairs: Vec<(u32, &wgpu::Buffer)> = buffers
            .iter()
            .enumerate()
            .map(|(k, b)| (k as u32, *b))
            .collect();
        self.bind_at(ctx, group, &pairs)
    }

    /// A bind group for group `group` of this kernel from `(binding, buffer)` pairs (an entry
    /// point's layout holds only the bindings it uses).
    pub fn bind_at(
        &self,
        ctx: &GpuContext,
        group: u32,
        buffers: &[(u32, &wgpu::Buffer)],
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry<'_>> = buffers
            .iter()
            .map(|(k, b)| wgpu::BindGroupEntry {
                binding: *k,
                resource: b.as_entire_binding(),
            })
            .collect();
        ctx.device().create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(self.name),
            layout: &self.pipeline.get_bind_group_layout(group),
            entries: &entries,
        })
    }

    /// Records a dispatch of at least `threads` threads (`WORKGROUP_SIZE` per group, spread
    /// over x and y when there are more than 65 535 groups; the WGSL recovers the linear index
    /// from `num_workgroups`).
    pub fn dispatch(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        groups: &[&wgpu::BindGroup],
        threads: u32,
    ) {
        self.dispatch_timed(encoder, groups, threads, None);
    }

    /// [`Self::dispatch`] in a pass that writes `timestamps` (from [`PassTimer::pass`]).
    pub fn dispatch_timed(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        groups: &[&wgpu::BindGroup],
        threads: u32,
        timestamps: Option<wgpu::ComputePassTimestampWrites<'_>>,
    ) {
        let n = threads.div_ceil(WORKGROUP_SIZE).max(1);
        let x = n.min(65_535);
        let y = n.div_ceil(x);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(self.name),
            timestamp_writes: timestamps,
        });
        pass.set_pipeline(&self.pipeline);
        for (k, g) in groups.iter().enumerate() {
            pass.set_bind_group(k as u32, *g, &[]);
        }
        pass.dispatch_workgroups(x, y, 1);
    }
}

/// A storage buffer holding `data`; one zeroed value when `data` is empty, since a binding
/// cannot be empty (kernels take their counts from their parameters, not the buffer's length).
pub fn storage<T: Pod>(ctx: &GpuContext, label: &str, data: &[T]) -> wgpu::Buffer {
    let zero = [T::zeroed()];
    let contents: &[u8] = bytemuck::cast_slice(if data.is_empty() { &zero[..] } else { data });
    ctx.device()
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_DST
                | wgpu::BufferUsages::COPY_SRC,
        })
}

/// A uniform buffer holding `value`.
pub fn uniform<T: Pod>(ctx: &GpuContext, label: &str, value: &T) -> wgpu::Buffer {
    ctx.device()
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::bytes_of(value),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
}

/// A zeroed storage buffer for `count` values of `T`, written by a kernel and read back.
pub fn output<T: Pod>(ctx: &GpuContext, label: &str, count: usize) -> wgpu::Buffer {
    ctx.device().create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (std::mem::size_of::<T>() * count.max(1)) as u64,
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// A buffer the host reads kernel results back through (`MAP_READ`), of `bytes` bytes.
pub fn staging(ctx: &GpuContext, label: &str, bytes: u64) -> wgpu::Buffer {
    ctx.device().create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(4),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

/// `slot`'s buffer, re-created (zeroed) with `usage` when it is missing or not `bytes` long;
/// whether it was re-created. Persistent buffers are kept this way from frame to frame while
/// their sizes hold.
pub fn ensure_buffer(
    ctx: &GpuContext,
    slot: &mut Option<wgpu::Buffer>,
    label: &str,
    bytes: u64,
    usage: wgpu::BufferUsages,
) -> bool {
    let bytes = bytes.max(4).next_multiple_of(wgpu::COPY_BUFFER_ALIGNMENT);
    if slot.as_ref().is_some_and(|b| b.size() == bytes) {
        return false;
    }
    *slot = Some(ctx.device().create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes,
        usage,
        mapped_at_creation: false,
    }));
    true
}

/// Writes `data` into `slot`'s storage buffer with `queue.write_buffer`, re-creating the buffer
/// only when its size changes (one zeroed value for empty `data`, as [`storage`]); whether it
/// was re-created.
pub fn write_storage<T: Pod>(
    ctx: &GpuContext,
    slot: &mut Option<wgpu::Buffer>,
    label: &str,
    data: &[T],
) -> bool {
    let zero = [T::zeroed()];
    let bytes: &[u8] = bytemuck::cast_slice(if data.is_empty() { &zero[..] } else { data });
    let usage =
        wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC;
    let created = ensure_buffer(ctx, slot, label, bytes.len() as u64, usage);
    let buffer = slot.as_ref().expect("ensured above");
    // write_buffer wants a multiple of 4 bytes; every Pod here is made of 4-byte fields.
    ctx.queue().write_buffer(buffer, 0, bytes);
    created
}

/// Writes `value` into `slot`'s uniform buffer, re-creating it only when missing.
pub fn write_uniform<T: Pod>(
    ctx: &GpuContext,
    slot: &mut Option<wgpu::Buffer>,
    label: &str,
    value: &T,
) {
    let bytes = bytemuck::bytes_of(value);
    let usage = wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST;
    ensure_buffer(ctx, slot, label, bytes.len() as u64, usage);
    ctx.queue()
        .write_buffer(slot.as_ref().expect("ensured above"), 0, bytes);
}

/// One read-back: `count` values of `T` from the start of `src`, through `staging` (at least as
/// long).
pub struct ReadBack<'b> {
    /// The buffer the kernel wrote.
    pub src: &'b wgpu::Buffer,
    /// The `MAP_READ` buffer it is copied to.
    pub staging: &'b wgpu::Buffer,
    /// Values to read.
    pub count: usize,
}

/// Submits `encoder` after copying the first `count` values of `src` to a staging buffer, waits,
/// and returns them. `frame` names the frame in errors (out of memory, device lost).
///
/// # Errors
/// [`Error::Gpu`] when the submission runs out of memory, fails validation or the device is
/// lost.
pub fn submit_and_read<T: Pod>(
    ctx: &GpuContext,
    encoder: wgpu::CommandEncoder,
    src: &wgpu::Buffer,
    count: usize,
    frame: Option<i64>,
) -> Result<Vec<T>> {
    let oom = ctx
        .device()
        .push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let bytes = (std::mem::size_of::<T>() * count) as u64;
    let staging = staging(ctx, "read-back", bytes);
    if let Some(e) = pollster::block_on(oom.pop()) {
        return Err(Error::gpu(frame, format!("out of GPU memory: {e}")));
    }
    let mut out = Vec::with_capacity(count);
    submit_and_read_all(
        ctx,
        encoder,
        &[ReadBack {
            src,
            staging: &staging,
            count,
        }],
        frame,
        &mut out,
    )?;
    Ok(out)
}

/// Submits `encoder` after copying the first `count` values of each read-back's `src` to its
/// staging buffer, waits, and appends the values to `out` in order. `frame` names the frame in
/// errors (out of memory, device lost). [`submit_reads`] then [`InFlight::finish`].
///
/// # Errors
/// [`Error::Gpu`] when the device runs out of memory, is lost, or the read-back fails.
pub fn submit_and_read_all<T: Pod>(
    ctx: &GpuContext,
    encoder: wgpu::CommandEncoder,
    reads: &[ReadBack<'_>],
    frame: Option<i64>,
    out: &mut Vec<T>,
) -> Result<()> {
    submit_reads::<T>(ctx, encoder, reads, frame)?.finish(ctx, reads, out)
}

/// A submission whose read-backs are under way: [`Self::finish`] waits for this submission
/// alone (not for any submitted after it) and reads the values.
#[derive(Debug)]
pub struct InFlight {
    index: wgpu::SubmissionIndex,
    mapped: std::sync::mpsc::Receiver<(usize, std::result::Result<(), wgpu::BufferAsyncError>)>,
    frame: Option<i64>,
}

impl InFlight {
    /// The frame this submission renders (as given to [`submit_reads`]).
    pub fn frame(&self) -> Option<i64> {
        self.frame
    }

    /// The submission's index, for [`PassTimer::finish_at`].
    pub fn index(&self) -> &wgpu::SubmissionIndex {
        &self.index
    }

    /// Waits for the submission, then appends each read-back's values to `out` in order and
    /// unmaps its staging buffer. `reads` are the ones given to [`submit_reads`].
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device is lost or the read-back fails.
    pub fn finish<T: Pod>(
        self,
        ctx: &GpuContext,
        reads: &[ReadBack<'_>],
        out: &mut Vec<T>,
    ) -> Result<()> {
        let frame = self.frame;
        let size = |r: &ReadBack<'_>| (std::mem::size_of::<T>() * r.count) as u64;
        let polled = ctx.device().poll(wgpu::PollType::Wait {
            submission_index: Some(self.index),
            timeout: None,
        });
        polled.map_err(|e| Error::gpu(frame, format!("the device was lost or timed out: {e}")))?;
        // Another thread's poll may be the one that runs a callback (the device is shared), so
        // wait for each; a callback dropped unrun (a lost device) ends the channel.
        let mapped = reads.iter().filter(|r| size(r) > 0).count();
        let mut results: Vec<_> = (0..mapped).map_while(|_| self.mapped.recv().ok()).collect();
        if results.len() < mapped {
            return Err(Error::gpu(
                frame,
                "the device was lost before the result was read",
            ));
        }
        results.sort_by_key(|(k, _)| *k);
        if let Some((_, Err(e))) = results.iter().find(|(_, r)| r.is_err()) {
            return Err(Error::gpu(
                frame,
                format!("cannot read the result back: {e}"),
            ));
        }
        for r in reads.iter().filter(|r| size(r) > 0) {
            let view = r
                .staging
                .get_mapped_range(..size(r))
                .map_err(|e| Error::gpu(frame, format!("cannot read the result back: {e}")))?;
            match bytemuck::try_cast_slice::<u8, T>(&view) {
                Ok(values) => out.extend_from_slice(values),
                Err(_) => out.extend(bytemuck::pod_collect_to_vec::<u8, T>(&view)),
            }
            drop(view);
            r.staging.unmap();
        }
        Ok(())
    }
}

/// A frame read back by [`FramesInFlight::collect`].
#[derive(Clone, Copy, Debug)]
pub struct Collected {
    /// The frame's number, as submitted.
    pub frame: Option<i64>,
    /// Its kernel time in nanoseconds, and how it was measured.
    pub kernel_time: (u64, KernelClock),
}

/// The frames an estimator has submitted and not yet read back, oldest first, each with the
/// set of per-frame buffers it uses (at most one per set), and a pass timer per set.
#[derive(Debug, Default)]
pub struct FramesInFlight {
    timers: [PassTimer; 2],
    queue: std::collections::VecDeque<(usize, InFlight)>,
}

impl FramesInFlight {
    /// Whether set `set` holds a frame in flight.
    pub fn busy(&self, set: usize) -> bool {
        self.queue.iter().any(|(s, _)| *s == set)
    }

    /// Whether no frame is in flight.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// Set `set`'s pass timer.
    pub fn timer(&mut self, set: usize) -> &mut PassTimer {
        &mut self.timers[set]
    }

    /// Adds a submitted frame that uses set `set`.
    pub fn push(&mut self, set: usize, frame: InFlight) {
        self.queue.push_back((set, frame));
    }

    /// Waits for the oldest frame, replaces `out` with its values (read through
    /// `reads(its set)`, the read-backs it was submitted with) and returns its number and
    /// kernel time (in nanoseconds, and how it was measured); `None` when no frame is in
    /// flight.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device is lost or the read-back fails.
    pub fn collect<'b, T: Pod>(
        &mut self,
        ctx: &GpuContext,
        reads: impl FnOnce(usize) -> Vec<ReadBack<'b>>,
        out: &mut Vec<T>,
    ) -> Result<Option<Collected>> {
        let Some((set, in_flight)) = self.queue.pop_front() else {
            return Ok(None);
        };
        let frame = in_flight.frame();
        let submission = in_flight.index().clone();
        out.clear();
        in_flight.finish(ctx, &reads(set), out)?;
        let kernel_time = self.timers[set].finish_at(ctx, Some(submission));
        Ok(Some(Collected { frame, kernel_time }))
    }
}

/// Submits `encoder` after copying the first `count` values of `T` of each read-back's `src`
/// to its staging buffer, and starts mapping the staging buffers; returns at once. The staging
/// buffers stay mapped, so unusable by other submissions, until [`InFlight::finish`].
///
/// # Errors
/// [`Error::Gpu`] naming `frame` when the submission runs out of memory or is invalid.
pub fn submit_reads<T: Pod>(
    ctx: &GpuContext,
    mut encoder: wgpu::CommandEncoder,
    reads: &[ReadBack<'_>],
    frame: Option<i64>,
) -> Result<InFlight> {
    let device = ctx.device();
    let size = |r: &ReadBack<'_>| (std::mem::size_of::<T>() * r.count) as u64;
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
    for r in reads.iter().filter(|r| size(r) > 0) {
        encoder.copy_buffer_to_buffer(r.src, 0, r.staging, 0, size(r));
    }
    let index = ctx.queue().submit(Some(encoder.finish()));
    let (tx, rx) = std::sync::mpsc::channel();
    for (k, r) in reads.iter().enumerate().filter(|(_, r)| size(r) > 0) {
        let tx = tx.clone();
        r.staging
            .map_async(wgpu::MapMode::Read, ..size(r), move |result| {
                let _ = tx.send((k, result));
            });
    }
    drop(tx);
    let validation = pollster::block_on(validation.pop());
    let oom = pollster::block_on(oom.pop());
    if let Some(e) = oom {
        return Err(Error::gpu(frame, format!("out of GPU memory: {e}")));
    }
    if let Some(e) = validation {
        return Err(Error::gpu(frame, format!("{e}")));
    }
    Ok(InFlight {
        index,
        mapped: rx,
        frame,
    })
}

/// The GPU time of a submission's compute passes: timestamp queries at each pass's start and
/// end where the device has them ([`GpuContext::has_timestamps`]), else the host's wall clock
/// from [`Self::start`] to [`Self::finish`] (the submission and its wait, and whatever the host
/// did in between when the frame was in flight). Its buffers are kept
/// from one submission to the next.
#[derive(Debug, Default)]
pub struct PassTimer {
    queries: Option<wgpu::QuerySet>,
    capacity: u32,
    passes: u32,
    resolve: Option<wgpu::Buffer>,
    staging: Option<wgpu::Buffer>,
    started: Option<std::time::Instant>,
}

impl PassTimer {
    /// Starts timing a submission of `passes` compute passes.
    pub fn start(&mut self, ctx: &GpuContext, passes: u32) {
        self.passes = passes;
        self.started = Some(std::time::Instant::now());
        if !ctx.has_timestamps() || passes == 0 {
            return;
        }
        if self.capacity < 2 * passes {
            self.capacity = 2 * passes;
            self.queries = Some(ctx.device().create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("pass timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: self.capacity,
            }));
        }
        let bytes = 8 * u64::from(2 * passes);
        let usage = wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC;
        ensure_buffer(ctx, &mut self.resolve, "timestamps", bytes, usage);
        if self.staging.as_ref().is_none_or(|s| s.size() < bytes) {
            self.staging = Some(staging(ctx, "timestamps read-back", bytes));
        }
    }

    /// The timestamp writes of pass `k` (< the `passes` of [`Self::start`]); none without
    /// timestamps.
    pub fn pass(&self, k: u32) -> Option<wgpu::ComputePassTimestampWrites<'_>> {
        self.queries.as_ref().filter(|_| k < self.passes).map(|q| {
            wgpu::ComputePassTimestampWrites {
                query_set: q,
                beginning_of_pass_write_index: Some(2 * k),
                end_of_pass_write_index: Some(2 * k + 1),
            }
        })
    }

    /// Records the resolution of the timestamps into `encoder`, after the passes.
    pub fn resolve(&self, encoder: &mut wgpu::CommandEncoder) {
        if let (Some(q), Some(resolve), Some(staging)) =
            (&self.queries, &self.resolve, &self.staging)
            && self.passes > 0
        {
            encoder.resolve_query_set(q, 0..2 * self.passes, resolve, 0);
            encoder.copy_buffer_to_buffer(resolve, 0, staging, 0, 8 * u64::from(2 * self.passes));
        }
    }

    /// The passes' time in nanoseconds and how it was measured, once the submission is done
    /// (after [`submit_and_read_all`]); the host's time since [`Self::start`] without
    /// timestamps, or when they cannot be read.
    pub fn finish(&mut self, ctx: &GpuContext) -> (u64, KernelClock) {
        self.finish_at(ctx, None)
    }

    /// [`Self::finish`], waiting only for submission `index` (`None`: the latest), so that a
    /// submission made after it keeps running. Without timestamps, the host's time since
    /// [`Self::start`] then spans whatever the host did in between.
    pub fn finish_at(
        &mut self,
        ctx: &GpuContext,
        index: Option<wgpu::SubmissionIndex>,
    ) -> (u64, KernelClock) {
        let host = self
            .started
            .take()
            .map_or(0, |t| t.elapsed().as_nanos() as u64);
        if self.queries.is_none() || self.passes == 0 {
            return (host, KernelClock::HostSubmit);
        }
        let staging = self.staging.as_ref().expect("made with the queries");
        let bytes = 8 * u64::from(2 * self.passes);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.map_async(wgpu::MapMode::Read, ..bytes, move |r| {
            let _ = tx.send(r);
        });
        let polled = ctx.device().poll(wgpu::PollType::Wait {
            submission_index: index,
            timeout: None,
        });
        if polled.is_err() || !matches!(rx.recv(), Ok(Ok(()))) {
            return (host, KernelClock::HostSubmit);
        }
        let ticks: Vec<u64> = match staging.get_mapped_range(..bytes) {
            Ok(view) => bytemuck::pod_collect_to_vec(&view),
            Err(_) => {
                staging.unmap();
                return (host, KernelClock::HostSubmit);
            }
        };
        staging.unmap();
        let period = f64::from(ctx.queue().get_timestamp_period());
        let ticks: u64 = ticks
            .chunks_exact(2)
            .map(|p| p[1].saturating_sub(p[0]))
            .sum();
        ((ticks as f64 * period) as u64, KernelClock::Timestamps)
    }
}

/// The random-number known-answer kernel (`shaders/rng_test.wgsl`): each query's 32 bits and
/// unit float as the GPU computes them.
///
/// # Errors
/// [`Error::Gpu`] when the kernel cannot be built or run.
pub fn rng_answers(ctx: &GpuContext, queries: &[RngQuery]) -> Result<Vec<RngAnswer>> {
    let kernel = Kernel::new(ctx, &RNG_TEST, "main")?;
    let q = storage(ctx, "rng queries", queries);
    let out = output::<RngAnswer>(ctx, "rng answers", queries.len());
    let group = kernel.bind(ctx, 0, &[&q, &out]);
    let mut encoder = ctx
        .device()
        .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("rng") });
    kernel.dispatch(&mut encoder, &[&group], queries.len() as u32);
    submit_and_read(ctx, encoder, &out, queries.len(), None)
}
