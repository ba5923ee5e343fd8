//! Building compute pipelines and moving data: storage buffers from slices, dispatches over a
//! 1-D range of threads, and read-back, with wgpu's errors (validation, out of memory, a lost
//! device) turned into [`Error::Gpu`] naming the frame.

use super::GpuContext;
use super::layout::{RngAnswer, RngQuery};
use super::shaders::{Program, RNG_TEST};
use crate::error::{Error, Result};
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
        let n = threads.div_ceil(WORKGROUP_SIZE).max(1);
        let x = n.min(65_535);
        let y = n.div_ceil(x);
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(self.name),
            timestamp_writes: None,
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

/// Submits `encoder` after copying the first `count` values of `src` to a staging buffer, waits,
/// and returns them. `frame` names the frame in errors (out of memory, device lost).
///
/// # Errors
/// [`Error::Gpu`] when the submission runs out of memory, fails validation or the device is
/// lost.
pub fn submit_and_read<T: Pod>(
    ctx: &GpuContext,
    mut encoder: wgpu::CommandEncoder,
    src: &wgpu::Buffer,
    count: usize,
    frame: Option<i64>,
) -> Result<Vec<T>> {
    let device = ctx.device();
    let size = (std::mem::size_of::<T>() * count) as u64;
    if size == 0 {
        ctx.queue().submit(Some(encoder.finish()));
        return Ok(Vec::new());
    }
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let validation = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let staging = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("read-back"),
        size,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    encoder.copy_buffer_to_buffer(src, 0, &staging, 0, size);
    ctx.queue().submit(Some(encoder.finish()));
    let (tx, rx) = std::sync::mpsc::channel();
    staging.map_async(wgpu::MapMode::Read, .., move |r| {
        let _ = tx.send(r);
    });
    let polled = device.poll(wgpu::PollType::wait_indefinitely());
    let validation = pollster::block_on(validation.pop());
    let oom = pollster::block_on(oom.pop());
    if let Some(e) = oom {
        return Err(Error::gpu(frame, format!("out of GPU memory: {e}")));
    }
    if let Some(e) = validation {
        return Err(Error::gpu(frame, format!("{e}")));
    }
    polled.map_err(|e| Error::gpu(frame, format!("the device was lost or timed out: {e}")))?;
    match rx.recv() {
        Ok(Ok(())) => {}
        Ok(Err(e)) => {
            return Err(Error::gpu(
                frame,
                format!("cannot read the result back: {e}"),
            ));
        }
        Err(_) => {
            return Err(Error::gpu(
                frame,
                "the device was lost before the result was read",
            ));
        }
    }
    let view = staging
        .get_mapped_range(..)
        .map_err(|e| Error::gpu(frame, format!("cannot read the result back: {e}")))?;
    let out = bytemuck::pod_collect_to_vec(&view);
    drop(view);
    staging.unmap();
    Ok(out)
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
