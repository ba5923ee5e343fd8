//! `dynibl evaluate`: every method against a cached high-budget reference, at equal shadow rays
//! and at equal wall time, as a table, CSV, JSON, a PNG plot of error per frame, and per method
//! the LDR-FLIP error map of one frame with the render and the reference as PNGs.

use super::args::{EnvSampler, EstimatorArgs};
use super::device::{self, Device};
use super::{CliError, parse_finite_f32, parse_frames, parse_size};
use dynibl::Error;
use dynibl::estimator::{EstimatorConfig, ShadingPoints};
use dynibl::evaluation::{
    self, ALL_METHODS, Budget, Clock, Evaluation, GpuRuns, Knob, MethodSpec, Reference, Row,
};
use dynibl::filter::{FilterConfig, FrameFilter};
use dynibl::frame::EnvFrame;
use dynibl::frame::RenderedFrame;
use dynibl::io::exr::{ExrWriteOptions, read_exr, write_exr};
use dynibl::metrics::{ShadowBin, flip};
use dynibl::output::tonemap::{DisplayTransform, ToneCurve};
use dynibl::sampling::env::SamplerKind;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::pattern::{FrameRange, SequencePattern};
use dynibl::source::{self, SourceOptions};
use glam::Vec3;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Evaluate every method on a scene and an environment sequence.
///
/// A reference is rendered first — independent per-frame MIS at --reference-spp, as two
/// halves of different seeds, and the first half again with visibility ignored (the
/// unshadowed reference) — and cached under the output folder, keyed by scene, sequence,
/// sizes, frames and budget and by a hash of the scene's and the environment frames' contents
/// (a replaced file gets a new reference). Then each method renders the sequence in frame
/// order with --seeds seeds, twice: with its budget adjusted until it traces as many shadow
/// rays per shading point and frame as MIS at --spp ("equal-rays"), and until its time per
/// frame (the least over the seeds) is within ±5% of MIS's ("equal-time"; the reservoir method
/// scales its candidates there). `mis-best` is MIS in its strongest per-frame configuration
/// (--sampler sobol, --env-cosine), on the CPU.
///
/// The table gives the budget, rays/pt/frame, ms/frame and its ratio to MIS, RMSE and tRMSE
/// (flicker) — noise-corrected: the reference's own noise, estimated from its two halves, is
/// removed from their mean squares; the CSV and JSON keep the raw values too — relMSE, the
/// bias (mean signed error of the seed-averaged renders, with its standard error), the share of
/// outlier pixels on the geometry (luminance below half or above twice the reference's) and the
/// 99th percentile of the relative luminance error, mean LDR-FLIP (the frames tonemapped as --png
/// writes them, with --exposure and --tonemap) and HDR-FLIP (linear frames), on every frame up
/// to 32 frames, else every ⌈frames/32⌉-th, and the RMSE and tRMSE ratios against mis and against
/// the best per-frame row of the budget (least RMSE among env, brdf, mis, mis-best, bir*). A
/// second table gives the relative bias by shadowing (umbra, penumbra, open, binned by the
/// reference's visibility fraction) with its standard error and the bin's share of the light.
/// All of it is also written as CSV and JSON, with a PNG plot of RMSE per frame, named after
/// the sequence (a file's stem and a short hash of the sequence as given, `env-1a2b3c4d.csv`),
/// and per method (its equal-time row, or equal-rays with --no-equal-time) the LDR-FLIP error
/// map of --error-map-frame in FLIP's magma colours, `STEM-METHOD-BUDGET-flip.png`, beside the
/// tonemapped render `STEM-METHOD-BUDGET-render.png` and `STEM-reference.png`.
///
/// Sequences: sun-slow, sun-fast, cloud, lights (the synthetic sky), hdri:FILE (an EXR or .hdr
/// image spinning at --spin degrees per second), or any environment `render` accepts (an EXR
/// sequence pattern, a video file, `synthetic`).
///
/// Example: dynibl evaluate --sequence sun-slow --frames 0-29 --size 128x128 -o out/eval
#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    /// The scene.
    #[arg(long, default_value = "builtin:sphere-plane")]
    scene: String,
    /// The environment sequence: sun-slow, sun-fast, cloud, lights, hdri:FILE, or any
    /// environment source `render` accepts.
    #[arg(long, default_value = "sun-slow")]
    sequence: String,
    /// Frames to evaluate (oiiotool syntax: `0-29`, `1-100x2`, `3,4,10-20`); at least 2.
    #[arg(long, value_parser = parse_frames, default_value = "0-29")]
    frames: FrameRange,
    /// Image size.
    #[arg(long, value_parser = parse_size, default_value = "256x256")]
    size: (u32, u32),
    /// Size of synthetic environment frames.
    #[arg(long, value_parser = parse_size, default_value = "512x256")]
    env_size: (u32, u32),
    /// Spin of an hdri: sequence or an animated image, degrees per second.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    spin: f64,
    /// Frames per second of the environment.
    #[arg(long, default_value_t = 30.0)]
    fps: f64,
    /// Shadow rays per shading point per frame of MIS, which sets both budgets.
    #[arg(long, default_value_t = 8)]
    spp: u32,
    /// Samples per shading point of the reference (its noise floors the tRMSE ratios).
    #[arg(long, default_value_t = 4096)]
    reference_spp: u32,
    /// Seeds per method (also the timed runs whose minimum is the time per frame).
    #[arg(long, default_value_t = 4)]
    seeds: u32,
    /// Methods, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Skip the equal-time comparison.
    #[arg(long)]
    no_equal_time: bool,
    /// The clock of equal time: `wall`, or `cpu` (the process's CPU time, steadier on a shared
    /// machine).
    #[arg(long, default_value_t = Clock::Wall)]
    clock: Clock,
    /// Output folder for the table, the plot, the error maps and the cached reference.
    #[arg(short, long, default_value = "out/evaluate")]
    output: PathBuf,
    /// Exposure in stops of the tonemapped frames LDR-FLIP compares (and of the PNGs), as
    /// `render --exposure`.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true, value_parser = parse_finite_f32)]
    exposure: f32,
    /// Tone curve of the tonemapped frames LDR-FLIP compares: aces, reinhard or clamp, as
    /// `render --tonemap`.
    #[arg(long, default_value = "aces")]
    tonemap: ToneCurve,
    /// The frame (a number of --frames) whose LDR-FLIP error map, render and reference are
    /// written as PNGs (default: the middle one).
    #[arg(long, value_name = "K")]
    error_map_frame: Option<i64>,
    /// Where the methods run: `cpu`, `gpu` (wgpu; env, brdf, mis, bir; an error without an
    /// adapter or for a method without a GPU kernel) or `auto` (the GPU when there is one, each
    /// method without a kernel on the CPU, saying so). The table's times are then the GPU's; the
    /// GPU samples the environment with the binary-search tables, the reference stays the CPU's.
    #[arg(long, value_enum, default_value_t = Device::Cpu)]
    device: Device,
    /// The CPU methods' environment sampler: `alias` or `binary` (binary search over CDFs, as
    /// the GPU samples; the same random numbers then give the GPU's samples). Both draw from
    /// the same distribution. Default: `binary` with --sampler sobol, else `alias`.
    #[arg(long, value_enum)]
    env_sampler: Option<EnvSampler>,
    #[command(flatten)]
    estimator: EstimatorArgs,
}

