//! `dynibl evaluate`: every method against a cached high-budget reference, at equal shadow rays
//! and at equal wall time, as a table, CSV, JSON and a PNG plot of error per frame.

use super::{CliError, parse_size};
use dynibl::Error;
use dynibl::estimator::ShadingPoints;
use dynibl::evaluation::{self, ALL_METHODS, Budget, Evaluation, MethodSpec, Row};
use dynibl::filter::{FilterConfig, FrameFilter};
use dynibl::frame::EnvFrame;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::exr_io::{ExrWriteOptions, read_exr, write_exr};
use dynibl::source::pattern::SequencePattern;
use dynibl::source::{self, SourceOptions};
use glam::Vec3;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Evaluate every method on a scene and an environment sequence.
///
/// A reference is rendered first — independent per-frame MIS at --reference-spp — and cached
/// under the output folder, keyed by scene, sequence, sizes, frame count and budget. Then each
/// method renders the sequence in frame order with --seeds seeds, at --spp shadow rays per
/// shading point per frame ("equal-rays"), and again with its --spp scaled so that its time per
/// frame matches MIS at --spp ("equal-time"). The table gives rays/pt/frame, ms/frame, RMSE,
/// relMSE, tRMSE (flicker) and the bias (mean signed error of the seed-averaged renders, with
/// its standard error); it is also written as CSV and JSON, with a PNG plot of RMSE per frame.
///
/// Sequences: sun-slow, sun-fast, cloud, lights (the synthetic sky), or hdri:FILE — an EXR or
/// .hdr image spinning at --spin degrees per second.
///
/// Example: dynibl evaluate --sequence sun-slow --frames 30 --size 256x256 -o out/eval
#[derive(Debug, clap::Args)]
pub struct EvaluateArgs {
    /// The scene.
    #[arg(long, default_value = "builtin:sphere-plane")]
    scene: String,
    /// The environment sequence: sun-slow, sun-fast, cloud, lights, or hdri:FILE.
    #[arg(long, default_value = "sun-slow")]
    sequence: String,
    /// Number of frames.
    #[arg(long, default_value_t = 30)]
    frames: usize,
    /// Image size.
    #[arg(long, value_parser = parse_size, default_value = "256x256")]
    size: (u32, u32),
    /// Size of synthetic environment frames.
    #[arg(long, value_parser = parse_size, default_value = "512x256")]
    env_size: (u32, u32),
    /// Spin of an hdri: sequence, degrees per second (at 30 frames per second).
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    spin: f64,
    /// Shadow rays per shading point per frame of the equal-rays comparison.
    #[arg(long, default_value_t = 8)]
    spp: u32,
    /// Shadow rays per shading point of the reference.
    #[arg(long, default_value_t = 512)]
    reference_spp: u32,
    /// Seeds per method.
    #[arg(long, default_value_t = 4)]
    seeds: u32,
    /// Methods, comma-separated (default: all).
    #[arg(long, value_delimiter = ',')]
    methods: Vec<String>,
    /// Skip the equal-time comparison.
    #[arg(long)]
    no_equal_time: bool,
    /// Output folder for the table, the plot and the cached reference.
    #[arg(short, long, default_value = "out/evaluate")]
    output: PathBuf,
}

fn sequence_frames(a: &EvaluateArgs) -> Result<Vec<EnvFrame>, CliError> {
    let mut frames = if let Some(path) = a.sequence.strip_prefix("hdri:") {
        if SequencePattern::looks_like_pattern(path) {
            return Err(Error::config(
                "sequence",
                "hdri: takes a single EXR or .hdr image, not a pattern",
            )
            .into());
        }
        let opts = SourceOptions {
            frame_count: a.frames,
            rotation_deg_per_s: a.spin,
            ..Default::default()
        };
        let mut src = source::open(path, &opts)?;
        let mut frames = Vec::with_capacity(a.frames);
        while let Some(f) = src.next_frame()? {
            frames.push(f);
        }
        frames
    } else {
        evaluation::named_sequence(&a.sequence, a.frames, a.env_size.0, a.env_size.1)?
    };
    // The same sanitising as `render`: non-finite and negative texels become 0, counted.
    let mut filter = FrameFilter::new(FilterConfig::default())?;
    for f in &mut frames {
        *f = filter
            .process(std::mem::replace(f, EnvFrame::constant(1, 1, Vec3::ZERO)))
            .0;
    }
    Ok(frames)
}

