//! The per-frame estimators `env`, `brdf`, `mis` and BIR on the GPU (`shaders/mis.wgsl`): the
//! shading points stay on the device for the whole run, each frame uploads the environment and
//! its sampling tables, runs one thread per shading point and reads back one estimate per point;
//! the host averages each pixel's points as `estimator::render_points` does.

use super::GpuContext;
use super::kernels::{Kernel, output, storage, submit_and_read, uniform};
use super::layout::{
    BIR_FROM_BOTH, BIR_FROM_BRDF, BIR_FROM_ENV, EnvParams, MisParams, POINT_SURFACE, PointResult,
    SampleRecord,
};
use super::scene::{GpuPoints, GpuScene};
use super::shaders::MIS;
use crate::error::{Error, Result};
use crate::estimator::bir::CandidateSource;
use crate::estimator::per_frame::PerFrame;
use crate::estimator::{EstimatorConfig, FrameInput, Method, RenderStats};
use crate::frame::RenderedFrame;
use crate::scene::Scene;
use glam::Vec3;

/// One environment frame and its distribution on the device.
#[derive(Debug)]
pub struct GpuEnvironment {
    params: EnvParams,
    tables: wgpu::Buffer,
    dist_texels: wgpu::Buffer,
    env_texels: wgpu::Buffer,
}

fn texels4(texels: &[Vec3]) -> Vec<[f32; 4]> {
    texels.iter().map(|c| c.extend(0.0).to_array()).collect()
}

impl GpuEnvironment {
    /// Uploads `input`'s environment, the frame its distribution was built from, and the
    /// distribution's tables.
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the distribution uses the alias sampler (the GPU
    /// samples the binary-search tables only).
    pub fn upload(ctx: &GpuContext, input: &FrameInput<'_>) -> Result<Self> {
        let dist = input.distribution;
        let tables = dist.sampling_tables().ok_or_else(|| {
            Error::gpu(
                Some(input.env.number),
                "the GPU samples environment distributions with the binary-search sampler only",
            )
        })?;
        let mut flat = Vec::with_capacity(
            tables.marginal_cdf.len() + tables.conditional_cdf.len() + tables.cos_theta.len(),
        );
        flat.extend_from_slice(tables.marginal_cdf);
        let conditional_offset = flat.len() as u32;
        flat.extend_from_slice(tables.conditional_cdf);
        let cos_offset = flat.len() as u32;
        flat.extend_from_slice(tables.cos_theta);
        let (width, height) = (dist.width(), dist.height());
        let (env_width, env_height) = (input.env.width(), input.env.height());
        let params = EnvParams {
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
        };
        Ok(GpuEnvironment {
            params,
            tables: storage(ctx, "env tables", &flat),
            dist_texels: storage(ctx, "distribution texels", &texels4(dist.frame().texels())),
            env_texels: storage(ctx, "environment texels", &texels4(input.env.texels())),
        })
    }
}

/// Whether `method` has a GPU kernel (here: `env`, `brdf`, `mis` and the BIR variants).
pub fn has_kernel(method: Method) -> bool {
    matches!(
        method,
        Method::Env | Method::Brdf | Method::Mis | Method::Bir(_)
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
    probe: Option<Kernel>,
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
                    "method `{}` has no GPU kernel yet (env, brdf, mis and bir do)",
                    method.name()
                ),
            ));
        };
        let entry = if bir.is_some() { "bir" } else { "main" };
        Ok(GpuPerFrame {
            method,
            split,
            bir,
            config,
            name: method.name(),
            scene,
            points,
            main: Kernel::new(ctx, &MIS, entry)?,
            probe: None,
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

    /// The shading points on the device.
    pub fn points(&self) -> &GpuPoints {
        &self.points
    }

    fn params(&self, input: &FrameInput<'_>, env: &GpuEnvironment) -> MisParams {
        MisParams {
            point_count: self.points.points.len() as u32,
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
            env: env.params,
            ..Default::default()
        }
    }

    fn groups(
        &self,
        ctx: &GpuContext,
        kernel: &Kernel,
        params: &wgpu::Buffer,
        env: &GpuEnvironment,
        out: (u32, &wgpu::Buffer),
    ) -> [wgpu::BindGroup; 2] {
        [
            kernel.bind(ctx, 0, &[&self.scene.nodes, &self.scene.triangles]),
            kernel.bind_at(
                ctx,
                1,
                &[
                    (0, params),
                    (1, &self.points.buffer),
                    (2, &env.tables),
                    (3, &env.dist_texels),
                    (4, &env.env_texels),
                    out,
                ],
            ),
        ]
    }

    /// Every shading point's estimate for frame `input` (zero for background points).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device runs out of memory or is lost.
    pub fn point_results(
        &self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
    ) -> Result<Vec<PointResult>> {
        let env = GpuEnvironment::upload(ctx, input)?;
        let params = uniform(ctx, "mis params", &self.params(input, &env));
        let count = self.points.points.len();
        let results = output::<PointResult>(ctx, "point results", count);
        let [g0, g1] = self.groups(ctx, &self.main, &params, &env, (5, &results));
        let mut encoder = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some(self.name),
            });
        self.main.dispatch(&mut encoder, &[&g0, &g1], count as u32);
        submit_and_read(ctx, encoder, &results, count, Some(input.env.number))
    }

    /// Every sample of every point as the kernel draws it, `spp` consecutive records per
    /// point, with its visibility: for comparing directions and pdfs with the CPU.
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
        let params = uniform(ctx, "mis params", &self.params(input, &env));
        let count = self.points.points.len() * (self.split.0 + self.split.1) as usize;
        let records = output::<SampleRecord>(ctx, "sample records", count);
        let [g0, g1] = self.groups(ctx, kernel, &params, &env, (6, &records));
        let mut encoder = ctx
            .device()
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("probe"),
            });
        kernel.dispatch(&mut encoder, &[&g0, &g1], count as u32);
        submit_and_read(ctx, encoder, &records, count, Some(input.env.number))
    }

    /// Renders frame `input`: each pixel the mean of its points, background points showing the
    /// environment (looked up on the host, as the CPU does).
    ///
    /// # Errors
    /// [`Error::Gpu`] naming the frame when the device runs out of memory or is lost.
    pub fn render(
        &self,
        ctx: &GpuContext,
        input: &FrameInput<'_>,
    ) -> Result<(RenderedFrame, RenderStats)> {
        let results = self.point_results(ctx, input)?;
        let GpuPoints {
            width,
            height,
            per_pixel,
            ..
        } = self.points;
        let spp = per_pixel as usize;
        let mut frame = RenderedFrame::black(input.env.number, input.env.time, width, height);
        let mut stats = RenderStats::default();
        let per_pixel = self
            .points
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
                    input.env.radiance(Vec3::from_array(p.origin))
                };
            }
            *out = sum / spp as f32;
        }
        Ok((frame, stats))
    }
}