fn sequence_frames(a: &EvaluateArgs) -> Result<Vec<EnvFrame>, CliError> {
    let indices = a.frames.to_vec();
    let mut frames = if evaluation::named_sky(&a.sequence).is_some() {
        evaluation::named_sequence(&a.sequence, &indices, a.env_size.0, a.env_size.1)?
    } else {
        let spec = a.sequence.strip_prefix("hdri:").unwrap_or(&a.sequence);
        if a.sequence.starts_with("hdri:") && SequencePattern::looks_like_pattern(spec) {
            return Err(Error::config(
                "sequence",
                "hdri: takes a single EXR or .hdr image; give a pattern without `hdri:`",
            )
            .into());
        }
        let opts = SourceOptions {
            frames: Some(a.frames.clone()),
            frame_rate: a.fps,
            frame_count: indices.len(),
            size: a.env_size,
            rotation_deg_per_s: a.spin,
            ..Default::default()
        };
        let mut src = source::open(spec, &opts)?;
        let mut frames = Vec::with_capacity(indices.len());
        while let Some(f) = src.next_frame()? {
            frames.push(f);
        }
        frames
    };
    if frames.len() < 2 {
        return Err(Error::config(
            "--frames",
            format!(
                "{} gives {} frame(s) of {}; evaluate needs at least 2",
                a.frames.as_str(),
                frames.len(),
                a.sequence
            ),
        )
        .into());
    }
    // The same sanitising as `render`: non-finite and negative texels become 0, counted.
    let mut filter = FrameFilter::new(FilterConfig::default())?;
    for f in &mut frames {
        *f = filter
            .process(std::mem::replace(f, EnvFrame::constant(1, 1, Vec3::ZERO)))
            .0;
    }
    Ok(frames)
}