/// The cached reference's folder name: every parameter the reference depends on.
fn reference_key(a: &EvaluateArgs) -> String {
    let raw = format!(
        "{}_{}_{}x{}_{}x{}_f{}_r{}_s{}",
        a.scene,
        a.sequence,
        a.size.0,
        a.size.1,
        a.env_size.0,
        a.env_size.1,
        a.frames,
        a.reference_spp,
        a.spin
    );
    raw.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '-'
            }
        })
        .collect()
}

fn load_or_render_reference(
    a: &EvaluateArgs,
    eval_points: &ShadingPoints,
    scene: &Scene,
    frames: &[EnvFrame],
    distributions: &[dynibl::sampling::env::EnvDistribution],
) -> Result<Vec<Vec<Vec3>>, CliError> {
    let dir = a.output.join("reference").join(reference_key(a));
    let path = |k: usize| dir.join(format!("ref.{k:04}.exr"));
    if (0..frames.len()).all(|k| path(k).is_file()) {
        eprintln!("reference: cached in {}", dir.display());
        return (0..frames.len())
            .map(|k| {
                read_exr(path(k))
                    .map(EnvFrame::into_texels)
                    .map_err(CliError::from)
            })
            .collect();
    }
    eprintln!(
        "reference: MIS at {} spp, {} frames ...",
        a.reference_spp,
        frames.len()
    );
    let t = std::time::Instant::now();
    let reference = evaluation::render_reference(
        eval_points,
        scene.bvh(),
        frames,
        distributions,
        a.reference_spp,
    );
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    for (k, img) in reference.iter().enumerate() {
        let f = EnvFrame::new(k as i64, 0.0, a.size.0, a.size.1, img.clone());
        write_exr(path(k), &f, &ExrWriteOptions::default())?;
    }
    eprintln!(
        "reference: {:.1} s, cached in {}",
        t.elapsed().as_secs_f64(),
        dir.display()
    );
    Ok(reference)
}

