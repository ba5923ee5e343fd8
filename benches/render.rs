//! Render throughput and equal-budget quality of the per-frame estimators.
//!
//! Part 1 — throughput on `builtin:sphere-plane` at 256×256 under a 1024×512 synthetic frame:
//! for each estimator, ms/frame, shadow rays/s and shading samples/s, and the ratio of its
//! shadow rays/s to the raw BVH any-hit throughput on the same kind of rays (environment-sampled
//! shadow rays from the same shading points), traced on the same threads in the same run.
//!
//! Part 2 — quality: every estimator at the same budget on a moving-sun synthetic sequence,
//! against a high-budget MIS reference rendered with independent seeds: RMSE and relMSE per
//! method, averaged over frames, and tRMSE.
//!
//! Run with `cargo bench --bench render` (set `DYNIBL_BENCH_QUICK=1` for a smaller run).

use dynibl::estimator::bir::CandidateSource;
use dynibl::estimator::{self, EstimatorConfig, FrameInput, Method, ShadingPoint, ShadingPoints};
use dynibl::metrics::{FlickerAccumulator, image_error};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::sampling::rng::SampleRng;
use dynibl::scene::{LoadOptions, Scene, ShadowRay};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use glam::Vec3;
use rayon::prelude::*;
use std::time::{Duration, Instant};

const METHODS: [Method; 6] = [
    Method::Env,
    Method::Brdf,
    Method::Mis,
    Method::Bir(CandidateSource::Both),
    Method::Bir(CandidateSource::Env),
    Method::Bir(CandidateSource::Brdf),
];

/// The sampler `dynibl render` uses by default.
const ALIAS: EnvDistributionOptions = EnvDistributionOptions {
    sampler: SamplerKind::Alias,
    compensated: false,
    cosine: false,
};

fn best_of<T>(runs: usize, mut f: impl FnMut() -> T) -> (Duration, T) {
    let mut best = Duration::MAX;
    let mut out = None;
    for _ in 0..runs {
        let t = Instant::now();
        let v = f();
        best = best.min(t.elapsed());
        out = Some(v);
    }
    (best, out.expect("at least one run"))
}

fn throughput(quick: bool) {
    let size = if quick { 128 } else { 256 };
    let spp = 8;
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((size, size)),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    let sky = SyntheticSource::new(SyntheticConfig {
        frames: 1,
        ..Default::default()
    })
    .expect("default sky");
    let env = sky.frame_at(0);
    let distribution = EnvDistribution::with_options(&env, ALIAS);
    let input = FrameInput {
        env: &env,
        distribution: &distribution,
        position: 0,
    };
    let bvh = scene.bvh();

    // The raw workload: the environment-sampled shadow rays of every surface point, in pixel
    // order, traced with nothing else around them.
    let rays: Vec<(Vec3, Vec3)> = points
        .points()
        .par_iter()
        .enumerate()
        .flat_map_iter(|(i, p)| {
            let ShadingPoint::Surface(s) = p else {
                return Vec::new();
            };
            (0..spp)
                .filter_map(|k| {
                    let d = distribution
                        .sample(SampleRng::new(0, 0, i as u32, k).next_vec2())
                        .direction;
                    (d.dot(s.geometric_normal) > 0.0).then_some((s.origin, d))
                })
                .collect()
        })
        .collect();
    let runs = if quick { 2 } else { 5 };
    let (raw_time, blocked) = best_of(runs, || {
        rays.par_chunks(256)
            .map(|c| {
                c.iter()
                    .filter(|(o, d)| bvh.occluded(*o, *d, f32::INFINITY))
                    .count()
            })
            .sum::<usize>()
    });
    let raw_rate = rays.len() as f64 / raw_time.as_secs_f64();
    let shadow_rays: Vec<ShadowRay> = rays
        .iter()
        .map(|&(origin, dir)| ShadowRay {
            origin,
            dir,
            t_max: f32::INFINITY,
        })
        .collect();
    let (many_time, blocked_many) = best_of(runs, || {
        shadow_rays
            .par_chunks(256)
            .map(|c| bvh.occluded_batch(c))
            .sum::<usize>()
    });
    assert_eq!(blocked_many, blocked, "batched and single rays disagree");
    println!(
        "throughput: builtin:sphere-plane {size}x{size}, {} surface points, {spp} spp, {} threads",
        points.surface_count(),
        rayon::current_num_threads()
    );
    println!(
        "  raw BVH any-hit: {} rays ({:.1} % blocked) in {:.1} ms = {:.2} M rays/s",
        rays.len(),
        100.0 * blocked as f64 / rays.len().max(1) as f64,
        raw_time.as_secs_f64() * 1e3,
        raw_rate / 1e6
    );
    println!(
        "  the same, {} at a time (Bvh::occluded_batch): {:.1} ms = {:.2} M rays/s",
        8,
        many_time.as_secs_f64() * 1e3,
        rays.len() as f64 / many_time.as_secs_f64() / 1e6
    );
    println!(
        "  {:<9} {:>10} {:>14} {:>16} {:>14}",
        "method", "ms/frame", "M rays/s", "M samples/s", "rays/s ÷ raw"
    );
    for method in METHODS {
        let mut est = estimator::estimator(
            method,
            EstimatorConfig {
                spp,
                candidates: 8 * spp,
                seed: 1,
                ..EstimatorConfig::default()
            },
        );
        let (t, (_, stats)) = best_of(runs, || est.render(&points, bvh, &input));
        let s = t.as_secs_f64();
        let rate = stats.shadow_rays as f64 / s;
        println!(
            "  {:<9} {:>10.1} {:>14.2} {:>16.2} {:>14.2}",
            method.name(),
            s * 1e3,
            rate / 1e6,
            stats.shading_samples as f64 / s / 1e6,
            rate / raw_rate
        );
    }
}

