//! The per-frame estimators `env`, `brdf`, `mis` and BIR on the GPU (`shaders/mis.wgsl`): the
//! shading points stay on the device for the whole run, each frame uploads the environment and
//! its sampling tables, runs one thread per shading point and reads back one estimate per point;
//! the host averages each pixel's points as `estimator::render_points` does.

use super::GpuContext;
use super::kernels::{
    FramesInFlight, Kernel, ReadBack, ensure_buffer, output, staging, submit_and_read_all,
    submit_reads, uniform, write_storage, write_uniform,
};
use super::layout::{
    BIR_FROM_BOTH, BIR_FROM_BRDF, BIR_FROM_ENV, EnvParams, MisParams, POINT_SURFACE, PointResult,
    SAMPLER_INDEPENDENT, SAMPLER_SOBOL, SampleRecord,
};
use super::scene::{GpuPoints, GpuScene};
use super::shaders::MIS;
use crate::error::{Error, Result};
use crate::estimator::bir::CandidateSource;
use crate::estimator::per_frame::PerFrame;
use crate::estimator::{
    EstimatorConfig, FrameInput, KernelClock, LightSampler, Method, RenderStats,
};
use crate::frame::{EnvFrame, RenderedFrame};
use crate::scene::Scene;
use glam::Vec3;
use std::mem::size_of;

/// One environment frame and its distribution on the device.
#[derive(Debug)]
pub struct GpuEnvironment {
    /// The distribution's and the environment's sizes and constants (`EnvParams` in
    /// `shaders/env.wgsl`).
    pub params: EnvParams,
    /// The marginal CDF, the conditional CDFs and the rows' cos θ, one after another
    /// (`env_tables`).
    pub tables: wgpu::Buffer,
    /// The texels of the frame the distribution was built from (`dist_texels`).
    pub dist_texels: wgpu::Buffer,
    /// The environment's texels (`env_texels`).
    pub env_texels: wgpu::Buffer,
}

/// `input`'s environment in the layout of the buffers: the parameters, the tables, and the two
/// frames' texels padded to four floats, written into the host vectors given (kept from frame
/// to frame).
pub(crate) fn flatten(
    input: &FrameInput<'_>,
    tables_out: &mut Vec<f32>,
    dist_out: &mut Vec<[f32; 4]>,
    env_out: &mut Vec<[f32; 4]>,
) -> Result<EnvParams> {
    let dist = input.distribution;
    let tables = dist.sampling_tables().ok_or_else(|| {
        Error::gpu(
            Some(input.env.number),
            "the GPU samples environment distributions with the binary-search sampler only",
        )
    })?;
    tables_out.clear();
    tables_out.extend_from_slice(tables.marginal_cdf);
    let conditional_offset = tables_out.len() as u32;
    tables_out.extend_from_slice(tables.conditional_cdf);
    let cos_offset = tables_out.len() as u32;
    tables_out.extend_from_slice(tables.cos_theta);
    let texels4 = |out: &mut Vec<[f32; 4]>, texels: &[Vec3]| {
        out.clear();
        out.extend(texels.iter().map(|c| c.extend(0.0).to_array()));
    };
    texels4(dist_out, dist.frame().texels());
    texels4(env_out, input.env.texels());
    let (width, height) = (dist.width(), dist.height());
    let (env_width, env_height) = (input.env.width(), input.env.height());
    Ok(EnvParams {
        width,
        height,
        env_width,
        env_height,
        conditional_offset,
        cos_offset,
        uniform_weights: u32::from(tables.luminance_offset.is_none()),
        same_resolution: u32::from((width, height) == (env_width, env_height)),
        luminance_offset: tables.luminance_offset.unwrap_or(0.0),
        inv_weight_sum: tables.inv_weight_sum,
        margin_frac_u: tables.margin_frac_u,
        edge_margin_cos: tables.edge_margin_cos,
    })
}