/// The cached reference's folder name: a readable summary of the parameters, then a hash of
/// everything the reference depends on, so that two different inputs never share a folder
/// (sanitising the summary loses information: `x-y/z.exr` and `x/y-z.exr` read alike) and a
/// replaced input never reuses a stale reference: the parameters as given, the scene's
/// geometry, materials, textures and camera, and every environment frame's texels as rendered
/// (the content of an `hdri:` file or of each file of a sequence, after loading).
fn reference_key(a: &EvaluateArgs, scene: &Scene, frames: &[EnvFrame]) -> String {
    // `halves`: the layout of the cache (two halves and the unshadowed reference per frame),
    // so that a cache of the single-image layout is never read as one.
    let raw = format!(
        "halves_{}_{}_{}x{}_{}x{}_f{}_r{}_s{}_fps{}",
        a.scene,
        a.sequence,
        a.size.0,
        a.size.1,
        a.env_size.0,
        a.env_size.1,
        a.frames.as_str(),
        a.reference_spp,
        a.spin,
        a.fps
    );
    let mut hash = blake3::Hasher::new();
    hash.update(raw.as_bytes());
    hash.update(&[0]);
    hash_scene(&mut hash, scene);
    for f in frames {
        hash.update(&f.number.to_le_bytes());
        hash.update(&f.width().to_le_bytes());
        hash.update(&f.height().to_le_bytes());
        hash.update(bytemuck::cast_slice(f.texels()));
    }
    let summary: String = sanitised(&raw).chars().take(96).collect();
    format!("{summary}-{}", &hash.finalize().to_hex()[..16])
}

/// Feeds everything of `scene` that the reference depends on into `hash`.
fn hash_scene(hash: &mut blake3::Hasher, scene: &Scene) {
    let mesh = scene.mesh();
    hash.update(bytemuck::cast_slice(mesh.positions()));
    hash.update(bytemuck::cast_slice(mesh.normals()));
    hash.update(bytemuck::cast_slice(mesh.uvs()));
    hash.update(bytemuck::cast_slice(mesh.material_ids()));
    // Debug output is exact for f32 (shortest round-trip form).
    hash.update(format!("{:?}", scene.materials()).as_bytes());
    for t in scene.textures() {
        hash.update(&t.width().to_le_bytes());
        hash.update(&t.height().to_le_bytes());
        hash.update(bytemuck::cast_slice(t.texels()));
    }
    let camera = scene.camera();
    hash.update(bytemuck::cast_slice(
        &camera.world_from_camera().to_cols_array(),
    ));
    hash.update(&camera.yfov().to_le_bytes());
    hash.update(&camera.width().to_le_bytes());
    hash.update(&camera.height().to_le_bytes());
}

/// `text` with every character but ASCII letters, digits and `._-` replaced by `-`.
fn sanitised(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '-'
            }
        })
        .collect()
}

