//! `dynibl render`: renders a scene under an environment stream, frame by frame.

use super::args::{EnvArgs, EstimatorArgs};
use super::device::{Device, Renderer};
use super::limits::{self, MAX_CANDIDATES, MAX_PIXEL_SAMPLES, MAX_SPP, RenderMemory};
use super::outputs::{self, Output};
use super::signals::Interrupt;
use super::{CliError, parse_finite_f32, parse_image_size, progress, u32_in};
use dynibl::Error;
use dynibl::estimator::{EstimatorConfig, FrameInput, Method, RenderStats, ShadingPoints};
use dynibl::frame::{EnvFrame, Frame};
use dynibl::output::png::write_png;
use dynibl::output::tonemap::{DisplayTransform, ToneCurve};
use dynibl::pipeline::{EnvPreparer, Prepare, StopOnFlag};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::EnvSource;
use dynibl::source::exr_io::{Compression, ExrWriteOptions, Precision, write_exr};
use dynibl::source::pattern::SequencePattern;
use std::time::{Duration, Instant};

/// Render a scene lit by an environment stream.
///
/// Every shading point gets --spp light samples (shadow rays) per frame from the chosen
/// estimator: `env` samples the environment's luminance, `brdf` the BRDF, `mis` both with the
/// balance heuristic, `bir` resamples --spp of --candidates candidates drawn from both
/// (`bir-env`, `bir-brdf`: from one). Frames are written as EXR (linear radiance, with the
/// method, budget and seed as header attributes) and optionally as tonemapped PNG.
///
/// Example: dynibl render --scene builtin:sphere-plane --env synthetic --method mis --spp 8
///          -o 'out/render.%04d.exr' --png 'out/render.%04d.png'
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// The scene: `builtin:sphere-plane`, `builtin:furnace-sphere`, `builtin:roughness-row`, or a
    /// .gltf/.glb file.
    #[arg(long, default_value = "builtin:sphere-plane")]
    scene: String,
    /// Estimator: env, brdf, mis, bir, bir-env, bir-brdf, pf (particle filter), restir,
    /// restir-unbiased.
    #[arg(long, default_value = "mis")]
    method: Method,
    /// Light samples (shadow rays) per shading point per frame (1 to 65536).
    #[arg(long, default_value_t = 4, value_parser = u32_in(1, MAX_SPP))]
    spp: u32,
    /// Candidates per shading point for `bir` (default: 8 × --spp; 1 to 2²⁰).
    #[arg(long, value_parser = u32_in(1, MAX_CANDIDATES))]
    candidates: Option<u32>,
    /// Seed of every random number.
    #[arg(long, default_value_t = 0)]
    seed: u32,
    /// Image size WIDTHxHEIGHT (default: the scene camera's aspect ratio, 256 wide): each side
    /// at most 32768, at most 2²⁶ pixels (e.g. 8192x8192). A run that needs more memory than
    /// the system grants stops before rendering.
    #[arg(long, value_parser = parse_image_size)]
    size: Option<(u32, u32)>,
    /// Fixed shading points per pixel (stratified; 1 = the pixel centre; at most 256, and at
    /// most 2²⁶ shading points in all).
    #[arg(long, default_value_t = 1, value_parser = u32_in(1, MAX_PIXEL_SAMPLES))]
    pixel_samples: u32,
    /// Output EXR sequence pattern.
    #[arg(short, long, value_name = "PATTERN")]
    output: Option<String>,
    /// Tonemapped PNG sequence pattern.
    #[arg(long, value_name = "PATTERN")]
    png: Option<String>,
    /// Exposure of the PNGs in stops.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_finite_f32)]
    exposure: f32,
    /// Tone curve of the PNGs: aces, reinhard or clamp.
    #[arg(long, default_value = "aces")]
    tonemap: ToneCurve,
    /// EXR compression: none, rle, zip, zips, piz, pxr24, b44, b44a, dwaa, dwab.
    #[arg(long, default_value = "zip")]
    compression: Compression,
    /// Write 16-bit half-float EXRs.
    #[arg(long)]
    half: bool,
    /// Environment sampler: `alias` (O(1) per sample) or `binary` (binary search over CDFs).
    /// Both draw from the same distribution.
    #[arg(long, value_enum, default_value_t = EnvSampler::Alias)]
    env_sampler: EnvSampler,
    /// Where the estimator runs: `cpu`, `gpu` (wgpu; env, brdf, mis, bir; an error without an
    /// adapter) or `auto` (the GPU when there is one, else the CPU). The GPU samples the
    /// environment with the binary-search tables whatever --env-sampler says.
    #[arg(long, value_enum, default_value_t = Device::Cpu)]
    device: Device,
    #[command(flatten)]
    estimator: EstimatorArgs,
    #[command(flatten)]
    env: EnvArgs,
}

/// The environment sampler, as the command line names it.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum EnvSampler {
    Alias,
    Binary,
}