/// The limit on one storage binding, checked before an environment's buffers are made: the
/// environment is not tiled (every point may sample any texel).
pub(crate) fn check_binding(ctx: &GpuContext, frame: i64, what: &str, bytes: usize) -> Result<()> {
    let limit = ctx.device().limits().max_storage_buffer_binding_size;
    if bytes as u64 > limit {
        return Err(Error::gpu(
            Some(frame),
            format!(
                "the {what} take {bytes} bytes, more than the adapter's {limit} bytes per storage \
                 buffer; use a smaller environment"
            ),
        ));
    }
    Ok(())
}

impl GpuEnvironment {
    /// Uploads `input`'s environment, the frame its distribution was built from, and the
    /// distribution's tables, into new buffers.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the distribution uses the alias sampler (the GPU
    /// samples the binary-search tables only) or a buffer exceeds the adapter's limits.
    pub fn upload(ctx: &GpuContext, input: &FrameInput<'_>) -> Result<Self> {
        let mut slot = None;
        let mut host = EnvHost::default();
        Self::write(ctx, &mut slot, &mut host, input)?;
        Ok(slot.expect("written above"))
    }

    /// Writes `input`'s environment into `slot` with `queue.write_buffer`, reusing its buffers
    /// while their sizes hold (re-created, or created in an empty slot, when they change);
    /// `host` is the host-side staging kept with the slot. Returns whether a buffer was
    /// re-created (bind groups over the slot must then be rebuilt).
    ///
    /// # Errors
    /// As [`Self::upload`].
    pub fn write(
        ctx: &GpuContext,
        slot: &mut Option<GpuEnvironment>,
        host: &mut EnvHost,
        input: &FrameInput<'_>,
    ) -> Result<bool> {
        let params = flatten(input, &mut host.tables, &mut host.dist, &mut host.env)?;
        let frame = input.env.number;
        check_binding(ctx, frame, "environment tables", 4 * host.tables.len())?;
        check_binding(ctx, frame, "distribution texels", 16 * host.dist.len())?;
        check_binding(ctx, frame, "environment texels", 16 * host.env.len())?;
        let (mut tables, mut dist_texels, mut env_texels) = match slot.take() {
            Some(e) => (Some(e.tables), Some(e.dist_texels), Some(e.env_texels)),
            None => (None, None, None),
        };
        let mut created = write_storage(ctx, &mut tables, "env tables", &host.tables);
        created |= write_storage(ctx, &mut dist_texels, "distribution texels", &host.dist);
        created |= write_storage(ctx, &mut env_texels, "environment texels", &host.env);
        *slot = Some(GpuEnvironment {
            params,
            tables: tables.expect("written above"),
            dist_texels: dist_texels.expect("written above"),
            env_texels: env_texels.expect("written above"),
        });
        Ok(created)
    }
}

/// The host's copies of an environment in the buffers' layout, kept from frame to frame so
/// that writing one allocates nothing once the sizes settle.
#[derive(Debug, Default)]
pub struct EnvHost {
    pub(crate) tables: Vec<f32>,
    pub(crate) dist: Vec<[f32; 4]>,
    pub(crate) env: Vec<[f32; 4]>,
}

/// One tile's per-frame buffers: its parameters, its results and their read-back, and the bind
/// group over them, the tile's points and the set's environment.
#[derive(Debug, Default)]
struct TileBuffers {
    params: Option<wgpu::Buffer>,
    results: Option<wgpu::Buffer>,
    staging: Option<wgpu::Buffer>,
    group: Option<wgpu::BindGroup>,
}

/// One of the two sets of per-frame buffers, used by every other frame: frame t + 1's
/// environment is written into the set frame t's kernel does not read, so its upload never
/// has to wait for frame t's render (each frame is still read back before the next is given,
/// so today the two meet only in the queue).
#[derive(Debug, Default)]
struct FrameSet {
    env: Option<GpuEnvironment>,
    host: EnvHost,
    tiles: Vec<TileBuffers>,
}

/// Whether `method` has a GPU kernel: `env`, `brdf`, `mis` and the BIR variants here, the
/// particle filter in [`super::particle_filter`].
pub fn has_kernel(method: Method) -> bool {
    matches!(
        method,
        Method::Env | Method::Brdf | Method::Mis | Method::Bir(_) | Method::ParticleFilter
    )
}

