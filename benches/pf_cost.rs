//! What a frame of the estimators built on the unshadowed integral costs beside per-frame MIS,
//! at the sizes users run, and how that cost grows with the environment map's resolution.
//!
//! `builtin:sphere-plane` at 256×256 (1920×1080 with `DYNIBL_BENCH_FULL=1`) under two
//! environments, each at 1024×512 and upsampled to 4096×2048 (every texel repeated 4×4: the
//! same radiance function, a sun of 16× the texels): `city.exr` spinning at 10°/s and the
//! synthetic moving sun. For each method the time per frame of `Estimator::render`, which for
//! the filter and its baselines includes their per-frame tables (the shared directions, the
//! rest distribution, the map's change and its copy), over frames 1–6 after a first frame
//! (the filter's first frame is its BIR initialisation), the least over 3 runs; the
//! environment distribution every method samples is built before and timed apart. Printed:
//! ms/frame, its ratio to MIS at 8 spp in the same run, and each method's ratio of its 4096×2048
//! time to its 1024×512 time.
//!
//! Run with `cargo bench --bench pf_cost` (set `DYNIBL_BENCH_QUICK=1` for 128×128 and 2 runs).
//! `DYNIBL_BENCH_RUNS=N` sets the runs whose least is taken.
//! Arguments after `--` keep only the methods so named (`cargo bench --bench pf_cost -- pf`);
//! MIS at 8 spp always runs, as the ratios' base.

use dynibl::estimator::{self, EstimatorConfig, FrameInput, Method, ShadingPoints};
use dynibl::frame::EnvFrame;
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use std::time::Instant;

/// The methods and budgets compared: MIS at 8 spp first (the ratios' base).
const RUNS: [(Method, u32); 6] = [
    (Method::Mis, 8),
    (Method::ParticleFilter, 1),
    (Method::ParticleFilter, 4),
    (Method::PfFresh, 1),
    (Method::MisCv, 2),
    (Method::Ratio, 2),
];

/// Frames timed after the first.
const FRAMES: usize = 6;

fn city(frames: usize) -> Vec<EnvFrame> {
    let path = format!("{}/fixtures/hdri/city.exr", env!("CARGO_MANIFEST_DIR"));
    let mut source = dynibl::source::open(
        &path,
        &dynibl::source::SourceOptions {
            frame_count: frames,
            rotation_deg_per_s: 10.0,
            ..Default::default()
        },
    )
    .expect("fixture opens");
    let mut out = Vec::new();
    while let Some(mut f) = source.next_frame().expect("fixture frame") {
        dynibl::filter::sanitise(&mut f);
        out.push(f);
    }
    out
}

fn synthetic(frames: usize) -> Vec<EnvFrame> {
    let source = SyntheticSource::new(SyntheticConfig {
        width: 1024,
        height: 512,
        frames,
        sun_speed: 3.0,
        cloud_cover: 0.0,
        lights: false,
        ..SyntheticConfig::default()
    })
    .expect("synthetic sky");
    (0..frames as i64).map(|i| source.frame_at(i)).collect()
}

/// The least over `runs` of the mean ms per frame of `method` over frames `1..`.
fn time(
    method: Method,
    spp: u32,
    points: &ShadingPoints,
    scene: &Scene,
    frames: &[EnvFrame],
    dists: &[EnvDistribution],
    runs: usize,
) -> f64 {
    let mut best = f64::INFINITY;
    for run in 0..runs {
        let mut e = estimator::estimator(
            method,
            EstimatorConfig {
                spp,
                candidates: 8 * spp,
                seed: run as u32,
                ..EstimatorConfig::default()
            },
        );
        let mut seconds = 0.0;
        for (t, (env, distribution)) in frames.iter().zip(dists).enumerate() {
            let input = FrameInput {
                env,
                distribution,
                position: t as u32,
            };
            let start = Instant::now();
            std::hint::black_box(e.render(points, scene.bvh(), &input));
            if t > 0 {
                seconds += start.elapsed().as_secs_f64();
            }
        }
        best = best.min(1e3 * seconds / (frames.len() - 1) as f64);
    }
    best
}

fn main() {
    let benching = std::env::args().any(|a| a == "--bench");
    let quick = !benching || std::env::var_os("DYNIBL_BENCH_QUICK").is_some();
    let full = std::env::var_os("DYNIBL_BENCH_FULL").is_some();
    let only: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .collect();
    let runs_kept: Vec<(Method, u32)> = RUNS
        .iter()
        .enumerate()
        .filter(|&(i, (m, _))| i == 0 || only.is_empty() || only.iter().any(|o| o == m.name()))
        .map(|(_, &r)| r)
        .collect();
    let (size, runs) = match (quick, full) {
        (true, _) => ((128, 128), 2),
        (false, true) => ((1920, 1080), 3),
        (false, false) => ((256, 256), 3),
    };
    let runs = std::env::var("DYNIBL_BENCH_RUNS")
        .ok()
        .and_then(|r| r.parse::<usize>().ok())
        .filter(|&r| r > 0)
        .unwrap_or(runs);
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some(size),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    println!(
        "builtin:sphere-plane at {}x{}, frames 1-{FRAMES} after a first, least of {runs} runs; \
         ms/frame of Estimator::render (the methods' own per-frame tables included)",
        size.0, size.1
    );
    for (name, frames) in [
        ("city.exr 10°/s", city(FRAMES + 1)),
        ("synthetic sun", synthetic(FRAMES + 1)),
    ] {
        let mut by_map: Vec<Vec<f64>> = Vec::new();
        for k in [1u32, 4] {
            let frames: Vec<EnvFrame> = frames.iter().map(|f| f.upsampled(k)).collect();
            let start = Instant::now();
            let dists: Vec<EnvDistribution> = frames
                .iter()
                .map(|f| {
                    // The alias sampler `dynibl render` uses by default.
                    let options = EnvDistributionOptions {
                        sampler: SamplerKind::Alias,
                        ..EnvDistributionOptions::default()
                    };
                    EnvDistribution::with_options(f, options)
                })
                .collect();
            let prepare = 1e3 * start.elapsed().as_secs_f64() / frames.len() as f64;
            let (w, h) = (frames[0].width(), frames[0].height());
            println!("\n{name} at {w}x{h} (its distribution: {prepare:.1} ms/frame, apart)");
            println!(
                "{:<10} {:>4} {:>10} {:>8}",
                "method", "spp", "ms/frame", "× mis 8"
            );
            let times: Vec<f64> = runs_kept
                .iter()
                .map(|&(m, spp)| time(m, spp, &points, &scene, &frames, &dists, runs))
                .collect();
            for (&(m, spp), &t) in runs_kept.iter().zip(&times) {
                println!("{:<10} {spp:>4} {t:>10.1} {:>8.2}", m.name(), t / times[0]);
            }
            by_map.push(times);
        }
        println!("{name}: ms/frame at 4096x2048 over 1024x512");
        for (i, &(m, spp)) in runs_kept.iter().enumerate() {
            println!(
                "  {:<10} {spp:>4} {:>6.2}",
                m.name(),
                by_map[1][i] / by_map[0][i]
            );
        }
    }
}