/// The cached reference of `a`'s inputs, or a fresh one rendered and cached: per frame
/// `ref-a.NNNN.exr` and `ref-b.NNNN.exr` (the halves) and `unshadowed.NNNN.exr`.
fn load_or_render_reference(
    a: &EvaluateArgs,
    eval_points: &ShadingPoints,
    scene: &Scene,
    frames: &[EnvFrame],
    distributions: &[dynibl::sampling::env::EnvDistribution],
) -> Result<Reference, CliError> {
    let dir = a
        .output
        .join("reference")
        .join(reference_key(a, scene, frames));
    const PARTS: [&str; 3] = ["ref-a", "ref-b", "unshadowed"];
    let path = |part: &str, k: usize| dir.join(format!("{part}.{k:04}.exr"));
    let cached = (0..frames.len()).all(|k| PARTS.iter().all(|p| path(p, k).is_file()));
    if cached {
        eprintln!("reference: cached in {}", dir.display());
        let read = |part: &str| -> Result<Vec<Vec<Vec3>>, CliError> {
            (0..frames.len())
                .map(|k| {
                    read_exr(path(part, k))
                        .map(EnvFrame::into_texels)
                        .map_err(CliError::from)
                })
                .collect()
        };
        return Ok(Reference::from_halves(
            read(PARTS[0])?,
            read(PARTS[1])?,
            read(PARTS[2])?,
        )?);
    }
    let bar = super::progress::frames(
        Some(frames.len()),
        &format!(
            "reference: MIS at {} spp (two halves) and unshadowed",
            a.reference_spp
        ),
    );
    let t = std::time::Instant::now();
    let reference = evaluation::render_reference(
        eval_points,
        scene.bvh(),
        frames,
        distributions,
        a.reference_spp,
        |_| bar.inc(1),
    );
    bar.finish_and_clear();
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let parts = [
        reference.half_a(),
        reference.half_b(),
        reference.unshadowed(),
    ];
    for (part, images) in PARTS.iter().zip(parts) {
        for (k, img) in images.iter().enumerate() {
            let f = EnvFrame::new(k as i64, 0.0, a.size.0, a.size.1, img.clone());
            write_exr(path(part, k), &f, &ExrWriteOptions::default())?;
        }
    }
    eprintln!(
        "reference: {:.1} s, cached in {} (its own noise: RMSE {:.3e})",
        t.elapsed().as_secs_f64(),
        dir.display(),
        reference.noise_rmse()
    );
    Ok(reference)
}

/// The largest --spp: MIS at more rays per point and frame is a reference, not a budget.
const MAX_SPP: u32 = 1 << 16;
/// The largest --reference-spp.
const MAX_REFERENCE_SPP: u32 = 1 << 20;
/// The largest --seeds.
const MAX_SEEDS: u32 = 1024;

/// Checks the numeric flags, naming the flag at fault and its valid range.
fn validate(a: &EvaluateArgs) -> Result<(), CliError> {
    let count = |name: &'static str, value: u32, max: u32, what: &str| {
        if (1..=max).contains(&value) {
            Ok(())
        } else {
            Err(Error::config(
                name,
                format!("{value}: give from 1 to {max} {what}"),
            ))
        }
    };
    count("--spp", a.spp, MAX_SPP, "shadow rays per point and frame")?;
    count(
        "--reference-spp",
        a.reference_spp,
        MAX_REFERENCE_SPP,
        "samples per point for the reference",
    )?;
    count("--seeds", a.seeds, MAX_SEEDS, "seeds per method")?;
    if !(a.fps.is_finite() && a.fps > 0.0) {
        return Err(Error::config(
            "--fps",
            format!("{}: give a positive number of frames per second", a.fps),
        )
        .into());
    }
    if !a.spin.is_finite() {
        return Err(Error::config(
            "--spin",
            format!("{}: give a finite number of degrees per second", a.spin),
        )
        .into());
    }
    Ok(())
}

