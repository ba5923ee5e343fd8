//! The bias harness of `tests/pf_bias.rs` and `tests/smoother.rs`: an estimator's mean over
//! [`SEEDS`] seeds against a [`REFERENCE_SPP`]-spp per-frame MIS reference (in 16 independent
//! parts, so that its own standard error is known) over the built-in sphere-plane scene at 48²,
//! per checked frame and region (plane pixels, sphere pixels, all geometry). A check fails when
//! `|b| > ALLOWED + z·se`, `z` Šidák-corrected over the case's checks (family level 0.01), and
//! the harness first asserts that `ALLOWED + z·se` is below [`DETECT`] (1.5 × on the sphere,
//! which covers few pixels), so that a bias of that size cannot pass.

use dynibl::estimator::{self, EstimatorConfig, FrameInput, Method, ShadingPoint, ShadingPoints};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use glam::Vec3;
use rayon::prelude::*;
use statrs::distribution::{ContinuousCDF, Normal};

/// Particles per point, seeds, and the reference's samples per point.
pub const SPP: u32 = 16;
pub const SEEDS: u32 = 32;
pub const REFERENCE_SPP: u32 = 4096;
/// The bias an estimator is allowed, relative.
pub const ALLOWED: f64 = 0.005;
/// The bias the test must be able to detect, relative.
pub const DETECT: f64 = 0.01;

pub fn scene() -> (Scene, ShadingPoints) {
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
pub fn regions(points: &ShadingPoints) -> Vec<Option<usize>> {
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
pub fn region_sums(image: &[Vec3], regions: &[Option<usize>]) -> [f64; 3] {
    let mut sums = [0.0; 3];
    for (v, r) in image.iter().zip(regions) {
        if let Some(r) = r {
            sums[*r] += luminance(*v) as f64;
            sums[2] += luminance(*v) as f64;
        }
    }
    sums
}

pub fn input<'a>(env: &'a EnvFrame, dist: &'a EnvDistribution, t: u32) -> FrameInput<'a> {
    FrameInput {
        env,
        distribution: dist,
        position: t,
    }
}

pub fn distribution(env: &EnvFrame) -> EnvDistribution {
    EnvDistribution::with_options(
        env,
        EnvDistributionOptions {
            sampler: SamplerKind::Alias,
            compensated: false,
            cosine: false,
        },
    )
}

/// Checks `method`'s relative bias (its configuration `options` of the harness's: [`SPP`]
/// particles, `8 · SPP` candidates, seeds from 500) at `checks` (frame indices) of `frames`,
/// returning the largest `|b|` seen.
pub fn check_bias(
    label: &str,
    frames: &[EnvFrame],
    checks: &[u32],
    method: Method,
    options: impl Fn(EstimatorConfig) -> EstimatorConfig + Sync,
) -> f64 {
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
    // The estimator, every seed over every frame in order, its frames through `submit` and
    // `drain` (an estimator that looks ahead returns them later).
    let per_seed: Vec<Vec<[f64; 3]>> = (0..SEEDS)
        .into_par_iter()
        .map(|s| {
            let mut e = estimator::estimator(
                method,
                options(EstimatorConfig {
                    spp: SPP,
                    candidates: 8 * SPP,
                    seed: 500 + s,
                    ..EstimatorConfig::default()
                }),
            );
            let mut images = Vec::new();
            for (t, (env, dist)) in frames.iter().zip(&dists).enumerate() {
                images.extend(e.submit(&points, scene.bvh(), &input(env, dist, t as u32)));
            }
            images.extend(e.drain(&points, scene.bvh()));
            assert_eq!(images.len(), frames.len(), "{label}: one image per frame");
            checks
                .iter()
                .map(|&t| {
                    let (image, _) = &images[t as usize];
                    assert_eq!(image.number, frames[t as usize].number);
                    region_sums(&image.pixels, &regions)
                })
                .collect()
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
            let est: Vec<f64> = per_seed.iter().map(|s| s[c][region]).collect();
            let rf: Vec<f64> = reference[c].iter().map(|p| p[region]).collect();
            let (m_pf, se_pf) = mean_sd(&est);
            let (m_ref, se_ref) = mean_sd(&rf);
            let bias = m_pf / m_ref - 1.0;
            let se = ((se_pf / m_ref).powi(2) + (se_ref * m_pf / (m_ref * m_ref)).powi(2)).sqrt();
            let name = ["plane", "sphere", "all"][region];
            eprintln!(
                "{label}: frame {t:>2} {name:<6} bias {:+.4}% ± {:.3}% (se: estimate {:.3}%, \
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

/// Fixture `name` with the texels brighter than 1% of its peak (the sun) scaled by
/// `before` for frames 0–14 and by `after` from frame 15 on.
pub fn switching(name: &str, before: f32, after: f32) -> Vec<EnvFrame> {
    let base = super::spinning_hdri(name, 0.0, 1).remove(0);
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
