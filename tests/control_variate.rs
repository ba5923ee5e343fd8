//! Tests of the per-frame estimators on the particle filter's unshadowed integral — `mis-cv`
//! (difference) and `ratio` (Heitz et al. 2018) — and of `pf-fresh`, the filter with its
//! particles drawn afresh every frame.
//!
//! * Where nothing is blocked (a lone convex sphere) both estimators are the normaliser's
//!   unshadowed integral alone, bit for bit the same image, and under a constant environment
//!   their mean over seeds is the sphere's albedo (a white furnace).
//! * `mis-cv` is unbiased on real HDRIs, spinning and with the sun switched on, by the bias
//!   harness of `tests/pf_bias.rs` (it states the smallest bias it detects).
//! * `ratio` is consistent: the error of its mean over seeds (bias and what noise is left)
//!   shrinks as its samples grow; it is never negative.
//! * `pf-fresh`'s frame `t` is the filter's first frame rendered at position `t`, bit for bit,
//!   when the normaliser carries nothing from frame to frame.

mod common;

use common::bias::{check_bias, input, switching};
use common::spinning_hdri as spinning;
use dynibl::estimator::particle_filter::{NormaliserOptions, PfOptions};
use dynibl::estimator::{self, EstimatorConfig, Method, ShadingPoint, ShadingPoints};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::EnvDistribution;
use dynibl::scene::{LoadOptions, Scene};
use glam::Vec3;
use rayon::prelude::*;