fn quality(quick: bool) {
    let (size, frames, spp, reference_spp) = if quick {
        (48, 4, 8, 256)
    } else {
        (96, 8, 8, 1024)
    };
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((size, size)),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    // A fast sun (20°/s) over a 30 fps sequence, clouds and lights on.
    let sky = SyntheticSource::new(SyntheticConfig {
        width: 512,
        height: 256,
        frames,
        sun_speed: 20.0,
        ..Default::default()
    })
    .expect("sky");
    let envs: Vec<_> = (0..frames as i64).map(|i| sky.frame_at(i)).collect();
    let dists: Vec<_> = envs
        .iter()
        .map(|e| EnvDistribution::with_options(e, ALIAS))
        .collect();
    let render_all = |method: Method, spp: u32, seed: u32| -> (Vec<Vec<Vec3>>, Duration) {
        let mut est = estimator::estimator(
            method,
            EstimatorConfig {
                spp,
                candidates: 8 * spp,
                seed,
                ..EstimatorConfig::default()
            },
        );
        let t = Instant::now();
        let images = (0..frames)
            .map(|k| {
                let input = FrameInput {
                    env: &envs[k],
                    distribution: &dists[k],
                    position: k as u32,
                };
                est.render(&points, scene.bvh(), &input).0.pixels
            })
            .collect();
        (images, t.elapsed())
    };
    let (reference, ref_time) = render_all(Method::Mis, reference_spp, 0xdead_beef);
    println!(
        "quality: builtin:sphere-plane {size}x{size}, {frames} frames of a 20°/s synthetic sun at 512x256, \
         {spp} spp; reference MIS at {reference_spp} spp ({:.1} s)",
        ref_time.as_secs_f64()
    );
    println!(
        "  {:<9} {:>10} {:>12} {:>12} {:>12}",
        "method", "ms/frame", "RMSE", "relMSE", "tRMSE"
    );
    for method in METHODS {
        let (images, t) = render_all(method, spp, 7);
        let mut flicker = FlickerAccumulator::default();
        let (mut mse, mut rel) = (0.0, 0.0);
        for (img, r) in images.iter().zip(&reference) {
            let e = image_error(img, r);
            mse += e.mse;
            rel += e.rel_mse;
            flicker.push(img, r);
        }
        let n = frames as f64;
        println!(
            "  {:<9} {:>10.1} {:>12.4e} {:>12.4e} {:>12.4e}",
            method.name(),
            t.as_secs_f64() * 1e3 / n,
            (mse / n).sqrt(),
            rel / n,
            flicker.trmse().unwrap_or(0.0)
        );
    }
}

fn main() {
    // `cargo bench` passes `--bench`; `cargo test --benches` runs this binary in test mode
    // with no such flag, where a quick pass is enough to prove it works.
    let benching = std::env::args().any(|a| a == "--bench");
    let quick = !benching || std::env::var_os("DYNIBL_BENCH_QUICK").is_some();
    throughput(quick);
    quality(quick);
}
