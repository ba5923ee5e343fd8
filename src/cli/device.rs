//! `--device cpu|gpu|auto`: where the estimator runs, and the renderer that hides the
//! difference from the command's frame loop.

use dynibl::Error;
use dynibl::estimator::{
    self, Estimator, EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoints,
};
use dynibl::frame::{EnvFrame, RenderedFrame};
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

/// The device that `--env-cosine` (`env_cosine`) leaves: its tables are sampled on the CPU
/// only, so `auto` says so and renders there, and `gpu` is an error naming the flag.
///
/// # Errors
/// [`Error::Config`] for `--device gpu` with `--env-cosine`.
pub fn cosine_device(device: Device, env_cosine: bool) -> Result<Device, Error> {
    match device {
        _ if !env_cosine => Ok(device),
        Device::Cpu => Ok(Device::Cpu),
        Device::Auto => {
            eprintln!("--device auto: --env-cosine samples on the CPU; rendering there");
            Ok(Device::Cpu)
        }
        Device::Gpu => Err(Error::config(
            "--env-cosine",
            "its tables are sampled on the CPU only; use --device cpu (or auto)",
        )),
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
    Gpu(Box<GpuRenderer>),
}

/// The GPU estimator, its context, and the environments of the frames it has in flight (each
/// image shows its own frame's environment where no surface is).
pub struct GpuRenderer {
    ctx: GpuContext,
    estimator: GpuEstimator,
    in_flight: std::collections::VecDeque<EnvFrame>,
    /// A frame's failure, held back until the frames before it, still in flight when it
    /// failed, have been handed on.
    failed: Option<Error>,
}

impl GpuRenderer {
    /// Collects the oldest frame in flight.
    fn collect(&mut self) -> Result<Option<(RenderedFrame, RenderStats)>, Error> {
        let Some(env) = self.in_flight.pop_front() else {
            return Ok(None);
        };
        self.estimator.collect_frame(&self.ctx, &env)
    }

    /// Collects every frame in flight, in order.
    fn collect_all(&mut self) -> Result<Vec<(RenderedFrame, RenderStats)>, Error> {
        let mut done = Vec::new();
        while !self.in_flight.is_empty() {
            done.extend(self.collect()?);
        }
        Ok(done)
    }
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
        Ok(Renderer::Gpu(Box::new(GpuRenderer {
            ctx,
            estimator: gpu,
            in_flight: std::collections::VecDeque::new(),
            failed: None,
        })))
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
            Renderer::Gpu(g) => g.estimator.name(),
        }
    }

    /// Renders one frame (the GPU ignores `points` and `bvh`: it has its own on the device);
    /// on the GPU, [`Error::Gpu`] naming the frame when the device runs out of memory or is
    /// lost. Frames that [`Self::render_frames`] left in flight are read back and dropped.
    fn render_frame(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<(RenderedFrame, RenderStats), Error> {
        match self {
            Renderer::Cpu(e) => Ok(e.render(points, bvh, input)),
            Renderer::Gpu(g) => {
                if let Some(e) = g.failed.take() {
                    return Err(e);
                }
                g.collect_all()?;
                g.estimator.render(&g.ctx, input)
            }
        }
    }

    /// On the GPU, one frame in flight: frame `t` is submitted, then frame `t − 1` read back
    /// and returned, so that the device renders `t` while the host reads `t − 1` back, hands it
    /// on and writes frame `t + 1`'s tables. The images are those of [`Self::render_frame`],
    /// bit for bit, one frame later. When frame `t` fails, frame `t − 1` is still returned, and
    /// `t`'s error comes from the next call.
    fn render_frames(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
        input: &FrameInput<'_>,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>, Error> {
        match self {
            Renderer::Cpu(e) => Ok(e.submit(points, bvh, input)),
            Renderer::Gpu(g) => {
                if let Some(e) = g.failed.take() {
                    return Err(e);
                }
                if let Err(e) = g.estimator.dispatch(&g.ctx, input) {
                    // The frames before this one are rendered: hand them on first, and fail on
                    // the next call.
                    let done = g.collect_all()?;
                    if done.is_empty() {
                        return Err(e);
                    }
                    g.failed = Some(e);
                    return Ok(done);
                }
                // A clone shares the frame's texels: no copy while it is in flight.
                g.in_flight.push_back(input.env.clone());
                let mut done = Vec::new();
                while g.in_flight.len() > 1 {
                    done.extend(g.collect()?);
                }
                Ok(done)
            }
        }
    }

    fn finish_frames(
        &mut self,
        points: &ShadingPoints,
        bvh: &Bvh,
    ) -> Result<Vec<(RenderedFrame, RenderStats)>, Error> {
        match self {
            Renderer::Cpu(e) => Ok(e.drain(points, bvh)),
            Renderer::Gpu(g) => match g.failed.take() {
                Some(e) => Err(e),
                None => g.collect_all(),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
    use dynibl::scene::LoadOptions;
    use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};

    /// With one frame in flight, a frame that fails on the GPU (here: frame 2's tables use the
    /// alias sampler, which the GPU filter refuses) still lets frame 1, in flight when it
    /// failed, be handed on; frame 2's error, naming it, comes from the next call.
    #[test]
    fn a_failed_frame_hands_on_the_frame_before_it_then_fails() {
        let scene = Scene::load(
            "builtin:sphere-plane",
            &LoadOptions {
                size: Some((16, 16)),
                ..Default::default()
            },
        )
        .unwrap();
        let config = EstimatorConfig {
            spp: 4,
            ..EstimatorConfig::default()
        };
        let mut renderer =
            match Renderer::new(Device::Gpu, Method::ParticleFilter, config, &scene, 1) {
                Ok(r) => r,
                Err(e) if std::env::var("CI").is_ok_and(|v| v == "true") => {
                    panic!("CI=true but {e}: install Mesa's lavapipe (scripts/install-deps)")
                }
                Err(e) => return eprintln!("skipped: {e}"),
            };
        let points = ShadingPoints::build(&scene, 1);
        let sky = SyntheticSource::new(SyntheticConfig {
            width: 64,
            height: 32,
            frames: 4,
            ..Default::default()
        })
        .unwrap();
        let frames: Vec<EnvFrame> = (0..4).map(|t| sky.frame_at(t)).collect();
        let dists: Vec<EnvDistribution> = frames
            .iter()
            .enumerate()
            .map(|(t, f)| {
                let sampler = if t == 2 {
                    SamplerKind::Alias
                } else {
                    SamplerKind::BinarySearch
                };
                EnvDistribution::with_options(
                    f,
                    EnvDistributionOptions {
                        sampler,
                        compensated: false,
                        cosine: false,
                    },
                )
            })
            .collect();
        let mut step = |t: usize| {
            let input = FrameInput {
                env: &frames[t],
                distribution: &dists[t],
                position: t as u32,
            };
            renderer.render_frames(&points, scene.bvh(), &input)
        };
        let numbers = |done: Vec<(RenderedFrame, RenderStats)>| {
            done.iter().map(|(f, _)| f.number).collect::<Vec<_>>()
        };
        assert_eq!(numbers(step(0).unwrap()), Vec::<i64>::new());
        assert_eq!(numbers(step(1).unwrap()), vec![frames[0].number]);
        assert_eq!(numbers(step(2).unwrap()), vec![frames[1].number]);
        let err = step(3).unwrap_err().to_string();
        assert!(err.contains("binary-search sampler"), "{err}");
        assert!(
            err.contains(&format!("frame {}", frames[2].number)),
            "{err}"
        );
    }
}