/// How `method` with `config` splits its samples between the environment and the BRDF, and
/// BIR's candidate source; `None` for a method without a kernel here.
fn split_of(
    method: Method,
    config: EstimatorConfig,
) -> Option<((u32, u32), Option<CandidateSource>)> {
    match method {
        Method::Env | Method::Brdf | Method::Mis => {
            Some((PerFrame::new(method, config).split(), None))
        }
        Method::Bir(source) => Some(((config.spp, 0), Some(source))),
        _ => None,
    }
}

/// The per-frame estimators `env`, `brdf` and `mis` on the GPU, with the scene and its shading
/// points resident on the device.
#[derive(Debug)]
pub struct GpuPerFrame {
    method: Method,
    split: (u32, u32),
    /// BIR's candidate source, `None` for the per-frame sampling methods.
    bir: Option<CandidateSource>,
    config: EstimatorConfig,
    name: &'static str,
    scene: GpuScene,
    points: GpuPoints,
    main: Kernel,
    /// Group 0 of `main`: the scene.
    scene_group: wgpu::BindGroup,
    probe: Option<Kernel>,
    /// The two sets of per-frame buffers, and the one the next frame uses.
    sets: [FrameSet; 2],
    next_set: usize,
    /// The results of the last frame, kept for their memory.
    results: Vec<PointResult>,
    /// The frames submitted and not yet read back, and the sets' pass timers.
    in_flight: FramesInFlight,
    /// The last frame's kernel time in nanoseconds and its clock.
    kernel_time: (u64, KernelClock),
}

impl GpuPerFrame {
    /// Uploads `scene`, traces its primary rays on the GPU (`per_pixel` per pixel) and builds the
    /// kernel; `method` is [`Method::Env`], [`Method::Brdf`], [`Method::Mis`] or [`Method::Bir`].
    ///
    /// # Errors
    /// [`Error::Gpu`] when a kernel cannot be built or run, or for another method.
    pub fn new(
        ctx: &GpuContext,
        method: Method,
        config: EstimatorConfig,
        scene: &Scene,
        per_pixel: u32,
    ) -> Result<Self> {
        let gpu_scene = GpuScene::new(ctx, scene);
        let points = GpuPoints::trace(ctx, &gpu_scene, scene, per_pixel)?;
        Self::with_points(ctx, method, config, gpu_scene, points)
    }

    /// The estimator over points already on the device (traced, or uploaded from the CPU's).
    ///
    /// # Errors
    /// [`Error::Gpu`] when the kernel cannot be built, or for a method other than `env`, `brdf`,
    /// `mis` or BIR.
    pub fn with_points(
        ctx: &GpuContext,
        method: Method,
        config: EstimatorConfig,
        scene: GpuScene,
        points: GpuPoints,
    ) -> Result<Self> {
        let Some((split, bir)) = split_of(method, config) else {
            return Err(Error::gpu(
                None,
                format!(
                    "method `{}` has no per-frame GPU kernel (env, brdf, mis and bir have; pf runs in gpu::particle_filter)",
                    method.name()
                ),
            ));
        };
        let entry = if bir.is_some() { "bir" } else { "main" };
        let main = Kernel::new(ctx, &MIS, entry)?;
        let scene_group = main.bind(ctx, 0, &[&scene.nodes, &scene.triangles]);
        Ok(GpuPerFrame {
            method,
            split,
            bir,
            config,
            name: method.name(),
            scene,
            points,
            main,
            scene_group,
            probe: None,
            sets: Default::default(),
            next_set: 0,
            results: Vec::new(),
            in_flight: FramesInFlight::default(),
            kernel_time: (0, KernelClock::HostSubmit),
        })
    }

    /// Changes the seed of the random numbers (independent runs over the same points).
    pub fn set_seed(&mut self, seed: u32) {
        self.config.seed = seed;
    }

    /// Changes the budget and seed (`spp`, `candidates`, `seed` of `config`): the same method
    /// over the same points at another budget, as a fresh estimator with `config` would run.
    pub fn configure(&mut self, config: EstimatorConfig) {
        let (split, _) = split_of(self.method, config).expect("a method with a kernel");
        self.split = split;
        self.config = config;
    }

