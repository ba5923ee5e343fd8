//! Bias of the particle filter (`--method pf`) on real HDR environments, measured against a
//! high-budget per-frame MIS reference over the built-in sphere-plane scene (a glossy
//! dielectric sphere on a Lambertian plane, so both parts of the normaliser are exercised, and
//! the sphere's shadow so that the visible fraction matters).
//!
//! Environments: the CC0 HDRIs in `fixtures/hdri` (1024×512, suns up to ~3·10⁴), spinning about
//! +Y, and with the sun switched off or on in the middle of the sequence.
//!
//! ## What is measured and the power of the test
//! Per checked frame and region (plane pixels, sphere pixels): the relative bias
//! `b = mean_seeds(region mean of the filter) / region mean of the reference − 1`, with its
//! standard error `se` from the spread of the per-seed region means, plus the reference's own
//! noise. The test fails when `|b| > 0.5% + z·se` with `z` Šidák-corrected over every check (family
//! level 0.001), and it first asserts that `0.5% + z·se < 1%`: a 1% bias cannot pass, and each
//! run states `se` (about 0.05–0.15% with the sizes below: 32 seeds × ~1,500 points × 16
//! particles). The filter before this design measured +1.3% at frame 1 and +2.8–3.1% from frame
//! 5 on in this setting.

mod common;

use dynibl::estimator::{self, EstimatorConfig, FrameInput, Method, ShadingPoint, ShadingPoints};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use glam::Vec3;
use rayon::prelude::*;
use statrs::distribution::{ContinuousCDF, Normal};

/// Particles per point, seeds, and the reference's samples per point.
const SPP: u32 = 16;
const SEEDS: u32 = 32;
const REFERENCE_SPP: u32 = 4096;
/// The bias the filter is allowed, relative.
const ALLOWED: f64 = 0.005;
/// The bias the test must be able to detect, relative.
const DETECT: f64 = 0.01;

fn scene() -> (Scene, ShadingPoints) {
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((48, 48)),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    (scene, points)
}

/// The region of each pixel: 0 plane (Lambertian), 1 sphere (glossy), `None` background.
fn regions(points: &ShadingPoints) -> Vec<Option<usize>> {
    points
        .points()
        .iter()
        .map(|p| match p {
            ShadingPoint::Surface(s) => Some(if s.material.is_lambertian() { 0 } else { 1 }),
            ShadingPoint::Background(_) => None,
        })
        .collect()
}

/// Luminance sums per region: plane, sphere, all geometry.
fn region_sums(image: &[Vec3], regions: &[Option<usize>]) -> [f64; 3] {
    let mut sums = [0.0; 3];
    for (v, r) in image.iter().zip(regions) {
        if let Some(r) = r {
            sums[*r] += luminance(*v) as f64;
            sums[2] += luminance(*v) as f64;
        }
    }
    sums
}

fn input<'a>(env: &'a EnvFrame, dist: &'a EnvDistribution, t: u32) -> FrameInput<'a> {
    FrameInput {
        env,
        distribution: dist,
        position: t,
    }
}

fn distribution(env: &EnvFrame) -> EnvDistribution {
    EnvDistribution::with_options(
        env,
        EnvDistributionOptions {
            sampler: SamplerKind::Alias,
            compensated: false,
        },
    )
}