fn load(scene: &str, size: u32) -> (Scene, ShadingPoints) {
    let scene = Scene::load(
        scene,
        &LoadOptions {
            size: Some((size, size)),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    (scene, points)
}

fn render_sequence(
    method: Method,
    config: EstimatorConfig,
    scene: &Scene,
    points: &ShadingPoints,
    frames: &[EnvFrame],
    first_position: u32,
) -> Vec<Vec<Vec3>> {
    let dists: Vec<EnvDistribution> = frames.iter().map(common::bias::distribution).collect();
    let mut e = estimator::estimator(method, config);
    frames
        .iter()
        .zip(&dists)
        .enumerate()
        .map(|(t, (env, dist))| {
            e.render(
                points,
                scene.bvh(),
                &input(env, dist, first_position + t as u32),
            )
            .0
            .pixels
        })
        .collect()
}

/// The indices of the surface (geometry) points.
fn surface_points(points: &ShadingPoints) -> Vec<usize> {
    points
        .points()
        .iter()
        .enumerate()
        .filter(|(_, p)| matches!(p, ShadingPoint::Surface(_)))
        .map(|(i, _)| i)
        .collect()
}

fn bits(image: &[Vec3]) -> Vec<[u32; 3]> {
    image
        .iter()
        .map(|v| v.to_array().map(f32::to_bits))
        .collect()
}

#[test]
fn where_nothing_is_blocked_both_are_the_unshadowed_integral_and_the_furnace_holds() {
    let (scene, points) = load("builtin:furnace-sphere", 32);
    let frames = vec![EnvFrame::constant(64, 32, Vec3::ONE); 2];
    let surface = surface_points(&points);
    assert!(surface.len() > 200, "the sphere covers the image");
    let seeds = 16u32;
    let means: Vec<f64> = (0..seeds)
        .into_par_iter()
        .map(|seed| {
            let config = EstimatorConfig {
                spp: 4,
                seed,
                ..EstimatorConfig::default()
            };
            let cv = render_sequence(Method::MisCv, config, &scene, &points, &frames, 0);
            let ratio = render_sequence(Method::Ratio, config, &scene, &points, &frames, 0);
            for t in 0..frames.len() {
                assert_eq!(
                    bits(&cv[t]),
                    bits(&ratio[t]),
                    "seed {seed} frame {t}: nothing is blocked, so both are the same integral"
                );
            }
            surface
                .iter()
                .map(|&i| luminance(cv[1][i]) as f64)
                .sum::<f64>()
                / surface.len() as f64
        })
        .collect();
    let n = means.len() as f64;
    let mean = means.iter().sum::<f64>() / n;
    let se = (means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt();
    eprintln!("furnace: mean {mean:.5} ± {se:.5} (albedo 1)");
    // Each seed's lattice is one randomly shifted rank-1 lattice: its mean over the sphere is
    // unbiased, and 4 standard errors (or 0.2%) is what the test allows.
    assert!(
        (mean - 1.0).abs() <= (4.0 * se).max(0.002),
        "white furnace: {mean} ± {se}, expected 1"
    );
}

#[test]
fn mis_cv_is_unbiased_on_a_real_hdri_spinning() {
    let frames = spinning("sunset.exr", 10.0, 12);
    check_bias(
        "mis-cv, sunset 10°/s",
        &frames,
        &[0, 5, 11],
        Method::MisCv,
        |c| c,
    );
}

#[test]
fn mis_cv_is_unbiased_with_the_bright_texels_apart_as_the_sun_switches_on() {
    // city.exr's sun holds 23% of the mass: from frame 15 on it is taken apart, with its own
    // rays, and the fresh samples cover the rest of the map.
    let frames = switching("city.exr", 0.01, 1.0);
    check_bias(
        "mis-cv, city, sun on at 15",
        &frames[..18],
        &[14, 15, 17],
        Method::MisCv,
        |c| c,
    );
}

#[test]
fn ratio_is_never_negative_and_the_error_of_its_mean_falls_as_samples_grow() {
    let (scene, points) = load("builtin:sphere-plane", 32);
    let frames = spinning("sunset.exr", 10.0, 2);
    let config = |spp, seed| EstimatorConfig {
        spp,
        seed,
        ..EstimatorConfig::default()
    };
    // The visible share of the samples' light is in [0, 1], so the estimate is never
    // negative (mis-cv's difference can be).
    for v in render_sequence(Method::Ratio, config(2, 1), &scene, &points, &frames, 0)
        .iter()
        .flatten()
    {
        assert!(v.min_element() >= 0.0, "ratio is never negative: {v}");
    }
    // Consistency: the seed-averaged relative error over the geometry falls with the samples
    // against a high-budget MIS reference.
    let reference = render_sequence(Method::Mis, config(2048, 77), &scene, &points, &frames, 0);
    let geometry = surface_points(&points);
    let rel_bias = |spp: u32| {
        let seeds = 24u32;
        let mut mean = vec![Vec3::ZERO; points.points().len()];
        let images: Vec<Vec<Vec<Vec3>>> = (0..seeds)
            .into_par_iter()
            .map(|s| {
                render_sequence(
                    Method::Ratio,
                    config(spp, 100 + s),
                    &scene,
                    &points,
                    &frames,
                    0,
                )
            })
            .collect();
        for img in &images {
            for (m, v) in mean.iter_mut().zip(&img[1]) {
                *m += *v / seeds as f32;
            }
        }
        // The mean absolute per-pixel bias relative to the reference's mean.
        let r_mean: f64 = geometry
            .iter()
            .map(|&i| luminance(reference[1][i]) as f64)
            .sum::<f64>();
        geometry
            .iter()
            .map(|&i| (luminance(mean[i]) as f64 - luminance(reference[1][i]) as f64).abs())
            .sum::<f64>()
            / r_mean
    };
    let (coarse, fine) = (rel_bias(2), rel_bias(32));
    eprintln!("ratio: mean |error| of the seed mean {coarse:.4} at 2 spp, {fine:.4} at 32 spp");
    assert!(
        fine < 0.7 * coarse,
        "ratio's error of the mean falls with its samples: {coarse} at 2 spp, {fine} at 32"
    );
}

#[test]
fn pf_fresh_frames_are_the_filters_first_frames_at_their_positions() {
    let (scene, points) = load("builtin:sphere-plane", 24);
    let frames = spinning("city.exr", 30.0, 4);
    // Memory 0: the normaliser's residual takes common random numbers and carries nothing, so
    // the filter's first frame at a position is a function of that frame alone.
    let config = EstimatorConfig {
        spp: 4,
        candidates: 32,
        seed: 3,
        pf: PfOptions {
            normaliser: NormaliserOptions {
                memory: 0.0,
                ..NormaliserOptions::default()
            },
            ..PfOptions::default()
        },
        ..EstimatorConfig::default()
    };
    let fresh = render_sequence(Method::PfFresh, config, &scene, &points, &frames, 0);
    for (t, image) in fresh.iter().enumerate() {
        let first = render_sequence(
            Method::ParticleFilter,
            config,
            &scene,
            &points,
            &frames[t..t + 1],
            t as u32,
        );
        assert_eq!(
            bits(image),
            bits(&first[0]),
            "frame {t}: pf-fresh is the filter started afresh at every frame"
        );
    }
    // And the filter proper does carry its particles: from frame 1 on its images differ.
    let carried = render_sequence(Method::ParticleFilter, config, &scene, &points, &frames, 0);
    assert_eq!(bits(&carried[0]), bits(&fresh[0]));
    assert_ne!(bits(&carried[2]), bits(&fresh[2]));
}