    /// The method's name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// The last frame's kernel time in nanoseconds (all its tiles) and how it was measured.
    pub fn kernel_time(&self) -> (u64, KernelClock) {
        self.kernel_time
    }

    /// The shading points on the device.
    pub fn points(&self) -> &GpuPoints {
        &self.points
    }

    /// The parameters of the tile of `count` points from `first_point`.
    fn params(
        &self,
        input: &FrameInput<'_>,
        env: &EnvParams,
        (first_point, count): (u32, u32),
    ) -> MisParams {
        MisParams {
            point_count: count,
            first_point,
            seed: self.config.seed,
            position: input.position,
            n_env: self.split.0,
            n_brdf: self.split.1,
            candidates: self.config.candidates.max(1),
            bir_source: match self.bir {
                Some(CandidateSource::Brdf) => BIR_FROM_BRDF,
                Some(CandidateSource::Both) => BIR_FROM_BOTH,
                _ => BIR_FROM_ENV,
            },
            env: *env,
            sampler: match self.config.sampler {
                LightSampler::Independent => SAMPLER_INDEPENDENT,
                LightSampler::Sobol => SAMPLER_SOBOL,
            },
            per_pixel: self.points.per_pixel,
            _pad0: 0,
            _pad1: 0,
        }
    }

    /// Every shading point's estimate for frame `input` (zero for background points): the
    /// environment written into the next set of buffers, one dispatch per tile of points, and
    /// the results read back through the set's persistent staging buffers (any frames still in
    /// flight are collected first, and dropped).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device runs out of memory or is lost.
    pub fn point_results(
        &mut self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
    ) -> Result<&[PointResult]> {
        while !self.in_flight.is_empty() {
            self.collect(ctx)?;
        }
        self.dispatch(ctx, input)?;
        self.collect(ctx)?;
        Ok(&self.results)
    }

    /// Writes frame `input` into the next set of buffers and submits its kernel without waiting
    /// for it, so that the host can prepare the next frame (or read back the previous one)
    /// while the device renders this one. At most two frames are in flight, one per set:
    /// [`Self::collect`] the oldest first.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device runs out of memory, or when the set
    /// this frame needs still holds a frame not collected.
    pub fn dispatch(&mut self, ctx: &GpuContext, input: &FrameInput<'_>) -> Result<()> {
        let set = self.next_set;
        let result = self.dispatch_frame(ctx, input);
        if result.is_err() {
            // Nothing of this frame is in flight: its set is free again.
            self.next_set = set;
        }
        result
    }