pub fn run(a: EvaluateArgs) -> Result<(), CliError> {
    validate(&a)?;
    a.estimator.validate()?;
    let labels: Vec<String> = if a.methods.is_empty() {
        ALL_METHODS.iter().map(|s| s.to_string()).collect()
    } else {
        a.methods.clone()
    };
    let specs = labels
        .iter()
        .map(|l| MethodSpec::parse(l))
        .collect::<Result<Vec<_>, _>>()?;
    // Every method's device is known before any work: `gpu` and a method without a kernel
    // fail here, `auto` says once per such method that it runs on the CPU.
    let mut any_on_gpu = false;
    let samples_tables = specs.iter().any(|s| {
        matches!(
            s.method,
            dynibl::estimator::Method::Env | dynibl::estimator::Method::Mis
        )
    });
    let device = device::cosine_device(a.device, a.estimator.env_cosine && samples_tables)?;
    for spec in &specs {
        any_on_gpu |= if spec.overrides.is_some() {
            own_options_on_cpu(device, spec.label)?
        } else {
            device::method_on_gpu(device, spec.method, "evaluating it")?
        };
    }
    let scene = Scene::load(
        &a.scene,
        &LoadOptions {
            size: Some(a.size),
            ..Default::default()
        },
    )?;
    let points = ShadingPoints::build(&scene, 1);
    let frames = sequence_frames(&a)?;
    // The reference samples with the alias tables whatever --env-sampler says, so that one
    // cached reference serves both.
    let distributions = evaluation::distributions(&frames, SamplerKind::Alias, false);
    // The adapter before the reference, so that a missing one fails at once.
    let ctx = if any_on_gpu {
        device::gpu_context(device, "evaluating")?
    } else {
        None
    };
    let error_map_frame = match a.error_map_frame {
        None => frames.len() / 2,
        Some(k) => frames.iter().position(|f| f.number == k).ok_or_else(|| {
            Error::config(
                "--error-map-frame",
                format!("{k} is not one of --frames {}", a.frames.as_str()),
            )
        })?,
    };
    let reference = load_or_render_reference(&a, &points, &scene, &frames, &distributions)?;
    let gpu = ctx.map(|ctx| GpuRuns::new(ctx, &scene, &points, &frames));
    if let Some(gpu) = &gpu {
        eprintln!("evaluating on {}", gpu.description());
    }
    let mut eval = Evaluation {
        points: &points,
        bvh: scene.bvh(),
        frames: &frames,
        distributions: match (
            a.env_sampler
                .unwrap_or_else(|| EnvSampler::suiting(a.estimator.sampler)),
            a.estimator.env_cosine,
        ) {
            (EnvSampler::Alias, false) => distributions,
            (sampler, cosine) => evaluation::distributions(&frames, sampler.kind(), cosine),
        },
        reference: &reference,
        seeds: a.seeds,
        base: a.estimator.apply(EstimatorConfig::default()),
        clock: a.clock,
        gpu,
        display: DisplayTransform {
            exposure: a.exposure,
            curve: a.tonemap,
        },
        flip_frames: evaluation::flip_frames(frames.len()),
        error_map_frame: Some(error_map_frame),
        extra_distributions: Vec::new(),
    };

    // The budgets: MIS at --spp sets the rays and the time per frame to match.
    let mis = MethodSpec::parse("mis")?;
    let mis_row = eval.run(
        &mis,
        mis.knob(Budget::EqualRays, a.spp, a.spp),
        Budget::EqualRays,
    )?;
    let (target_rays, target_ms) = (mis_row.rays_per_point, mis_row.ms_per_frame);
    eprintln!(
        "budget: MIS at {} spp, {target_rays:.2} rays/pt/frame, {target_ms:.1} ms/frame",
        a.spp
    );
    let bar = super::progress::frames(
        Some(specs.len() * if a.no_equal_time { 1 } else { 2 }),
        "methods",
    );
    let mut rows = Vec::new();
    for spec in &specs {
        let start = spec.knob(Budget::EqualRays, a.spp, a.spp);
        let row = if *spec == mis {
            mis_row.clone()
        } else {
            eval.calibrate(spec, Budget::EqualRays, start, a.spp, target_rays, |r| {
                r.rays_per_point
            })?
        };
        bar.inc(1);
        bar.println(format!(
            "  {:<16} equal-rays  spp {:>3}  {:>6.2} rays/pt  {:>8.1} ms/frame  RMSE {:.4e}",
            row.method, row.spp, row.rays_per_point, row.ms_per_frame, row.rmse
        ));
        rows.push(row);
    }
    if !a.no_equal_time {
        let equal_rays = rows.clone();
        for (spec, rays_row) in specs.iter().zip(&equal_rays) {
            // Start from the equal-rays budget scaled by the time it took.
            let scale = target_ms / rays_row.ms_per_frame.max(1e-9);
            let start = spec.equal_time_start(
                Knob {
                    spp: rays_row.spp,
                    candidates: rays_row.candidates,
                },
                scale,
            );
            let row = if *spec == mis {
                Row {
                    budget: Budget::EqualTime,
                    ..mis_row.clone()
                }
            } else {
                eval.calibrate(
                    spec,
                    Budget::EqualTime,
                    start,
                    rays_row.spp,
                    target_ms,
                    |r| r.ms_per_frame,
                )?
            };
            bar.inc(1);
            bar.println(format!(
                "  {:<16} equal-time  spp {:>3} M {:>3}  {:>8.1} ms/frame ({:.2}× MIS)  RMSE {:.4e}",
                row.method,
                row.spp,
                row.candidates,
                row.ms_per_frame,
                row.ms_per_frame / target_ms,
                row.rmse
            ));
            rows.push(row);
        }
    }
    bar.finish_and_clear();
    for r in &mut rows {
        r.time_ratio = r.ms_per_frame / target_ms;
    }
    evaluation::set_ratios(&mut rows, &mis_row);

    std::fs::create_dir_all(&a.output).map_err(|e| Error::io(&a.output, e))?;
    let stem = output_stem(&a.sequence);
    let title = format!(
        "{} under {} (frames {}, {}x{}, {} seeds, reference MIS {} spp)",
        a.scene,
        a.sequence,
        a.frames.as_str(),
        a.size.0,
        a.size.1,
        a.seeds,
        a.reference_spp
    );
    print_table(&title, &rows)?;
    write_csv(&a.output.join(format!("{stem}.csv")), &rows)?;
    let json = a.output.join(format!("{stem}.json"));
    let text = serde_json::to_string_pretty(&serde_json::json!({
        "title": title,
        "reference": {
            "spp": a.reference_spp,
            "noise_rmse": reference.noise_rmse(),
            "noise_trmse": reference.flicker_noise().sqrt(),
        },
        "flip": {
            "pixels_per_degree": flip::PIXELS_PER_DEGREE,
            "exposure": a.exposure,
            "frames": eval.flip_frames.iter().map(|&k| frames[k].number).collect::<Vec<_>>(),
        },
        "error_map_frame": frames[error_map_frame].number,
        "rows": rows,
    }))
    .map_err(|e| Error::invalid(&json, e.to_string()))?;
    dynibl::io::write_atomically(&json, |w| {
        w.write_all(text.as_bytes())
            .map_err(|e| Error::io(&json, e))
    })?;
    super::plot::error_per_frame(&a.output.join(format!("{stem}.png")), &title, &rows)?;
    write_error_maps(
        &a.output,
        &stem,
        &rows,
        &reference.images()[error_map_frame],
        &eval.display,
        a.size,
    )?;
    eprintln!(
        "wrote {}/{stem}.csv, .json and .png, and the error maps of frame {} ({stem}-*-flip.png)",
        a.output.display(),
        frames[error_map_frame].number
    );
    Ok(())
}