pub fn run(a: RenderArgs) -> Result<(), CliError> {
    if a.output.is_none() && a.png.is_none() {
        return Err(Error::config("output", "give -o PATTERN (EXR) and/or --png PATTERN").into());
    }
    let exr_pattern = a
        .output
        .as_deref()
        .map(SequencePattern::parse)
        .transpose()?;
    let png_pattern = a.png.as_deref().map(SequencePattern::parse).transpose()?;
    a.estimator.validate()?;
    a.env.check_no_repeats()?;
    let config = a.estimator.apply(EstimatorConfig {
        spp: a.spp,
        candidates: a.candidates.unwrap_or(8 * a.spp).max(1),
        seed: a.seed,
        ..EstimatorConfig::default()
    });
    let interrupt = Interrupt::install();

    let t0 = Instant::now();
    let scene = Scene::load(
        &a.scene,
        &LoadOptions {
            size: a.size,
            ..Default::default()
        },
    )?;
    let size = (scene.camera().width(), scene.camera().height());
    limits::check_render_size(size, a.pixel_samples)?;
    let source = a.env.open()?;
    let mut outputs = Vec::new();
    outputs.extend(exr_pattern.iter().map(|p| Output::sequence("-o", p)));
    outputs.extend(png_pattern.iter().map(|p| Output::sequence("--png", p)));
    let mut inputs = a.env.input_files();
    inputs.extend(scene_file(&a.scene));
    let _locks = outputs::prepare(&outputs, &inputs, a.env.planned_frames().as_deref())?;
    let memory = RenderMemory {
        size,
        pixel_samples: a.pixel_samples,
        spp: a.spp,
        method: a.method,
        env_texels: source.size().map(|(w, h)| u64::from(w) * u64::from(h)),
        frames_in_flight: 1,
    };
    limits::ensure_memory(
        &format!(
            "a {}x{} render with {} shading points",
            size.0,
            size.1,
            memory.points()
        ),
        memory.bytes(),
    )?;
    let points = ShadingPoints::build(&scene, a.pixel_samples);
    tracing::info!(
        "scene {}: {}x{}, {} triangles, {} surface points, ready in {:.2?}",
        a.scene,
        points.width(),
        points.height(),
        scene.mesh().len(),
        points.surface_count(),
        t0.elapsed()
    );
    let mut source = StopOnFlag::new(source, interrupt.flag());
    let mut estimator = Renderer::new(a.device, a.method, config, &scene, a.pixel_samples)?;
    let exr_options = ExrWriteOptions {
        compression: a.compression,
        precision: if a.half {
            Precision::Half
        } else {
            Precision::Float
        },
        attributes: vec![
            ("dynibl.method".into(), estimator.name().into()),
            ("dynibl.spp".into(), a.spp.to_string()),
            ("dynibl.candidates".into(), config.candidates.to_string()),
            ("dynibl.pixelSamples".into(), points.per_pixel().to_string()),
            ("dynibl.seed".into(), a.seed.to_string()),
            ("dynibl.scene".into(), a.scene.clone()),
            ("dynibl.environment".into(), source.describe()),
        ],
    };
    let display = DisplayTransform {
        exposure: a.exposure,
        curve: a.tonemap,
    };

    let bar = progress::frames(source.len_hint(), "render");
    let mut totals = RenderStats::default();
    let mut render_time = Duration::ZERO;
    let mut sequence_index = 0u32;
    let sampler = match a.env_sampler {
        _ if estimator.is_gpu() => SamplerKind::BinarySearch,
        EnvSampler::Alias => SamplerKind::Alias,
        EnvSampler::Binary => SamplerKind::BinarySearch,
    };
    // The same preparation as the pipeline's filter stage: sanitise, smooth, rotate, and
    // rebuild the sampling distribution in the buffers of the previous frame's.
    let mut preparer = EnvPreparer::new(
        a.env.filter(),
        a.env.env_rotation,
        EnvDistributionOptions {
            sampler,
            ..Default::default()
        },
    )?;
    let invalid = preparer.invalid_texels();
    let mut spare: Option<EnvDistribution> = None;
    let rendered = (|| -> Result<(), Error> {
        while let Some(frame) = source.next_frame()? {
            let (env, distribution) = preparer.prepare(frame, spare.take())?;
            let input = FrameInput {
                env: &env,
                distribution: &distribution,
                sequence_index,
            };
            let start = Instant::now();
            let (image, stats) = estimator.render(&points, scene.bvh(), &input)?;
            render_time += start.elapsed();
            totals += stats;
            if let Some(p) = &exr_pattern {
                write_exr(p.path(image.index), &as_env_frame(&image), &exr_options)
                    .map_err(|e| e.in_frame(image.index))?;
            }
            if let Some(p) = &png_pattern {
                write_png(&p.path(image.index), &image, &display)
                    .map_err(|e| e.in_frame(image.index))?;
            }
            spare = Some(distribution);
            sequence_index += 1;
            bar.inc(1);
        }
        Ok(())
    })();
    bar.finish_and_clear();
    if let Some(summary) = invalid.summary() {
        tracing::warn!("{summary}");
    }
    rendered?;
    if let Some(signal) = interrupt.received() {
        return Err(CliError::Interrupted {
            signal,
            frames: u64::from(sequence_index),
        });
    }
    let frames = sequence_index.max(1) as f64;
    let secs = render_time.as_secs_f64().max(1e-9);
    eprintln!(
        "{} frames with {} at {} spp: {:.1} ms/frame rendering, {:.2} M shadow rays/s, {:.2} M shading samples/s, {:.2?} in all",
        sequence_index,
        estimator.name(),
        a.spp,
        1e3 * secs / frames,
        totals.shadow_rays as f64 / secs / 1e6,
        totals.shading_samples as f64 / secs / 1e6,
        t0.elapsed()
    );
    Ok(())
}

/// The scene's file, when the scene is one (an input no output may overwrite).
pub(crate) fn scene_file(scene: &str) -> Option<std::path::PathBuf> {
    (!scene.starts_with("builtin:")).then(|| std::path::PathBuf::from(scene))
}

/// A rendered frame in the layout the EXR writer takes.
fn as_env_frame(image: &Frame) -> EnvFrame {
    EnvFrame::new(
        image.index,
        image.time,
        image.width,
        image.height,
        image.pixels.clone(),
    )
}