    fn dispatch_frame(&mut self, ctx: &GpuContext, input: &FrameInput<'_>) -> Result<()> {
        let frame = input.env.number;
        if self.in_flight.busy(self.next_set) {
            return Err(Error::gpu(
                Some(frame),
                "two frames are already in flight: collect one first",
            ));
        }
        let oom = ctx
            .device()
            .push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let prepared = self.prepare_set(ctx, input);
        if let Some(e) = pollster::block_on(oom.pop()) {
            return Err(Error::gpu(Some(frame), format!("out of GPU memory: {e}")));
        }
        let index = prepared?;
        let mut encoder = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some(self.name),
            });
        let set = &self.sets[index];
        let timer = self.in_flight.timer(index);
        timer.start(ctx, self.points.tiles.len() as u32);
        for (k, (tile, buffers)) in self.points.tiles.iter().zip(&set.tiles).enumerate() {
            let group = buffers.group.as_ref().expect("prepared");
            self.main.dispatch_timed(
                &mut encoder,
                &[&self.scene_group, group],
                tile.count,
                timer.pass(k as u32),
            );
        }
        timer.resolve(&mut encoder);
        let reads = set_reads(&self.points, &self.sets[index]);
        let in_flight = submit_reads::<PointResult>(ctx, encoder, &reads, Some(frame))?;
        self.in_flight.push(index, in_flight);
        Ok(())
    }

    /// Waits for the oldest frame in flight and reads its results back into
    /// [`Self::results`] (and its kernel time); returns its number, or `None` when no frame is
    /// in flight.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device is lost or the read-back fails.
    pub fn collect(&mut self, ctx: &GpuContext) -> Result<Option<i64>> {
        let (points, sets) = (&self.points, &self.sets);
        let collected =
            self.in_flight
                .collect(ctx, |set| set_reads(points, &sets[set]), &mut self.results)?;
        Ok(collected.map(|c| {
            self.kernel_time = c.kernel_time;
            c.frame.unwrap_or_default()
        }))
    }

    /// The last collected frame's results, one per shading point.
    pub fn results(&self) -> &[PointResult] {
        &self.results
    }

    /// Writes frame `input` into the next set of buffers (re-creating only those whose sizes
    /// changed, and the bind groups over them) and returns the set's index.
    fn prepare_set(&mut self, ctx: &GpuContext, input: &FrameInput<'_>) -> Result<usize> {
        let index = self.next_set;
        let mut set = std::mem::take(&mut self.sets[index]);
        let result = self.write_set(ctx, input, &mut set);
        self.sets[index] = set;
        result?;
        self.next_set = 1 - index;
        Ok(index)
    }

    fn write_set(
        &self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
        set: &mut FrameSet,
    ) -> Result<()> {
        let env_created = GpuEnvironment::write(ctx, &mut set.env, &mut set.host, input)?;
        let env = set.env.as_ref().expect("written above");
        set.tiles
            .resize_with(self.points.tiles.len(), TileBuffers::default);
        let usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC;
        for (tile, b) in self.points.tiles.iter().zip(&mut set.tiles) {
            let params = self.params(input, &env.params, (tile.start, tile.count));
            write_uniform(ctx, &mut b.params, "mis params", &params);
            let bytes = (size_of::<PointResult>() * tile.count.max(1) as usize) as u64;
            let results_created = ensure_buffer(ctx, &mut b.results, "point results", bytes, usage);
            if b.staging.as_ref().is_none_or(|s| s.size() < bytes) {
                b.staging = Some(staging(ctx, "point results read-back", bytes));
            }
            if env_created || results_created || b.group.is_none() {
                b.group = Some(self.main.bind_at(
                    ctx,
                    1,
                    &[
                        (0, b.params.as_ref().expect("written above")),
                        (1, &tile.buffer),
                        (2, &env.tables),
                        (3, &env.dist_texels),
                        (4, &env.env_texels),
                        (5, b.results.as_ref().expect("ensured above")),
                    ],
                ));
            }
        }
        Ok(())
    }

    /// Every sample of every point as the kernel draws it, `spp` consecutive records per
    /// point, with its visibility: for comparing directions and pdfs with the CPU. One
    /// dispatch per tile of points, into buffers of its own (not the per-frame sets).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the kernel cannot be built or run.
    ///
    /// # Panics
    /// For BIR, whose samples are not probed.
    pub fn probe(&mut self, ctx: &GpuContext, input: &FrameInput<'_>) -> Result<Vec<SampleRecord>> {
        assert!(
            self.bir.is_none(),
            "the probe draws the per-frame methods' samples"
        );
        if self.probe.is_none() {
            self.probe = Some(Kernel::new(ctx, &MIS, "probe")?);
        }
        let kernel = self.probe.as_ref().expect("built above");
        let env = GpuEnvironment::upload(ctx, input)?;
        let spp = (self.split.0 + self.split.1) as usize;
        let g0 = kernel.bind(ctx, 0, &[&self.scene.nodes, &self.scene.triangles]);
        let mut encoder = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("probe"),
            });
        let mut outputs = Vec::new();
        for tile in &self.points.tiles {
            let params = uniform(
                ctx,
                "mis params",
                &self.params(input, &env.params, (tile.start, tile.count)),
            );
            let count = tile.count as usize * spp;
            check_binding(
                ctx,
                input.env.number,
                "probe's records",
                count * size_of::<SampleRecord>(),
            )?;
            let records = output::<SampleRecord>(ctx, "sample records", count);
            let g1 = kernel.bind_at(
                ctx,
                1,
                &[
                    (0, &params),
                    (1, &tile.buffer),
                    (2, &env.tables),
                    (3, &env.dist_texels),
                    (4, &env.env_texels),
                    (6, &records),
                ],
            );
            kernel.dispatch(&mut encoder, &[&g0, &g1], count as u32);
            let staging = staging(
                ctx,
                "sample records read-back",
                (count * size_of::<SampleRecord>()) as u64,
            );
            outputs.push((records, staging, count));
        }
        let reads: Vec<ReadBack<'_>> = outputs
            .iter()
            .map(|(src, staging, count)| ReadBack {
                src,
                staging,
                count: *count,
            })
            .collect();
        let mut out = Vec::new();
        submit_and_read_all(ctx, encoder, &reads, Some(input.env.number), &mut out)?;
        Ok(out)
    }

    /// Renders frame `input`: each pixel the mean of its points, background points showing the
    /// environment (looked up on the host, as the CPU does).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device runs out of memory or is lost.
    pub fn render(
        &mut self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
    ) -> Result<(RenderedFrame, RenderStats)> {
        self.point_results(ctx, input)?;
        Ok(assemble_frame(
            &self.points,
            &self.results,
            input.env,
            self.kernel_time,
        ))
    }

    /// [`Self::collect`], and the collected frame's image over `env` (the frame that was
    /// dispatched, whose background the image shows); `None` when no frame is in flight.
    ///
    /// # Errors
    /// As [`Self::collect`].
    pub fn collect_frame(
        &mut self,
        ctx: &GpuContext,
        env: &EnvFrame,
    ) -> Result<Option<(RenderedFrame, RenderStats)>> {
        let Some(frame) = self.collect(ctx)? else {
            return Ok(None);
        };
        collected_frame(frame, env, &self.points, &self.results, self.kernel_time).map(Some)
    }
}