/// Whether a row with sampling options of its own (`mis-best`: the cosine tables, sampled on
/// the CPU only) runs on the GPU: never; `gpu` is an error naming it, `auto` says so.
///
/// # Errors
/// [`Error::Config`] under `--device gpu`.
fn own_options_on_cpu(device: Device, label: &str) -> Result<bool, Error> {
    match device {
        Device::Cpu => Ok(false),
        Device::Gpu => Err(Error::config(
            "--methods",
            format!(
                "{label} samples the cosine tables on the CPU only; use --device cpu or auto, or leave it out"
            ),
        )),
        Device::Auto => {
            eprintln!(
                "--device auto: {label} samples the cosine tables on the CPU; evaluating it there"
            );
            Ok(false)
        }
    }
}

/// Writes, per method, the LDR-FLIP map of its snapshot frame in magma colours and the
/// tonemapped render (the equal-time row's, or the equal-rays row's where there is none), and
/// the tonemapped reference `reference` of that frame.
fn write_error_maps(
    dir: &Path,
    stem: &str,
    rows: &[Row],
    reference: &[Vec3],
    display: &DisplayTransform,
    (width, height): (u32, u32),
) -> Result<(), CliError> {
    let png = |name: String, bytes: &[u8]| -> Result<(), CliError> {
        let path = dir.join(name);
        Ok(dynibl::io::write_atomically(&path, |w| {
            use image::ImageEncoder;
            image::codecs::png::PngEncoder::new(w)
                .write_image(bytes, width, height, image::ExtendedColorType::Rgb8)
                .map_err(|e| Error::invalid(&path, format!("cannot encode PNG: {e}")))
        })?)
    };
    let frame = |pixels: &[Vec3]| RenderedFrame {
        number: 0,
        time: 0.0,
        width,
        height,
        pixels: pixels.to_vec(),
    };
    let has_time = rows.iter().any(|r| r.budget == Budget::EqualTime);
    for r in rows {
        let wanted = if has_time {
            Budget::EqualTime
        } else {
            Budget::EqualRays
        };
        let Some(snap) = r.snapshot.as_ref().filter(|_| r.budget == wanted) else {
            continue;
        };
        let name = format!("{stem}-{}-{}", r.method, r.budget.name());
        png(
            format!("{name}-flip.png"),
            &flip::magma(&snap.flip, width, height),
        )?;
        let path = dir.join(format!("{name}-render.png"));
        dynibl::output::png::write_png(&path, &frame(&snap.pixels), display)?;
    }
    let path = dir.join(format!("{stem}-reference.png"));
    dynibl::output::png::write_png(&path, &frame(reference), display)?;
    Ok(())
}

