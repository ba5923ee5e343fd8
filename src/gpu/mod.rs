//! The GPU rendering backend: wgpu compute kernels that trace the primary rays and run the
//! estimators on the GPU, with the CPU path (`estimator`) as their reference.
//!
//! This is the only module that uses wgpu. A [`GpuContext`] (instance, adapter, device, queue)
//! is created once per run and handed to every kernel. The WGSL sources live in the top-level
//! `shaders/` folder and are embedded at compile time ([`shaders`]); the structs that cross
//! between host and GPU are in [`layout`], each with its size and field offsets asserted at
//! compile time so that they cannot drift from their WGSL twins.
//!
//! On a machine without a GPU, Mesa's lavapipe (a Vulkan driver on the CPU, `llvmpipe`) is an
//! adapter like any other; `scripts/install-deps` installs it, and CI runs the GPU tests on it.

pub mod estimator;
pub mod kernels;
pub mod layout;
pub mod particle_filter;
pub mod scene;
pub mod shaders;

use crate::error::{Error, Result};

/// The device and queue every kernel runs on, with the adapter they came from.
#[derive(Debug)]
pub struct GpuContext {
    adapter: wgpu::Adapter,
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    /// A cap on the shading points per tile below what the limits allow (tests of tiling).
    max_points_per_tile: Option<u32>,
    /// A cap on a tile's largest per-point buffer below the adapter's binding limit (tests of
    /// tiling by size).
    max_tile_bytes: Option<u64>,
    /// Whether the device writes timestamp queries in compute passes.
    timestamps: bool,
}

impl GpuContext {
    /// The first adapter wgpu offers (high-performance preference; `WGPU_BACKEND` and
    /// `WGPU_ADAPTER_NAME` choose among several), with a device of the adapter's own limits.
    ///
    /// # Errors
    /// [`Error::Gpu`] when there is no adapter or the device cannot be created.
    pub fn new() -> Result<Self> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| Error::gpu(None, format!("no GPU adapter found ({e})")))?;
        Self::with_adapter(adapter)
    }

    /// A context on a given adapter, with timestamp queries where the adapter has them (else
    /// saying once, in the log, that kernel times are the host's wall clock per submit).
    ///
    /// # Errors
    /// [`Error::Gpu`] when the device cannot be created.
    pub fn with_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        let info = adapter.get_info();
        let limits = adapter.limits();
        let timestamps = adapter.features().contains(wgpu::Features::TIMESTAMP_QUERY);
        if !timestamps {
            tracing::info!(
                "{}: timestamps unsupported; kernel times are the host's wall clock per submit",
                info.name
            );
        }
        let required_features = if timestamps {
            wgpu::Features::TIMESTAMP_QUERY
        } else {
            wgpu::Features::empty()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("dynibl"),
            required_features,
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| {
            Error::gpu(
                None,
                format!("cannot open a device on `{}`: {e}", info.name),
            )
        })?;
        Ok(GpuContext {
            adapter,
            device,
            queue,
            info,
            max_points_per_tile: None,
            max_tile_bytes: None,
            timestamps,
        })
    }

    /// The same context timing kernels by the host's clock per submit even where the device has
    /// timestamp queries (the fallback of adapters without them).
    pub fn without_timestamps(mut self) -> Self {
        self.timestamps = false;
        self
    }

    /// Whether kernels are timed by timestamp queries (else by the host's clock per submit).
    pub fn has_timestamps(&self) -> bool {
        self.timestamps
    }

    /// The same context with at most `points` shading points per tile (rounded down to whole
    /// workgroups, at least one), fewer than the adapter's limits need: renders split into more
    /// tiles, with the same results.
    pub fn with_max_points_per_tile(mut self, points: u32) -> Self {
        self.max_points_per_tile = Some(points);
        self
    }

    /// The same context with tiles whose largest per-point buffer holds at most `bytes` (as if
    /// the adapter bound no more per storage buffer): kernels whose points take more bytes get
    /// smaller tiles, with the same results.
    pub fn with_max_tile_bytes(mut self, bytes: u64) -> Self {
        self.max_tile_bytes = Some(bytes);
        self
    }

    /// The most shading points one tile holds when each point takes `bytes_per_point` bytes in
    /// the largest of a kernel's per-point buffers: every buffer of a tile within the adapter's
    /// `max_storage_buffer_binding_size` and `max_buffer_size` (lavapipe: 128 MiB and 256 MiB),
    /// a whole number of workgroups, at most `max_compute_workgroups_per_dimension` (65 535)
    /// of them, so that a tile of one thread per point is a 1-D dispatch, and at most
    /// [`Self::with_max_points_per_tile`]'s cap (and within [`Self::with_max_tile_bytes`]). (A dispatch of more threads than that, such as
    /// the parity tests' probe of several threads per point, spreads its groups over x and y.)
    pub fn points_per_tile(&self, bytes_per_point: u64) -> u32 {
        let limits = self.device.limits();
        let bytes = limits
            .max_storage_buffer_binding_size
            .min(limits.max_buffer_size)
            .min(self.max_tile_bytes.unwrap_or(u64::MAX))
            .max(1);
        let group = u64::from(kernels::WORKGROUP_SIZE);
        let by_limits = (bytes / bytes_per_point.max(1))
            .min(u64::from(limits.max_compute_workgroups_per_dimension) * group);
        let cap = self.max_points_per_tile.map_or(u64::MAX, u64::from);
        let points = by_limits.min(cap) / group * group;
        points.max(group) as u32
    }

    /// `count` consecutive points split into tiles of at most
    /// [`Self::points_per_tile`]`(bytes_per_point)`: each tile's first point and count, one
    /// empty tile for no points.
    pub fn tiles(&self, count: usize, bytes_per_point: u64) -> Vec<(u32, u32)> {
        let per_tile = self.points_per_tile(bytes_per_point) as usize;
        if count == 0 {
            return vec![(0, 0)];
        }
        (0..count)
            .step_by(per_tile)
            .map(|start| (start as u32, per_tile.min(count - start) as u32))
            .collect()
    }

    /// The adapter's name and backend, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)`.
    pub fn description(&self) -> String {
        format!("{} ({:?})", self.info.name, self.info.backend)
    }

    /// What wgpu says about the adapter.
    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The adapter.
    pub fn adapter(&self) -> &wgpu::Adapter {
        &self.adapter
    }

    /// The device.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }
}

