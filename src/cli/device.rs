//! `--device cpu|gpu|auto`: where the estimator runs, and the renderer that hides the
//! difference from the command's frame loop.

use dynibl::Error;
use dynibl::estimator::{
    self, Estimator, EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoints,
};
use dynibl::frame::RenderedFrame;
use dynibl::gpu::estimator::has_kernel;
use dynibl::gpu::{GpuContext, GpuEstimator};
use dynibl::pipeline::FrameRenderer;
use dynibl::scene::{Bvh, Scene};

/// Where to render, as the command line names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Device {
    /// The CPU estimators (the reference).
    Cpu,
    /// The wgpu backend; an error when there is no adapter or the method has no GPU kernel.
    Gpu,
    /// The GPU when an adapter exists and the method has a kernel, else the CPU (saying why).
    Auto,
}

/// Whether `method` runs on the GPU under `device` (which must not be `cpu`), `doing` naming
/// what the CPU then does instead ("rendering", "evaluating it"): `--device gpu` with a method
/// that has no GPU kernel is an error naming the method, `--device auto` says in one line that
/// the method runs on the CPU.
///
/// # Errors
/// [`Error::Gpu`] for `--device gpu` and a method without a GPU kernel.
pub fn method_on_gpu(device: Device, method: Method, doing: &str) -> Result<bool, Error> {
    match device {
        Device::Cpu => Ok(false),
        _ if has_kernel(method) => Ok(true),
        Device::Gpu => Err(Error::gpu(
            None,
            format!(
                "--method {} has no GPU kernel yet (env, brdf, mis, bir and pf have); use --device cpu",
                method.name()
            ),
        )),
        Device::Auto => {
            eprintln!(
                "--device auto: --method {} has no GPU kernel; {doing} on the CPU",
                method.name()
            );
            Ok(false)
        }
    }
}

/// The GPU context `device` asks for: none for `cpu`; for `gpu`, the first adapter's or an
/// error; for `auto`, the first adapter's, or none, saying in one line that `doing` runs on the
/// CPU.
///
/// # Errors
/// [`Error::Gpu`] for `--device gpu` without an adapter or when the device cannot be opened.
pub fn gpu_context(device: Device, doing: &str) -> Result<Option<GpuContext>, Error> {
    if device == Device::Cpu {
        return Ok(None);
    }
    match (device, GpuContext::new()) {
        (_, Ok(ctx)) => Ok(Some(ctx)),
        (Device::Auto, Err(e)) => {
            eprintln!("--device auto: {e}; {doing} on the CPU");
            Ok(None)
        }
        (_, Err(e)) => Err(e),
    }
}

/// The estimator, on the CPU or on the GPU with its own context, points and scene.
pub enum Renderer {
    /// The CPU estimator.
    Cpu(Box<dyn Estimator>),
    /// The GPU estimator and the context it runs on.
    Gpu(Box<(GpuContext, GpuEstimator)>),
}

impl Renderer {
    /// The renderer `device` resolves to. The GPU one traces its own primary rays
    /// (`pixel_samples` per pixel).
    ///
    /// # Errors
    /// [`Error::Gpu`] for `--device gpu` without an adapter or with a method that has no
    /// GPU kernel, and when the GPU's setup fails.
    pub fn new(
        device: Device,
        method: Method,
        config: EstimatorConfig,
        scene: &Scene,
        pixel_samples: u32,
    ) -> Result<Self, Error> {
        let cpu = || Renderer::Cpu(estimator::estimator(method, config));
        if !method_on_gpu(device, method, "rendering")? {
            return Ok(cpu());
        }
        let Some(ctx) = gpu_context(device, "rendering")? else {
            return Ok(cpu());
        };
        tracing::info!("rendering on {}", ctx.description());
        let gpu = GpuEstimator::new(&ctx, method, config, scene, pixel_samples)?;
        Ok(Renderer::Gpu(Box::new((ctx, gpu))))
    }

    /// Whether it renders on the GPU.
    pub fn is_gpu(&self) -> bool {
        matches!(self, Renderer::Gpu(_))
    }
}

impl FrameRenderer for Renderer {
    fn name(&self) -> &'static str {
        match self {
            Renderer::Cpu(e) => e.name(),
            Renderer::Gpu(g) => g.1.name(),
        }
    }

    /// Renders one frame (the GPU ignores `points` and `bvh`: it has its own on the device);
    /// on the GPU, [`Error::Gpu`] naming the frame when the device runs out of memory or is
    /// lost.
    fn render_frame(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<(RenderedFrame, RenderStats), Error> {
        match self {
            Renderer::Cpu(e) => Ok(e.render(points, bvh, input)),
            Renderer::Gpu(g) => {
                let (ctx, gpu) = &mut **g;
                gpu.render(ctx, input)
            }
        }
    }

    fn render_frames(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>, Error> {
        match self {
            Renderer::Cpu(e) => Ok(e.submit(points, bvh, input)),
            Renderer::Gpu(g) => Ok(vec![g.1.render(&g.0, input)?]),
        }
    }

    fn finish_frames(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>, Error> {
        match self {
            Renderer::Cpu(e) => Ok(e.drain(points, bvh)),
            Renderer::Gpu(_) => Ok(Vec::new()),
        }
    }
}