/// The file stem of the outputs: a named sequence's name, else its file's stem without a
/// frame-number token (`env.%04d.exr` → `env`) and a short hash of the sequence as given, so
/// that two sequences whose stems read alike (`a/env.exr` and `b/env.exr`, `x y.exr` and
/// `x-y.exr`) never overwrite each other's outputs.
fn output_stem(sequence: &str) -> String {
    if evaluation::named_sky(sequence).is_some() {
        return sequence.to_string();
    }
    let spec = sequence.strip_prefix("hdri:").unwrap_or(sequence);
    let name = Path::new(spec)
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or(spec);
    let mut stem = String::new();
    let mut chars = name.chars().peekable();
    while let Some(c) = chars.next() {
        if c == '%' {
            // A printf frame token: %d, %4d, %04d.
            while chars.next_if(|d| d.is_ascii_digit()).is_some() {}
            chars.next_if_eq(&'d');
        } else if c != '#' {
            stem.push(if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '-'
            });
        }
    }
    let stem: String = stem
        .trim_matches(|c| "._-".contains(c))
        .chars()
        .take(64)
        .collect();
    let stem = if stem.is_empty() { "evaluate" } else { &stem };
    let hash = blake3::hash(sequence.as_bytes()).to_hex();
    format!("{stem}-{}", &hash[..8])
}