/// Checks the filter's relative bias at `checks` (frame indices) of `frames`, returning the
/// largest `|b|` seen.
fn check_bias(label: &str, frames: &[EnvFrame], checks: &[u32]) -> f64 {
    let (scene, points) = scene();
    let regions = regions(&points);
    let dists: Vec<EnvDistribution> = frames.iter().map(distribution).collect();
    // The reference: independent per-frame MIS, split into 16 independent parts so that its own
    // standard error is known.
    let parts = 16u32;
    let reference: Vec<Vec<[f64; 3]>> = checks
        .iter()
        .map(|&t| {
            (0..parts)
                .into_par_iter()
                .map(|k| {
                    let mut mis = estimator::estimator(
                        Method::Mis,
                        EstimatorConfig {
                            spp: REFERENCE_SPP / parts,
                            seed: 0xfeed + k,
                            ..EstimatorConfig::default()
                        },
                    );
                    let t_ = t as usize;
                    let image = mis
                        .render(&points, scene.bvh(), &input(&frames[t_], &dists[t_], t))
                        .0;
                    region_sums(&image.pixels, &regions)
                })
                .collect()
        })
        .collect();
    // The filter, every seed over every frame in order.
    let per_seed: Vec<Vec<[f64; 3]>> = (0..SEEDS)
        .into_par_iter()
        .map(|s| {
            let mut pf = estimator::estimator(
                Method::ParticleFilter,
                EstimatorConfig {
                    spp: SPP,
                    candidates: 8 * SPP,
                    seed: 500 + s,
                    ..EstimatorConfig::default()
                },
            );
            let mut out = Vec::new();
            for t in 0..=*checks.iter().max().unwrap() {
                let t_ = t as usize;
                let image = pf
                    .render(&points, scene.bvh(), &input(&frames[t_], &dists[t_], t))
                    .0;
                if checks.contains(&t) {
                    out.push(region_sums(&image.pixels, &regions));
                }
            }
            out
        })
        .collect();
    let z = {
        let tests = (checks.len() * 3) as f64;
        let per = 1.0 - (1.0 - 0.01f64).powf(1.0 / tests);
        Normal::new(0.0, 1.0).unwrap().inverse_cdf(1.0 - per / 2.0)
    };
    let mut worst = 0.0f64;
    let mut failures = Vec::new();
    for (c, &t) in checks.iter().enumerate() {
        for region in 0..3 {
            let mean_sd = |xs: &[f64]| {
                let n = xs.len() as f64;
                let m = xs.iter().sum::<f64>() / n;
                let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
                (m, (v / n).sqrt())
            };
            let pf: Vec<f64> = per_seed.iter().map(|s| s[c][region]).collect();
            let rf: Vec<f64> = reference[c].iter().map(|p| p[region]).collect();
            let (m_pf, se_pf) = mean_sd(&pf);
            let (m_ref, se_ref) = mean_sd(&rf);
            let bias = m_pf / m_ref - 1.0;
            let se = ((se_pf / m_ref).powi(2) + (se_ref * m_pf / (m_ref * m_ref)).powi(2)).sqrt();
            let name = ["plane", "sphere", "all"][region];
            eprintln!(
                "{label}: frame {t:>2} {name:<6} bias {:+.4}% ± {:.3}% (se: filter {:.3}%, \
                 reference {:.3}%; limit ±{:.3}%)",
                100.0 * bias,
                100.0 * se,
                100.0 * se_pf / m_ref,
                100.0 * se_ref / m_ref,
                100.0 * (ALLOWED + z * se)
            );
            // The sphere covers few pixels; its own check detects 1.5%, the others 1%.
            let detect = if region == 1 { 1.5 * DETECT } else { DETECT };
            if ALLOWED + z * se >= detect {
                failures.push(format!(
                    "frame {t} {name}: se {se:.4} too large to detect a {detect} bias"
                ));
            }
            worst = worst.max(bias.abs());
            if bias.abs() > ALLOWED + z * se {
                failures.push(format!("frame {t} {name}: {:+.3}%", 100.0 * bias));
            }
        }
    }
    assert!(failures.is_empty(), "{label}: biased at {failures:?}");
    worst
}

/// `frames` frames of fixture `name` spinning at `deg_per_s` (30 frames per second).
fn spinning(name: &str, deg_per_s: f64, frames: usize) -> Vec<EnvFrame> {
    common::spinning_hdri(name, deg_per_s, frames)
}

/// Fixture `name` with the texels brighter than 1% of its peak (the sun) scaled by
/// `before` for frames 0–14 and by `after` from frame 15 on.
fn switching(name: &str, before: f32, after: f32) -> Vec<EnvFrame> {
    let base = spinning(name, 0.0, 1).remove(0);
    let peak = base
        .texels()
        .iter()
        .map(|&c| luminance(c))
        .fold(0.0f32, f32::max);
    (0..30)
        .map(|t| {
            let scale = if t < 15 { before } else { after };
            let mut f = base.clone();
            f.number = t;
            for c in f.texels_mut() {
                if luminance(*c) > 0.01 * peak {
                    *c *= scale;
                }
            }
            f
        })
        .collect()
}

#[test]
fn unbiased_on_a_real_hdri_spinning_at_10_degrees_per_second() {
    let frames = spinning("sunset.exr", 10.0, 30);
    let worst = check_bias("sunset 10°/s", &frames, &[1, 5, 10, 29]);
    eprintln!("worst |bias| {:.3}%", 100.0 * worst);
}

#[test]
fn unbiased_on_a_real_hdri_spinning_fast() {
    // 90°/s: 8.5 texels per frame at 1024 texels around.
    let frames = spinning("city.exr", 90.0, 30);
    check_bias("city 90°/s", &frames, &[1, 5, 10, 29]);
}

#[test]
fn unbiased_after_the_sun_switches_on() {
    let frames = switching("sunset.exr", 0.01, 1.0);
    check_bias("sunset, sun on at 15", &frames, &[16, 20, 29]);
}

#[test]
fn unbiased_when_the_bright_texels_come_apart_as_the_sun_switches_on() {
    // city.exr's sun holds 23% of the mass: dimmed to 1% it is below the filter's 10% share for
    // taking bright texels apart, restored it is above, so frame 15 switches the particles'
    // target from the whole map to the map without the sun.
    let frames = switching("city.exr", 0.01, 1.0);
    check_bias("city, sun on at 15", &frames, &[16, 20, 29]);
}

#[test]
fn unbiased_after_the_sun_switches_off() {
    let frames = switching("city.exr", 1.0, 0.01);
    check_bias("city, sun off at 15", &frames, &[16, 20, 29]);
}