/// The read-backs of a set's results, one per tile of points.
fn set_reads<'b>(points: &GpuPoints, set: &'b FrameSet) -> Vec<ReadBack<'b>> {
    points
        .tiles
        .iter()
        .zip(&set.tiles)
        .map(|(tile, b)| ReadBack {
            src: b.results.as_ref().expect("prepared"),
            staging: b.staging.as_ref().expect("prepared"),
            count: tile.count as usize,
        })
        .collect()
}

/// The image of collected frame `frame` over `env`, the environment it was dispatched with
/// ([`assemble_frame`]).
///
/// # Errors
/// [`Error::Gpu`] when `env` is another frame's.
pub(crate) fn collected_frame(
    frame: i64,
    env: &EnvFrame,
    points: &GpuPoints,
    results: &[PointResult],
    kernel_time: (u64, KernelClock),
) -> Result<(RenderedFrame, RenderStats)> {
    if frame != env.number {
        return Err(Error::gpu(
            Some(frame),
            format!(
                "frame {frame} was read back, but frame {}'s environment was given",
                env.number
            ),
        ));
    }
    Ok(assemble_frame(points, results, env, kernel_time))
}

/// The frame from every point's result: each pixel the mean of its points, background points
/// showing the environment (looked up on the host, as the CPU does), with the work counted and
/// the kernels' time.
pub(crate) fn assemble_frame(
    points: &GpuPoints,
    results: &[PointResult],
    env: &EnvFrame,
    (kernel_ns, clock): (u64, KernelClock),
) -> (RenderedFrame, RenderStats) {
    let (width, height, spp) = (points.width, points.height, points.per_pixel as usize);
    let mut frame = RenderedFrame::black(env.number, env.time, width, height);
    let mut stats = RenderStats {
        kernel_ns,
        kernel_clock: Some(clock),
        ..RenderStats::default()
    };
    let per_pixel = points
        .points
        .chunks_exact(spp)
        .zip(results.chunks_exact(spp));
    for (out, (points, results)) in frame.pixels.iter_mut().zip(per_pixel) {
        let mut sum = Vec3::ZERO;
        for (p, r) in points.iter().zip(results) {
            sum += if p.kind == POINT_SURFACE {
                stats.shadow_rays += u64::from(r.shadow_rays);
                stats.shading_samples += u64::from(r.shading_samples);
                stats.surface_points += 1;
                Vec3::from_array(r.radiance)
            } else {
                env.radiance(Vec3::from_array(p.origin))
            };
        }
        *out = sum / spp as f32;
    }
    (frame, stats)
}