fn print_table(title: &str, rows: &[Row]) -> Result<(), CliError> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{title}")?;
    writeln!(
        out,
        "{:<16} {:<10} {:>5} {:>5} {:>9} {:>9} {:>7} {:>11} {:>11} {:>11} {:>20} {:>8} {:>8} {:>7} {:>7} {:>11} {:>11} {:<10}",
        "method",
        "budget",
        "spp",
        "M",
        "rays/pt",
        "ms/frame",
        "×time",
        "RMSE",
        "relMSE",
        "tRMSE",
        "bias ± stderr",
        "outliers",
        "p99 rel",
        "LDR-ꟻ",
        "HDR-ꟻ",
        "×mis R/t",
        "×best R/t",
        "best"
    )?;
    for r in rows {
        let budget = r.budget.name();
        let method = if r.biased {
            format!("{} (biased)", r.method)
        } else {
            r.method.clone()
        };
        writeln!(
            out,
            "{:<16} {:<10} {:>5} {:>5} {:>9.2} {:>9.1} {:>7.2} {:>11.4e} {:>11.4e} {:>11.4e} {:>+10.2e} ± {:.1e} {:>7.3}% {:>8.3} {:>7.4} {:>7.4} {:>5.2}/{:<5.2} {:>5.2}/{:<5.2} {:<10}",
            method,
            budget,
            r.spp,
            r.candidates,
            r.rays_per_point,
            r.ms_per_frame,
            r.time_ratio,
            r.rmse,
            r.rel_mse,
            r.trmse,
            r.bias,
            r.bias_stderr,
            100.0 * r.outlier_share,
            r.p99_rel_error,
            r.ldr_flip,
            r.hdr_flip,
            r.vs_mis.rmse,
            r.vs_mis.trmse,
            r.vs_best.rmse,
            r.vs_best.trmse,
            r.best
        )?;
    }
    writeln!(
        out,
        "(RMSE and tRMSE noise-corrected: the reference's own noise removed; R/t: their ratios)"
    )?;
    writeln!(
        out,
        "relative bias by shadowing (± stderr, the seeds' and the reference's; share of the reference's light)"
    )?;
    write!(out, "{:<16} {:<10}", "method", "budget")?;
    for b in ShadowBin::ALL {
        write!(out, " {:>29}", b.name())?;
    }
    writeln!(out)?;
    for r in rows {
        write!(out, "{:<16} {:<10}", r.method, r.budget.name())?;
        for b in ShadowBin::ALL {
            let x = r.shadow.get(b);
            if x.bias.is_finite() {
                write!(
                    out,
                    " {:>+9.2e} ± {:<7.1e} ({:>6.2}%)",
                    x.bias,
                    x.total_stderr(),
                    100.0 * x.light
                )?;
            } else {
                // No geometry pixel falls in the bin.
                write!(out, " {:>19} ({:>6.2}%)", "-", 100.0 * x.light)?;
            }
        }
        writeln!(out)?;
    }
    Ok(())
}

/// The CSV's columns after `bias_stderr`, in order (the first twelve are kept as they were, so
/// that scripts reading columns by position still find them).
const CSV_EXTRA: &str = "rmse_raw,trmse_raw,outlier_share,p99_rel_error,ldr_flip,hdr_flip,\
umbra_bias,umbra_bias_stderr,umbra_bias_reference_stderr,umbra_light,\
penumbra_bias,penumbra_bias_stderr,penumbra_bias_reference_stderr,penumbra_light,\
open_bias,open_bias_stderr,open_bias_reference_stderr,open_light,\
rmse_vs_mis,trmse_vs_mis,ldr_flip_vs_mis,hdr_flip_vs_mis,\
rmse_vs_best,trmse_vs_best,ldr_flip_vs_best,hdr_flip_vs_best,best,biased";

fn write_csv(path: &Path, rows: &[Row]) -> Result<(), CliError> {
    let mut text = String::from(
        "method,budget,spp,candidates,rays_per_point,ms_per_frame,time_ratio,rmse,rel_mse,trmse,bias,bias_stderr,",
    );
    text += CSV_EXTRA;
    text.push('\n');
    for r in rows {
        let budget = r.budget.name();
        text += &format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            r.method,
            budget,
            r.spp,
            r.candidates,
            r.rays_per_point,
            r.ms_per_frame,
            r.time_ratio,
            r.rmse,
            r.rel_mse,
            r.trmse,
            r.bias,
            r.bias_stderr
        );
        let mut extra = vec![
            r.rmse_raw,
            r.trmse_raw,
            r.outlier_share,
            r.p99_rel_error,
            r.ldr_flip,
            r.hdr_flip,
        ];
        for b in ShadowBin::ALL {
            let x = r.shadow.get(b);
            extra.extend([x.bias, x.stderr, x.reference_stderr, x.light]);
        }
        for q in [&r.vs_mis, &r.vs_best] {
            extra.extend([q.rmse, q.trmse, q.ldr_flip, q.hdr_flip]);
        }
        for v in extra {
            text += &format!(",{v}");
        }
        text += &format!(",{},{}\n", r.best, r.biased);
    }
    Ok(dynibl::io::write_atomically(path, |w| {
        w.write_all(text.as_bytes()).map_err(|e| Error::io(path, e))
    })?)
}