pub fn run(a: EvaluateArgs) -> Result<(), CliError> {
    if a.spp == 0 || a.seeds == 0 || a.frames < 2 {
        return Err(Error::config(
            "evaluate",
            "--spp and --seeds must be at least 1, --frames at least 2",
        )
        .into());
    }
    let labels: Vec<String> = if a.methods.is_empty() {
        ALL_METHODS.iter().map(|s| s.to_string()).collect()
    } else {
        a.methods.clone()
    };
    let specs = labels
        .iter()
        .map(|l| MethodSpec::parse(l))
        .collect::<Result<Vec<_>, _>>()?;
    let scene = Scene::load(
        &a.scene,
        &LoadOptions {
            size: Some(a.size),
            ..Default::default()
        },
    )?;
    let points = ShadingPoints::build(&scene, 1);
    let frames = sequence_frames(&a)?;
    let distributions = evaluation::distributions(&frames);
    let reference = load_or_render_reference(&a, &points, &scene, &frames, &distributions)?;
    let eval = Evaluation {
        points: &points,
        bvh: scene.bvh(),
        frames: &frames,
        distributions,
        reference: &reference,
        seeds: a.seeds,
        base: dynibl::estimator::EstimatorConfig::default(),
    };

    let mut rows = Vec::new();
    for spec in &specs {
        let row = eval.run(spec, a.spp, Budget::EqualRays);
        eprintln!(
            "  {:<16} equal-rays  {:>8.1} ms/frame  RMSE {:.4e}",
            row.method, row.ms_per_frame, row.rmse
        );
        rows.push(row);
    }
    if !a.no_equal_time {
        // The time budget: MIS at the base spp (measured now if it was not among the methods).
        let mis_ms = match rows.iter().find(|r| r.method == "mis") {
            Some(r) => r.ms_per_frame,
            None => {
                eval.run(&MethodSpec::parse("mis")?, a.spp, Budget::EqualRays)
                    .ms_per_frame
            }
        };
        let equal_rays = rows.clone();
        for (spec, base) in specs.iter().zip(&equal_rays) {
            let spp = ((a.spp as f64 * mis_ms / base.ms_per_frame.max(1e-6)).round() as u32).max(1);
            let row = eval.run(spec, spp, Budget::EqualTime);
            eprintln!(
                "  {:<16} equal-time  {:>8.1} ms/frame  RMSE {:.4e}",
                row.method, row.ms_per_frame, row.rmse
            );
            rows.push(row);
        }
    }

    std::fs::create_dir_all(&a.output).map_err(|e| Error::io(&a.output, e))?;
    let stem = a.sequence.replace(['/', ':', '\\'], "-");
    let title = format!(
        "{} under {} ({} frames, {}x{}, {} seeds, reference MIS {} spp)",
        a.scene, a.sequence, a.frames, a.size.0, a.size.1, a.seeds, a.reference_spp
    );
    print_table(&title, &rows)?;
    write_csv(&a.output.join(format!("{stem}.csv")), &rows)?;
    let json = a.output.join(format!("{stem}.json"));
    let text = serde_json::to_string_pretty(&serde_json::json!({ "title": title, "rows": rows }))
        .map_err(|e| Error::invalid(&json, e.to_string()))?;
    dynibl::output::write_atomically(&json, |w| {
        w.write_all(text.as_bytes())
            .map_err(|e| Error::io(&json, e))
    })?;
    super::plot::error_per_frame(&a.output.join(format!("{stem}.png")), &title, &rows)?;
    eprintln!("wrote {}/{stem}.csv, .json and .png", a.output.display());
    Ok(())
}

fn print_table(title: &str, rows: &[Row]) -> Result<(), CliError> {
    let mut out = std::io::stdout().lock();
    writeln!(out, "{title}")?;
    writeln!(
        out,
        "{:<16} {:<10} {:>5} {:>9} {:>9} {:>11} {:>11} {:>11} {:>20}",
        "method",
        "budget",
        "spp",
        "rays/pt",
        "ms/frame",
        "RMSE",
        "relMSE",
        "tRMSE",
        "bias ± stderr"
    )?;
    for r in rows {
        let budget = r.budget.name();
        writeln!(
            out,
            "{:<16} {:<10} {:>5} {:>9.2} {:>9.1} {:>11.4e} {:>11.4e} {:>11.4e} {:>+10.2e} ± {:.1e}",
            r.method,
            budget,
            r.spp,
            r.rays_per_point,
            r.ms_per_frame,
            r.rmse,
            r.rel_mse,
            r.trmse,
            r.bias,
            r.bias_stderr
        )?;
    }
    Ok(())
}

fn write_csv(path: &Path, rows: &[Row]) -> Result<(), CliError> {
    let mut text = String::from(
        "method,budget,spp,rays_per_point,ms_per_frame,rmse,rel_mse,trmse,bias,bias_stderr\n",
    );
    for r in rows {
        let budget = r.budget.name();
        text += &format!(
            "{},{},{},{},{},{},{},{},{},{}\n",
            r.method,
            budget,
            r.spp,
            r.rays_per_point,
            r.ms_per_frame,
            r.rmse,
            r.rel_mse,
            r.trmse,
            r.bias,
            r.bias_stderr
        );
    }
    Ok(dynibl::output::write_atomically(path, |w| {
        w.write_all(text.as_bytes()).map_err(|e| Error::io(path, e))
    })?)
}