/// A GPU estimator: a per-frame one ([`estimator::GpuPerFrame`]) or the particle filter with
/// its state on the device ([`particle_filter::GpuParticleFilter`]).
#[derive(Debug)]
pub enum GpuEstimator {
    /// `env`, `brdf`, `mis`, `bir` (each variant boxed: they hold kilobytes of buffer handles).
    PerFrame(Box<estimator::GpuPerFrame>),
    /// `pf`.
    Filter(Box<particle_filter::GpuParticleFilter>),
}

impl GpuEstimator {
    /// `method`'s GPU estimator over `points` already on the device.
    ///
    /// # Errors
    /// [`Error::Gpu`] for a method without a GPU kernel ([`estimator::has_kernel`]), options
    /// beyond the kernel's limits, or a kernel that cannot be built.
    pub fn with_points(
        ctx: &GpuContext,
        method: crate::estimator::Method,
        config: crate::estimator::EstimatorConfig,
        scene: scene::GpuScene,
        points: scene::GpuPoints,
    ) -> Result<Self> {
        Ok(match method {
            crate::estimator::Method::ParticleFilter => GpuEstimator::Filter(Box::new(
                particle_filter::GpuParticleFilter::with_points(ctx, config, scene, points)?,
            )),
            _ => GpuEstimator::PerFrame(Box::new(estimator::GpuPerFrame::with_points(
                ctx, method, config, scene, points,
            )?)),
        })
    }

    /// `method`'s GPU estimator over `scene`, its primary rays traced on the GPU (`per_pixel`
    /// per pixel).
    ///
    /// # Errors
    /// As [`Self::with_points`], and when the primary rays cannot be traced.
    pub fn new(
        ctx: &GpuContext,
        method: crate::estimator::Method,
        config: crate::estimator::EstimatorConfig,
        scene: &crate::scene::Scene,
        per_pixel: u32,
    ) -> Result<Self> {
        let gpu_scene = scene::GpuScene::new(ctx, scene);
        let points = scene::GpuPoints::trace(ctx, &gpu_scene, scene, per_pixel)?;
        Self::with_points(ctx, method, config, gpu_scene, points)
    }

    /// The method's name.
    pub fn name(&self) -> &'static str {
        match self {
            GpuEstimator::PerFrame(e) => e.name(),
            GpuEstimator::Filter(e) => e.name(),
        }
    }

    /// Changes the budget and seed of `config` (and the filter's options), starting a filter
    /// afresh: the same method over the same points, as a new estimator with `config` would run.
    ///
    /// # Errors
    /// [`Error::Gpu`] for the filter's options beyond its limits.
    pub fn configure(
        &mut self,
        ctx: &GpuContext,
        config: crate::estimator::EstimatorConfig,
    ) -> Result<()> {
        match self {
            GpuEstimator::PerFrame(e) => {
                e.configure(config);
                Ok(())
            }
            GpuEstimator::Filter(e) => e.configure(ctx, config),
        }
    }

    /// Renders frame `input`.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device runs out of memory or is lost.
    pub fn render(
        &mut self,
        ctx: &GpuContext,
        input: &crate::estimator::FrameInput<'_>,
    ) -> Result<(crate::frame::RenderedFrame, crate::estimator::RenderStats)> {
        match self {
            GpuEstimator::PerFrame(e) => e.render(ctx, input),
            GpuEstimator::Filter(e) => e.render(ctx, input),
        }
    }

    /// Submits frame `input` without waiting for it (at most two frames in flight; see
    /// [`estimator::GpuPerFrame::dispatch`]).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device runs out of memory, or two frames are
    /// already in flight.
    pub fn dispatch(
        &mut self,
        ctx: &GpuContext,
        input: &crate::estimator::FrameInput<'_>,
    ) -> Result<()> {
        match self {
            GpuEstimator::PerFrame(e) => e.dispatch(ctx, input),
            GpuEstimator::Filter(e) => e.dispatch(ctx, input),
        }
    }

    /// Waits for the oldest frame in flight and returns its image over `env` (that frame's
    /// environment); `None` when no frame is in flight.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device is lost or the read-back fails.
    pub fn collect_frame(
        &mut self,
        ctx: &GpuContext,
        env: &crate::frame::EnvFrame,
    ) -> Result<Option<(crate::frame::RenderedFrame, crate::estimator::RenderStats)>> {
        match self {
            GpuEstimator::PerFrame(e) => e.collect_frame(ctx, env),
            GpuEstimator::Filter(e) => e.collect_frame(ctx, env),
        }
    }
}
